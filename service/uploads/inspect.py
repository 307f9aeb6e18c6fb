"""A quick look at a mesh file at submission time: its format, its triangle count (for the limit), whether it has
UVs, and whether the files it refers to came with it. The bake's loader (baker.io) reads it in full later; this
only refuses what can be told cheaply, with a message that says what is wrong."""
from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import unquote

from baker.errors import MeshError

GLB_MAGIC = b"glTF"
_JSON_CHUNK, _BIN_CHUNK = 0x4E4F534A, 0x004E4942


@dataclass
class MeshInfo:
    format: str  # obj | gltf | glb
    triangles: int
    has_uvs: bool
    warnings: list[str] = field(default_factory=list)


def _is_binary(head: bytes) -> bool:
    return b"\x00" in head


def inspect_obj(role: str, path: Path) -> MeshInfo:
    vertices = uvs = faces = triangles = 0
    mtllibs: list[str] = []
    with open(path, "rb") as f:
        if _is_binary(f.read(8192)):
            raise MeshError(f"{role}: {path.name} is not an OBJ file (it holds binary data)", field=role)
        f.seek(0)
        for number, raw in enumerate(f, 1):
            line = raw.strip()
            if not line or line[0] == 35:  # '#'
                continue
            head, _, rest = line.partition(b" ")
            if head == b"v":
                vertices += 1
            elif head == b"vt":
                uvs += 1
            elif head == b"f":
                n = len(rest.split())
                if n < 3:
                    raise MeshError(f"{role}: line {number}: a face needs at least 3 vertices, this one has {n}",
                                    field=role)
                faces += 1
                triangles += n - 2
            elif head == b"mtllib":
                mtllibs.append(rest.decode("utf-8", "replace").strip())
    if vertices == 0:
        raise MeshError(f"{role}: {path.name} has no vertices ('v' lines): not an OBJ mesh", field=role)
    if faces == 0:
        raise MeshError(f"{role}: {path.name} has {vertices} vertices but no faces ('f' lines)", field=role)
    info = MeshInfo("obj", triangles, uvs > 0)
    for lib in mtllibs:
        if not (path.parent / lib).is_file():
            info.warnings.append(f"{role}: material library {lib!r} was not uploaded; its materials are ignored")
    return info


def _gltf_document(role: str, path: Path) -> tuple[dict, str, bool]:
    data = path.read_bytes()
    if data[:4] == GLB_MAGIC:
        if len(data) < 20:
            raise MeshError(f"{role}: {path.name} is a truncated GLB file", field=role)
        _, version, length = struct.unpack_from("<4sII", data, 0)
        if version != 2:
            raise MeshError(f"{role}: {path.name} is GLB version {version}; only glTF 2.0 is read", field=role)
        chunk_len, chunk_type = struct.unpack_from("<II", data, 12)
        if chunk_type != _JSON_CHUNK or 20 + chunk_len > len(data):
            raise MeshError(f"{role}: {path.name} is a malformed GLB file (no JSON chunk)", field=role)
        text, fmt = data[20:20 + chunk_len], "glb"
        has_bin = len(data) >= 28 + chunk_len and struct.unpack_from("<I", data, 24 + chunk_len)[0] == _BIN_CHUNK
    else:
        text, fmt, has_bin = data, "gltf", False
    try:
        doc = json.loads(text)
    except (ValueError, RecursionError) as exc:  # not UTF-8, not JSON, nested past reason
        raise MeshError(f"{role}: {path.name} is not valid glTF JSON ({exc})", field=role) from None
    if not isinstance(doc, dict) or not isinstance(doc.get("asset"), dict):
        raise MeshError(f"{role}: {path.name} is not a glTF file (no 'asset')", field=role)
    version = str(doc["asset"].get("version", ""))
    if not version.startswith("2"):
        raise MeshError(f"{role}: {path.name} is glTF {version or 'of unknown version'}; only glTF 2.0 is read",
                        field=role)
    return doc, fmt, has_bin


def inspect_gltf(role: str, path: Path) -> MeshInfo:
    doc, fmt, has_bin = _gltf_document(role, path)
    try:
        return _inspect_gltf(role, path, doc, fmt, has_bin)
    except (TypeError, KeyError, AttributeError, ValueError, IndexError) as exc:  # a field of the wrong shape
        raise MeshError(f"{role}: {path.name} is malformed glTF ({type(exc).__name__}: {exc})", field=role) from None


def _inspect_gltf(role: str, path: Path, doc: dict, fmt: str, has_bin: bool) -> MeshInfo:
    accessors = doc.get("accessors") or []
    triangles, has_uvs = 0, False

    def count(index) -> int:
        if not isinstance(index, int) or not 0 <= index < len(accessors):
            raise MeshError(f"{role}: {path.name} refers to accessor {index!r}, which does not exist", field=role)
        return int(accessors[index].get("count", 0))

    for mesh in doc.get("meshes") or []:
        for prim in mesh.get("primitives") or []:
            attributes = prim.get("attributes") or {}
            if prim.get("mode", 4) != 4:  # points, lines and strips are not baked
                continue
            if "POSITION" not in attributes:
                raise MeshError(f"{role}: {path.name} has a primitive without POSITION", field=role)
            n = count(prim["indices"]) if "indices" in prim else count(attributes["POSITION"])
            triangles += n // 3
            has_uvs = has_uvs or "TEXCOORD_0" in attributes
    if triangles == 0:
        raise MeshError(f"{role}: {path.name} has no triangles", field=role)
    info = MeshInfo(fmt, triangles, has_uvs)
    for i, buffer in enumerate(doc.get("buffers") or []):
        uri = buffer.get("uri")
        if uri is None:
            if not (fmt == "glb" and i == 0 and has_bin):
                raise MeshError(f"{role}: {path.name}'s buffer {i} has no data", field=role)
        elif not uri.startswith("data:") and not (path.parent / unquote(uri)).is_file():
            raise MeshError(f"{role}: {path.name} refers to {uri!r}, which was not uploaded; send a .zip of the "
                            "glTF with its files, or a .glb", field=role)
    for image in doc.get("images") or []:
        uri = image.get("uri")
        if uri and not uri.startswith("data:") and not (path.parent / unquote(uri)).is_file():
            info.warnings.append(f"{role}: texture {uri!r} was not uploaded; it is ignored")
    return info


def inspect_mesh(role: str, path: Path) -> MeshInfo:
    suffix = path.suffix.lower()
    if suffix == ".obj":
        return inspect_obj(role, path)
    if suffix in (".gltf", ".glb"):
        return inspect_gltf(role, path)
    raise MeshError(f"{role}: {path.name} is not a mesh format meshbake reads (OBJ, glTF, GLB)", field=role)
