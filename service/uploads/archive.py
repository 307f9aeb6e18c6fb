"""Safe extraction of .zip uploads (an OBJ or glTF with its materials and textures, a USD stage with its layers).

Refused: names that are absolute, hold '..', backslashes or drive letters; links; encrypted members; more members
than the limit; a declared total over the limit; members that expand more than the ratio limit (zip bombs); members
that turn out larger than their header says. Extraction counts real bytes, so a lying header cannot get past.
"""
from __future__ import annotations

import re
import stat
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from ..errors import InvalidUpload, LimitExceeded

MESH_EXTENSIONS = (".obj", ".gltf", ".glb", ".fbx", ".usd", ".usda", ".usdc", ".usdz")
_DRIVE = re.compile(r"^[A-Za-z]:")
_RATIO_FLOOR = 1 << 20  # members smaller than this may compress as well as they like


@dataclass(frozen=True)
class ZipLimits:
    max_total: int
    max_ratio: float
    max_members: int


def _junk(name: str) -> bool:
    parts = PurePosixPath(name).parts
    return parts[0] == "__MACOSX" or parts[-1] in (".DS_Store", "Thumbs.db")


def _check_name(role: str, name: str) -> PurePosixPath:
    if not name or "\\" in name or "\x00" in name or name.startswith("/") or _DRIVE.match(name):
        raise InvalidUpload(f"{role}: the zip holds an unsafe name {name!r} (absolute, or with a backslash)",
                            field=role)
    path = PurePosixPath(name)
    if any(p in ("..", "") for p in path.parts):
        raise InvalidUpload(f"{role}: the zip holds an unsafe name {name!r} ('..' is not allowed)", field=role)
    return path


def check_zip(role: str, zf: zipfile.ZipFile, limits: ZipLimits) -> list[tuple[zipfile.ZipInfo, PurePosixPath]]:
    """Validate every member's header. Returns the regular files to extract, with their safe relative paths."""
    infos = zf.infolist()
    if len(infos) > limits.max_members:
        raise LimitExceeded(f"{role}: the zip holds {len(infos)} files, over the limit of {limits.max_members} "
                            "(MESHBAKE_MAX_ZIP_MEMBERS)", limit="MESHBAKE_MAX_ZIP_MEMBERS",
                            value=limits.max_members, field=role)
    members, seen, total = [], set(), 0
    for info in infos:
        path = _check_name(role, info.filename)
        mode = info.external_attr >> 16
        if stat.S_ISLNK(mode):
            raise InvalidUpload(f"{role}: the zip holds a link {info.filename!r}; links are not allowed", field=role)
        if info.is_dir() or _junk(info.filename):
            continue
        if info.flag_bits & 0x1:
            raise InvalidUpload(f"{role}: {info.filename!r} in the zip is encrypted", field=role)
        key = path.as_posix().lower()
        if key in seen:
            raise InvalidUpload(f"{role}: the zip holds {info.filename!r} twice", field=role)
        seen.add(key)
        total += info.file_size
        if total > limits.max_total:
            raise LimitExceeded(f"{role}: the zip expands to more than {limits.max_total:,} bytes, over the limit "
                                "(MESHBAKE_MAX_UNZIPPED_BYTES)", limit="MESHBAKE_MAX_UNZIPPED_BYTES",
                                value=limits.max_total, field=role)
        if info.file_size > _RATIO_FLOOR and (
            info.compress_size == 0 or info.file_size / info.compress_size > limits.max_ratio
        ):
            raise LimitExceeded(f"{role}: {info.filename!r} expands {info.file_size / max(1, info.compress_size):.0f}"
                                f" times, over the limit of {limits.max_ratio:g} (MESHBAKE_MAX_ZIP_RATIO)",
                                limit="MESHBAKE_MAX_ZIP_RATIO", value=limits.max_ratio, field=role)
        members.append((info, path))
    return members


def find_mesh(role: str, paths: list[PurePosixPath]) -> PurePosixPath:
    meshes = [p for p in paths if p.suffix.lower() in MESH_EXTENSIONS]
    if not meshes:
        raise InvalidUpload(f"{role}: the zip holds no mesh (.obj, .gltf, .glb, .fbx or .usd*)", field=role)
    if len(meshes) > 1:
        names = ", ".join(p.as_posix() for p in meshes[:5])
        raise InvalidUpload(f"{role}: the zip holds {len(meshes)} meshes ({names}); send one mesh per zip (a USD "
                            "stage with its layers as one .usdz)", field=role)
    return meshes[0]


def extract(role: str, source: str | Path, dest: Path, limits: ZipLimits) -> PurePosixPath:
    """Extract a zip into dest (which must be empty). Returns the mesh's path relative to dest."""
    dest = dest.resolve()
    try:
        zf = zipfile.ZipFile(source)
    except (zipfile.BadZipFile, OSError, NotImplementedError, ValueError, EOFError) as exc:  # a damaged header
        raise InvalidUpload(f"{role}: not a valid zip file ({exc})", field=role) from None
    with zf:
        members = check_zip(role, zf, limits)
        mesh = find_mesh(role, [p for _, p in members])
        written = 0
        for info, rel in members:
            target = (dest / rel).resolve()
            if not target.is_relative_to(dest):  # belt and braces: _check_name already refused this
                raise InvalidUpload(f"{role}: unsafe name {info.filename!r}", field=role)
            size = 0
            try:
                target.parent.mkdir(parents=True, exist_ok=True)
                with zf.open(info) as src, open(target, "wb") as out:
                    while chunk := src.read(1 << 20):
                        size += len(chunk)
                        written += len(chunk)
                        if size > info.file_size or written > limits.max_total:
                            raise InvalidUpload(f"{role}: {info.filename!r} is larger than its zip header says",
                                                field=role)
                        out.write(chunk)
            except (zipfile.BadZipFile, zipfile.LargeZipFile, zlib.error, OSError, EOFError, NotImplementedError) as exc:
                raise InvalidUpload(f"{role}: {info.filename!r} in the zip cannot be read ({exc})",
                                    field=role) from None
    return mesh
