"""Storage of uploads and results by key: a local folder now, S3 later (the same interface)."""
from .base import InvalidKey, Storage, validate_key
from .local import LocalStorage

__all__ = ["InvalidKey", "LocalStorage", "Storage", "validate_key"]
