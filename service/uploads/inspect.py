"""A quick look at a mesh file at submission time: its format, its triangle count (for the limit), whether it has
UVs, and whether the files it refers to came with it. The bake's loader (baker.io) reads it in full later; this
only refuses what can be told cheaply, with a message that says what is wrong.

FBX and USD have no cheap look: they are read by their loaders in a child process (quicklook.py), as are OBJ and
glTF files whose part names are needed (match: name), once their cheap look has passed."""
from __future__ import annotations

import json
import re
import struct
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import unquote

from baker.errors import MeshError

GLB_MAGIC = b"glTF"
_JSON_CHUNK, _BIN_CHUNK = 0x4E4F534A, 0x004E4942
MAX_NODE_VISITS = 1_000_000  # as baker.io.gltf: nodes one scene walk may visit
_SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.\-]*:")
_DRIVE = re.compile(r"^[A-Za-z]:")


def _is_file(path: Path) -> bool:
    """Path.is_file() that answers False where the name cannot be looked up (too long, not permitted)."""
    try:
        return path.is_file()
    except OSError:
        return False


def escape(folder: Path, ref: str) -> str | None:
    """Why a file reference (a glTF URI, an MTL name) is not read, or None when it names a path inside folder.
    Decided from the text alone, so nothing outside the folder is ever looked at."""
    if not isinstance(ref, str) or not ref:
        return "it is empty or not text"
    if _SCHEME.match(ref) and not _DRIVE.match(ref):
        return f"its scheme {ref.split(':', 1)[0]!r} is not read (only relative paths inside the upload)"
    rel = unquote(ref.split("?", 1)[0].split("#", 1)[0]).replace("\\", "/")
    if "\x00" in rel or _SCHEME.match(rel) and not _DRIVE.match(rel):
        return "it is not a plain relative path"
    if rel.startswith("/") or _DRIVE.match(rel):
        return "it is an absolute path (only paths inside the upload are read)"
    if ".." in rel.split("/"):
        return "it leaves the upload's folder ('..')"
    root = folder.resolve()
    try:
        if not (root / rel).resolve().is_relative_to(root):
            return "it resolves outside the upload's folder"
    except OSError:
        return "it cannot be looked up (a name too long?)"
    return None


@dataclass
class MeshInfo:
    format: str  # obj | gltf | glb | fbx | usd | usda | usdc | usdz (the extension: how the worker names the file)
    triangles: int
    has_uvs: bool
    warnings: list[str] = field(default_factory=list)
    uv_missing: int = 0  # triangles without UVs, where the loader read the file
    parts: list[dict] | None = None  # [{name, triangles, uv_missing}] where asked for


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
        why = escape(path.parent, lib)
        if why is not None:
            info.warnings.append(f"{role}: material library {lib[:80]!r} is not read: {why}")
        elif not _is_file(path.parent / lib):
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
    except (TypeError, KeyError, AttributeError, ValueError, IndexError, OverflowError) as exc:  # a field's shape
        raise MeshError(f"{role}: {path.name} is malformed glTF ({type(exc).__name__}: {exc})", field=role) from None


def _inspect_gltf(role: str, path: Path, doc: dict, fmt: str, has_bin: bool) -> MeshInfo:
    accessors = doc.get("accessors") or []
    triangles, has_uvs = 0, False

    def count(index) -> int:
        if not isinstance(index, int) or not 0 <= index < len(accessors):
            raise MeshError(f"{role}: {path.name} refers to accessor {index!r}, which does not exist", field=role)
        return int(accessors[index].get("count", 0))

    meshes = doc.get("meshes") or []
    per_mesh = []
    for mesh in meshes:
        tris = 0
        for prim in mesh.get("primitives") or []:
            attributes = prim.get("attributes") or {}
            if prim.get("mode", 4) != 4:  # points, lines and strips are not baked
                continue
            if "POSITION" not in attributes:
                raise MeshError(f"{role}: {path.name} has a primitive without POSITION", field=role)
            n = count(prim["indices"]) if "indices" in prim else count(attributes["POSITION"])
            tris += max(0, n) // 3
            has_uvs = has_uvs or "TEXCOORD_0" in attributes
        per_mesh.append(tris)
    # what the scene draws: a mesh counts once per node that instances it, as the loader reads it
    for mi, times in _instances(role, path, doc, len(meshes)).items():
        if not isinstance(mi, int) or not 0 <= mi < len(per_mesh):
            raise MeshError(f"{role}: {path.name} has a node with mesh {mi!r}, which does not exist", field=role)
        triangles += per_mesh[mi] * times
    if triangles == 0:
        raise MeshError(f"{role}: {path.name} has no triangles", field=role)
    info = MeshInfo(fmt, triangles, has_uvs)
    for i, buffer in enumerate(doc.get("buffers") or []):
        uri = buffer.get("uri")
        if uri is None:
            if not (fmt == "glb" and i == 0 and has_bin):
                raise MeshError(f"{role}: {path.name}'s buffer {i} has no data", field=role)
        elif not uri.startswith("data:"):
            why = escape(path.parent, uri)
            if why is not None:
                raise MeshError(f"{role}: {path.name}'s buffer {i} uri {uri[:80]!r} is refused: {why}", field=role)
            if not _is_file(path.parent / unquote(uri)):
                raise MeshError(f"{role}: {path.name} refers to {uri!r}, which was not uploaded; send a .zip of the "
                                "glTF with its files, or a .glb", field=role)
    for image in doc.get("images") or []:
        uri = image.get("uri")
        if uri and not uri.startswith("data:"):
            why = escape(path.parent, uri)
            if why is not None:
                info.warnings.append(f"{role}: texture {uri[:80]!r} is not read: {why}")
            elif not _is_file(path.parent / unquote(uri)):
                info.warnings.append(f"{role}: texture {uri!r} was not uploaded; it is ignored")
    return info


