"""Webhooks: a POST to the job's webhook_url when it ends, signed as Standard Webhooks specifies."""
from .signing import sign, verify

__all__ = ["sign", "verify"]
