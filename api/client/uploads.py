"""Mesh files as uploads. An OBJ travels with its MTL files and their textures, a .gltf with its buffers and
images, packed into a .zip (the API takes a zip of one mesh with its files), so the server reads the same
materials `meshbake bake` would read from the folder. Only files inside the mesh's folder are packed, as the
baker reads no others. The zip is deterministic (fixed times, sorted members), so the same files give the
same bytes, the same sha256, and the server's result cache finds them again."""
from __future__ import annotations

import json
import mmap
import os
import re
import shutil
import tempfile
import zipfile
from pathlib import Path
from typing import BinaryIO
from urllib.parse import unquote

_MTLLIB = re.compile(rb"^[ \t]*mtllib[ \t]+([^\r\n]+)", re.MULTILINE)
# MTL statements that name a file (the file is the last tokens, after any options).
_MTL_FILE_KEYS = ("map_", "bump", "disp", "decal", "refl", "norm")
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)


def _inside(folder: Path, rel: str) -> Path | None:
    """rel as a file inside folder, or None (missing, or a path that leaves the folder)."""
    rel = rel.strip().strip('"').replace("\\", "/")
    if not rel or "\x00" in rel:
        return None
    try:
        target = (folder / rel).resolve()
    except (OSError, ValueError):
        return None
    return target if target.is_relative_to(folder.resolve()) and target.is_file() else None


def _named_file(folder: Path, rest: str) -> Path | None:
    """The file a statement names: the longest run of its last tokens that is a file (names may hold spaces,
    and options such as `-bm 0.5` come first)."""
    tokens = rest.split("#", 1)[0].split()
    for i in range(len(tokens)):
        found = _inside(folder, " ".join(tokens[i:]))
        if found is not None:
            return found
    return None


def obj_dependencies(path: Path) -> list[Path]:
    folder, found = path.parent, []
    with open(path, "rb") as f:
        if os.fstat(f.fileno()).st_size == 0:
            return []
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as data:
            libs = [m.group(1).decode("utf-8", "replace") for m in _MTLLIB.finditer(data)]
    for rest in libs:
        whole = _inside(folder, rest.split("#", 1)[0])
        mtls = [whole] if whole is not None else [_inside(folder, part) for part in rest.split()]
        for mtl in (m for m in mtls if m is not None):
            found.append(mtl)
            for line in mtl.read_bytes().decode("utf-8", "replace").splitlines():
                key, _, rest_ = line.strip().partition(" ")
                if key.lower().startswith(_MTL_FILE_KEYS):
                    texture = _named_file(folder, rest_)
                    if texture is not None:
                        found.append(texture)
    return found


def gltf_dependencies(path: Path) -> list[Path]:
    try:
        doc = json.loads(path.read_bytes())
    except (ValueError, RecursionError):
        return []  # the server says what is wrong with it
    found = []
    if isinstance(doc, dict):
        for kind in ("buffers", "images"):
            for item in doc.get(kind) or []:
                uri = item.get("uri") if isinstance(item, dict) else None
                if isinstance(uri, str) and not uri.startswith("data:"):
                    target = _inside(path.parent, unquote(uri))
                    if target is not None:
                        found.append(target)
    return found


def dependencies(path: Path) -> list[Path]:
    """The files a mesh file reads besides itself, in a stable order, without repeats."""
    suffix = path.suffix.lower()
    found = obj_dependencies(path) if suffix == ".obj" else gltf_dependencies(path) if suffix == ".gltf" else []
    unique = dict.fromkeys(p for p in found if p != path.resolve())
    return sorted(unique, key=lambda p: p.relative_to(path.parent.resolve()).as_posix())


class Upload:
    """One mesh to send: a file as it is, or a zip of it with its files (made once, in a temporary file).
    open() gives a fresh stream for each try of a request; close() removes the temporary zip."""

    def __init__(self, path: str | os.PathLike, role: str):
        self.source = Path(path)
        self.role = role
        if not self.source.is_file():
            raise FileNotFoundError(2, f"{role}: no such file", str(self.source))
        self.members = dependencies(self.source)
        self._zip: str | None = None
        if self.members:
            self.filename = self.source.stem + ".zip"
            self._zip = self._pack()
        else:
            self.filename = self.source.name

    @property
    def path(self) -> Path:
        return Path(self._zip) if self._zip else self.source

    def _pack(self) -> str:
        folder = self.source.parent.resolve()
        fd, name = tempfile.mkstemp(prefix="meshbake-upload-", suffix=".zip")
        try:
            with os.fdopen(fd, "wb") as raw, zipfile.ZipFile(raw, "w", zipfile.ZIP_DEFLATED, compresslevel=6) as zf:
                for file, arcname in [(self.source, self.source.name)] + \
                        [(m, m.relative_to(folder).as_posix()) for m in self.members]:
                    info = zipfile.ZipInfo(arcname, date_time=_ZIP_TIME)
                    info.compress_type = zipfile.ZIP_DEFLATED
                    info.external_attr = 0o644 << 16
                    with open(file, "rb") as src, zf.open(info, "w") as dst:
                        shutil.copyfileobj(src, dst, 1 << 20)
        except BaseException:
            os.unlink(name)
            raise
        return name

    def open(self) -> BinaryIO:
        return open(self.path, "rb")

    def close(self) -> None:
        if self._zip:
            try:
                os.unlink(self._zip)
            except FileNotFoundError:
                pass
            self._zip = None

    def __enter__(self) -> "Upload":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def prepare(low, high, cage=None) -> list[Upload]:
    """Uploads of low, high and cage (when given); closes the ones made if a later one fails."""
    made = []
    try:
        for role, path in (("low", low), ("high", high), ("cage", cage)):
            if path is not None:
                made.append(Upload(path, role))
    except BaseException:
        for u in made:
            u.close()
        raise
    return made
