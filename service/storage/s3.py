"""Storage in an S3-compatible bucket through boto3: AWS S3, MinIO, or any store that speaks the S3 API at
MESHBAKE_S3_ENDPOINT_URL. Credentials come from boto3's usual chain (AWS_ACCESS_KEY_ID and
AWS_SECRET_ACCESS_KEY, a profile, an instance role); none are in meshbake's configuration.

A PUT is atomic in S3: a reader sees the old object, or the whole new one, never a part. Keys are the same as on
disk ('sha256/ab/…', 'results/<key>/normal.png'), below an optional prefix.
"""
from __future__ import annotations

import io
import shutil
import tempfile
from typing import BinaryIO, Iterator
from urllib.parse import urlparse

from .base import StorageUnavailable, validate_key

_MISSING = {"404", "NoSuchKey", "NotFound"}
_TRANSIENT = {"SlowDown", "Throttling", "ThrottlingException", "RequestTimeout", "RequestTimeTooSkewed",
              "InternalError", "ServiceUnavailable", "503", "500", "502", "504"}


class S3Storage:
    def __init__(self, bucket: str, prefix: str = "", *, endpoint_url: str | None = None, region: str | None = None,
                 client=None, connect_timeout: float = 5.0, read_timeout: float = 60.0, retries: int = 3):
        if not bucket:
            raise ValueError("MESHBAKE_STORAGE: an s3:// URL needs a bucket (s3://bucket/prefix)")
        self.bucket = bucket
        self.prefix = prefix.strip("/") + "/" if prefix.strip("/") else ""
        if prefix.strip("/"):
            validate_key(prefix.strip("/"))
        if client is None:
            import boto3
            from botocore.config import Config

            client = boto3.client("s3", endpoint_url=endpoint_url, region_name=region, config=Config(
                connect_timeout=connect_timeout, read_timeout=read_timeout,
                retries={"max_attempts": retries, "mode": "standard"},
                # MinIO and most S3-compatible stores want path-style addressing; AWS accepts it too.
                s3={"addressing_style": "path"}))
        self.client = client
        from botocore.exceptions import BotoCoreError, ClientError

        self._ClientError, self._BotoCoreError = ClientError, BotoCoreError

    @classmethod
    def from_url(cls, url: str, **kw) -> "S3Storage":
        parsed = urlparse(url)
        return cls(parsed.netloc, parsed.path, **kw)

    # ----------------------------------------------------------------- errors
    def _name(self, key: str) -> str:
        return self.prefix + validate_key(key)

    def _translate(self, exc: Exception, key: str) -> Exception:
        """KeyError for a missing object, StorageUnavailable for what a retry may cure, the error itself else."""
        if isinstance(exc, self._ClientError):
            code = str(exc.response.get("Error", {}).get("Code", ""))
            status = exc.response.get("ResponseMetadata", {}).get("HTTPStatusCode")
            if code in _MISSING or status == 404:
                return KeyError(key)
            if code in _TRANSIENT or (status is not None and status >= 500):
                return StorageUnavailable(f"S3 bucket {self.bucket!r} failed on {key!r}: {code or status}")
            return exc
        if isinstance(exc, self._BotoCoreError):  # no connection, timeouts, broken streams
            return StorageUnavailable(f"S3 bucket {self.bucket!r} is unreachable: {exc}")
        return exc

    # ----------------------------------------------------------------- the interface
    def put(self, key: str, data: bytes | BinaryIO) -> int:
        name = self._name(key)
        if isinstance(data, (bytes, bytearray, memoryview)):
            body: BinaryIO = io.BytesIO(bytes(data))
        else:
            # Spool the stream: S3 needs the length up front, and a retried PUT must be able to re-read it.
            body = tempfile.SpooledTemporaryFile(max_size=16 << 20)
            shutil.copyfileobj(data, body, 1 << 20)
        try:
            size = body.seek(0, io.SEEK_END)
            body.seek(0)
            try:
                self.client.put_object(Bucket=self.bucket, Key=name, Body=body, ContentLength=size)
            except Exception as exc:
                raise self._translate(exc, key) from exc
            return size
        finally:
            body.close()

    def put_file(self, key: str, source) -> int:
        with open(source, "rb") as f:
            return self.put(key, f)

    def get(self, key: str) -> bytes:
        with self.open(key) as f:
            return f.read()

    def open(self, key: str) -> BinaryIO:
        try:
            response = self.client.get_object(Bucket=self.bucket, Key=self._name(key))
        except Exception as exc:
            raise self._translate(exc, key) from exc
        return _Body(response["Body"], self, key)

    def _head(self, key: str) -> dict | None:
        try:
            return self.client.head_object(Bucket=self.bucket, Key=self._name(key))
        except Exception as exc:
            err = self._translate(exc, key)
            if isinstance(err, KeyError):
                return None
            raise err from exc

    def exists(self, key: str) -> bool:
        return self._head(key) is not None

    def size(self, key: str) -> int:
        head = self._head(key)
        if head is None:
            raise KeyError(key)
        return int(head["ContentLength"])

    def delete(self, key: str) -> None:
        try:
            self.client.delete_object(Bucket=self.bucket, Key=self._name(key))
        except Exception as exc:
            err = self._translate(exc, key)
            if not isinstance(err, KeyError):
                raise err from exc

    def list(self, prefix: str = "") -> Iterator[str]:
        try:
            pages = self.client.get_paginator("list_objects_v2").paginate(Bucket=self.bucket,
                                                                          Prefix=self.prefix + prefix)
            for page in pages:
                for item in page.get("Contents", ()):
                    yield item["Key"][len(self.prefix):]
        except Exception as exc:
            raise self._translate(exc, prefix) from exc

    def sweep_tmp(self, older_than_seconds: float) -> int:
        """Nothing to sweep: S3 has no partial objects (a failed PUT leaves no object)."""
        return 0

    def ping(self) -> bool:
        try:
            self.client.head_bucket(Bucket=self.bucket)
        except Exception as exc:
            raise self._translate(exc, "") from exc
        return True


class _Body(io.RawIOBase):
    """The object's stream as a binary file; a connection lost midway becomes StorageUnavailable."""

    def __init__(self, stream, storage: S3Storage, key: str):
        self._stream, self._storage, self._key = stream, storage, key

    def readable(self) -> bool:
        return True

    def read(self, size: int = -1) -> bytes:
        try:
            return self._stream.read(None if size is None or size < 0 else size)
        except Exception as exc:
            raise self._storage._translate(exc, self._key) from exc

    def readall(self) -> bytes:
        return self.read(-1)

    def readinto(self, b) -> int:
        data = self.read(len(b))
        b[:len(data)] = data
        return len(data)

    def close(self) -> None:
        try:
            self._stream.close()
        finally:
            super().close()