def _instances(role: str, path: Path, doc: dict, n_meshes: int) -> dict:
    """How many times the default scene draws each mesh (the loader's rule: `scene`, else the first scene, else
    every root node, else every mesh once), walking at most MAX_NODE_VISITS nodes."""
    nodes = doc.get("nodes") or []
    scenes = doc.get("scenes") or []
    if scenes:
        scene = scenes[doc.get("scene", 0)]
        roots = list(scene.get("nodes") or [])
    elif nodes:
        children = {c for node in nodes for c in (node.get("children") or [])}
        roots = [j for j in range(len(nodes)) if j not in children]
    else:
        return {j: 1 for j in range(n_meshes)}
    times: dict = {}
    stack = [(r, 1) for r in roots]
    visits = levels = 0
    # A node reached k ways counts k times; equal (node, multiplicity) pairs are merged so a DAG is walked once per
    # level, not once per path.
    while stack:
        merged: dict = {}
        for j, k in stack:
            merged[j] = merged.get(j, 0) + k
        stack = []
        levels += 1
        if levels > len(nodes) + 1:  # a path longer than there are nodes goes round a cycle
            raise MeshError(f"{role}: {path.name}'s node hierarchy has a cycle", field=role)
        for j, k in merged.items():
            visits += 1
            if visits > MAX_NODE_VISITS:
                raise MeshError(f"{role}: {path.name}'s node hierarchy is too large (more than "
                                f"{MAX_NODE_VISITS:,} nodes to visit)", field=role)
            if not isinstance(j, int) or not 0 <= j < len(nodes):
                raise MeshError(f"{role}: {path.name} refers to node {j!r}, which does not exist", field=role)
            node = nodes[j]
            if node.get("mesh") is not None:
                times[node["mesh"]] = times.get(node["mesh"], 0) + k
            stack.extend((c, k) for c in (node.get("children") or []))
    return times


def inspect_mesh(role: str, path: Path, *, max_triangles: int | None = None, uv_set=None, require_uvs: bool = False,
                 parts: bool = False, shown_root: Path | None = None) -> MeshInfo:
    """parts: read the part names too (by the loader, in a child). uv_set, require_uvs: as the bake loads it.
    max_triangles: where the loaders of FBX and USD stop reading (their triangles are only known by reading)."""
    from baker.io import check_uv_set

    from . import quicklook

    check_uv_set(path, uv_set, role)
    suffix = path.suffix.lower()
    if suffix == ".obj":
        info = inspect_obj(role, path)
    elif suffix in (".gltf", ".glb"):
        info = inspect_gltf(role, path)
    elif suffix in quicklook.SCENE_EXTENSIONS:
        info = None
    else:
        raise MeshError(f"{role}: {path.name} is not a mesh format meshbake reads (OBJ, glTF, GLB, FBX, USD)",
                        field=role)
    if info is not None and (not parts or (max_triangles is not None and info.triangles > max_triangles)
                             or (require_uvs and not info.has_uvs)):
        return info  # refused by the caller as it is (over the limit, no UVs) without reading it
    limit = max_triangles if max_triangles is not None else quicklook.DEFAULT_MAX_TRIANGLES
    found = quicklook.read(role, path, max_triangles=limit, uv_set=uv_set, require_uvs=require_uvs, parts=parts,
                           shown_root=shown_root)
    if info is None:
        return MeshInfo(found["format"], found["triangles"], found["has_uvs"], found["warnings"],
                        found["uv_missing"], found.get("parts"))
    info.parts, info.uv_missing = found.get("parts"), found["uv_missing"]
    return info
