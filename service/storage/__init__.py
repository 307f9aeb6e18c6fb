"""Storage of uploads and results by key: a local (or shared) folder, or an S3-compatible bucket."""
from __future__ import annotations

from pathlib import Path

from .base import InvalidKey, Storage, StorageUnavailable, validate_key
from .local import LocalStorage

__all__ = ["InvalidKey", "LocalStorage", "Storage", "StorageUnavailable", "make_storage", "validate_key"]


def make_storage(config) -> Storage:
    """MESHBAKE_STORAGE: unset -> DATA; s3://bucket/prefix -> S3 (boto3, imported only then); else a folder."""
    where = config.storage
    if where and where.startswith("s3://"):
        from .s3 import S3Storage

        return S3Storage.from_url(where, endpoint_url=config.s3_endpoint_url, region=config.s3_region)
    if where and where.startswith("file://"):
        where = where[len("file://"):]
    return LocalStorage(Path(where) if where else Path(config.data).resolve())
