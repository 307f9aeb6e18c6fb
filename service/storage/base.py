"""The storage interface. Keys are relative, '/'-separated names of safe characters: 'sha256/ab/abcd…',
'results/<key>/normal.png'. Writes are atomic: a reader sees the whole object or none of it."""
from __future__ import annotations

import re
from typing import BinaryIO, Iterator, Protocol, runtime_checkable

_SEGMENT = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


class InvalidKey(ValueError):
    pass


class StorageUnavailable(OSError):
    """The store did not answer (connection refused, timeout, a 5xx or throttling): the infrastructure's fault,
    not the input's, so a job that meets it is retried."""


def validate_key(key: str) -> str:
    if not isinstance(key, str) or not key or len(key) > 1024:
        raise InvalidKey(f"invalid storage key {key!r}")
    parts = key.split("/")
    if any(not _SEGMENT.match(p) or p in (".", "..") for p in parts):
        raise InvalidKey(f"invalid storage key {key!r}")
    return key


@runtime_checkable
class Storage(Protocol):
    def put(self, key: str, data: bytes | BinaryIO) -> int:
        """Store bytes or the rest of a binary file under key, atomically. Returns the size."""

    def get(self, key: str) -> bytes:
        """The whole object. KeyError when absent."""

    def open(self, key: str) -> BinaryIO:
        """A binary file to read the object from. KeyError when absent."""

    def exists(self, key: str) -> bool: ...

    def size(self, key: str) -> int:
        """Bytes of the object. KeyError when absent."""

    def delete(self, key: str) -> None:
        """Remove the object; nothing when absent."""

    def list(self, prefix: str = "") -> Iterator[str]:
        """Keys that start with prefix (a folder-like prefix ends with '/'), in no set order."""
