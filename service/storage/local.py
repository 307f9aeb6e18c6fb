"""Storage in a local folder. Writes go to ROOT/.tmp first, are fsynced, then renamed into place."""
from __future__ import annotations

import os
import secrets
import shutil
from pathlib import Path
from typing import BinaryIO, Iterator

from .base import validate_key

_TMP = ".tmp"


class LocalStorage:
    def __init__(self, root: str | Path):
        self.root = Path(root).resolve()
        self.tmp = self.root / _TMP
        self.tmp.mkdir(parents=True, exist_ok=True)

    def path(self, key: str) -> Path:
        """The file behind a key (local storage only: lets the API serve it with sendfile and ranges)."""
        return self.root / validate_key(key)

    def put(self, key: str, data: bytes | BinaryIO) -> int:
        dest = self.path(key)
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.tmp / f"{secrets.token_hex(8)}.part"
        try:
            with open(tmp, "wb") as f:
                if isinstance(data, (bytes, bytearray, memoryview)):
                    f.write(data)
                else:
                    shutil.copyfileobj(data, f, 1 << 20)
                f.flush()
                os.fsync(f.fileno())
                size = f.tell()
            os.replace(tmp, dest)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        return size

    def put_file(self, key: str, source: str | Path) -> int:
        with open(source, "rb") as f:
            return self.put(key, f)

    def get(self, key: str) -> bytes:
        try:
            return self.path(key).read_bytes()
        except FileNotFoundError:
            raise KeyError(key) from None

    def open(self, key: str) -> BinaryIO:
        try:
            return open(self.path(key), "rb")
        except FileNotFoundError:
            raise KeyError(key) from None

    def exists(self, key: str) -> bool:
        return self.path(key).is_file()

    def size(self, key: str) -> int:
        try:
            return self.path(key).stat().st_size
        except FileNotFoundError:
            raise KeyError(key) from None

    def delete(self, key: str) -> None:
        path = self.path(key)
        path.unlink(missing_ok=True)
        # Prune folders left empty, up to the root.
        parent = path.parent
        while parent != self.root:
            try:
                parent.rmdir()
            except OSError:
                break
            parent = parent.parent

    def list(self, prefix: str = "") -> Iterator[str]:
        base = self.root
        folder = prefix.rsplit("/", 1)[0] if "/" in prefix else ""
        start = base / folder if folder else base
        if not start.is_dir():
            return
        for dirpath, dirnames, filenames in os.walk(start):
            if Path(dirpath) == base:
                dirnames[:] = [d for d in dirnames if d != _TMP]
            rel = Path(dirpath).relative_to(base)
            for name in filenames:
                key = (rel / name).as_posix() if str(rel) != "." else name
                if key.startswith(prefix):
                    yield key

    def sweep_tmp(self, older_than_seconds: float) -> int:
        """Remove partial writes left by a crash."""
        import time

        cutoff = time.time() - older_than_seconds
        n = 0
        for p in self.tmp.glob("*.part"):
            try:
                if p.stat().st_mtime < cutoff:
                    p.unlink()
                    n += 1
            except FileNotFoundError:
                pass
        return n
