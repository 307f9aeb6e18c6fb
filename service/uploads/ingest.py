"""Taking an uploaded file in: hash it, look at it (format, triangles, UVs, referenced files), store it under
sha256/…, and give the worker back a folder it can bake from."""
from __future__ import annotations

import hashlib
import re
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path, PurePosixPath
from typing import BinaryIO

from baker.errors import MeshError

from ..errors import InvalidUpload, LimitExceeded
from ..storage import Storage
from .archive import MESH_EXTENSIONS, ZipLimits, extract
from .inspect import inspect_mesh

ROLES = ("low", "high", "cage")
_UNSAFE = re.compile(r"[^A-Za-z0-9._ -]+")


def upload_key(sha256: str) -> str:
    return f"sha256/{sha256[:2]}/{sha256}"


def clean_filename(name: str | None, role: str) -> str:
    """The client's name, for display and its extension only: no folders, no odd characters."""
    base = PurePosixPath((name or "").replace("\\", "/")).name
    base = _UNSAFE.sub("_", base).strip(" .")[:200]
    return base or role


@dataclass
class StoredInput:
    role: str
    key: str
    sha256: str
    size: int
    filename: str
    format: str  # obj | gltf | glb | fbx | usd | usda | usdc | usdz
    archive: bool = False
    member: str | None = None  # the mesh inside the archive
    triangles: int = 0
    warnings: list[str] = field(default_factory=list)
    parts: list[dict] | None = field(default=None, repr=False)  # for matching names at submission; not stored

    def to_json(self) -> dict:
        d = asdict(self)
        d.pop("role")
        d.pop("parts")
        return d


def _copy_hashing(role: str, src: BinaryIO, dest: Path, budget: int, limit: int) -> tuple[str, int]:
    h, size = hashlib.sha256(), 0
    with open(dest, "wb") as out:
        while chunk := src.read(1 << 20):
            size += len(chunk)
            if size > budget:
                raise LimitExceeded(f"the uploaded files add up to more than {limit:,} bytes, over the limit "
                                    "(MESHBAKE_MAX_UPLOAD_BYTES)", limit="MESHBAKE_MAX_UPLOAD_BYTES", value=limit,
                                    field=role)
            h.update(chunk)
            out.write(chunk)
    return h.hexdigest(), size


def receive(role: str, filename: str | None, src: BinaryIO, scratch: Path, *, budget: int, upload_limit: int,
            zip_limits: ZipLimits, max_triangles: int, uv_set=None, parts: bool = False,
            both_sides: bool = False) -> tuple[StoredInput, Path]:
    """Copy one upload into scratch/role/, check it, and describe it. Nothing is stored yet.
    Returns the description and the local file to store.
    uv_set: the low mesh's UV set (settings.uv_set). parts: list the part names (match: name). both_sides: the low
    file holds the high parts too, so only its _low parts need UVs (groups.split_sides checks them)."""
    name = clean_filename(filename, role)
    suffix = PurePosixPath(name).suffix.lower()
    if suffix not in (*MESH_EXTENSIONS, ".zip"):
        raise InvalidUpload(f"{role}: {name!r} is not a file meshbake reads; send OBJ, glTF, GLB, FBX or USD (.usd, "
                            ".usda, .usdc, .usdz), or a .zip of one with its materials, textures or layers",
                            field=role)
    folder = scratch / role
    folder.mkdir(parents=True)
    raw = folder / ("upload.zip" if suffix == ".zip" else f"{role}{suffix}")
    digest, size = _copy_hashing(role, src, raw, budget, upload_limit)
    if size == 0:
        raise InvalidUpload(f"{role}: {name!r} is empty", field=role)
    item = StoredInput(role=role, key=upload_key(digest), sha256=digest, size=size, filename=name, format="")
    if suffix == ".zip":
        member = extract(role, raw, folder / "files", zip_limits)
        mesh_path = folder / "files" / member
        item.archive, item.member = True, member.as_posix()
    else:
        mesh_path = raw
    low = role == "low"
    try:
        info = inspect_mesh(role, mesh_path, max_triangles=max_triangles, uv_set=uv_set if low else None,
                            require_uvs=low and not both_sides, parts=parts,
                            shown_root=folder / "files" if item.archive else folder)
    except MeshError as exc:
        if both_sides and uv_set is not None and "no UV set" in exc.detail:  # the loaders read uv_set in every part
            raise MeshError(f"{exc.detail}; in one file holding both sides every part needs the UV set uv_set "
                            "names: upload the high mesh as high, or leave uv_set out", field=role) from None
        raise
    item.format, item.triangles, item.warnings, item.parts = info.format, info.triangles, info.warnings, info.parts
    if low and not both_sides and not info.has_uvs:
        raise MeshError(f"low: {name} has no UVs; the maps are baked into the low mesh's UV layout", field="low")
    if info.triangles > max_triangles:
        raise LimitExceeded(f"{role}: {name} has {info.triangles:,} triangles, over the limit of {max_triangles:,} "
                            "(MESHBAKE_MAX_TRIANGLES)", limit="MESHBAKE_MAX_TRIANGLES", value=max_triangles,
                            field=role)
    return item, raw


def store(storage: Storage, item: StoredInput, path: Path) -> None:
    if not storage.exists(item.key):
        with open(path, "rb") as f:
            storage.put(item.key, f)


def materialize(storage: Storage, role: str, spec: dict, workdir: Path, zip_limits: ZipLimits) -> Path:
    """Lay one stored input out in workdir/role/ for the baker. Returns the mesh file's path."""
    folder = workdir / role
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    if spec.get("archive"):
        raw = folder / "upload.zip"
        with storage.open(spec["key"]) as src, open(raw, "wb") as out:
            shutil.copyfileobj(src, out, 1 << 20)
        member = extract(role, raw, folder / "files", zip_limits)
        raw.unlink()
        return folder / "files" / member
    path = folder / f"{role}.{spec['format']}"
    with storage.open(spec["key"]) as src, open(path, "wb") as out:
        shutil.copyfileobj(src, out, 1 << 20)
    return path
