"""Mesh input: `load_mesh(path)` reads OBJ, glTF 2.0 (.gltf, .glb), USD (.usd, .usda, .usdc, .usdz, through
usd-core), FBX (through ufbx), and through trimesh PLY, STL, OFF.

Each format has its own module, imported only when a file of that format is read: `gltf` needs numpy
alone, `obj` numpy and numba (its fast reader's kernels, `_obj_kernels`; never trimesh), `other` imports
trimesh, `images` imports Pillow only when a texture is decoded. Every bad input raises `baker.errors.MeshError` with a message that
names the file and the problem.

Every reader returns a `baker.mesh.Mesh` with:
- positions (V, 3) float64, triangles (T, 3) int32; degenerate triangles (repeated indices or zero
  area) dropped and counted in stats["degenerate_dropped"];
- corner_normals (T, 3, 3) float32 unit: the file's normals where present (zero or invalid ones
  replaced, stats["normals_replaced"]), else `baker.mesh.smooth_normals`;
- corner_uvs (T, 3, 2) float64 with v = 0 at the bottom (glTF's v is flipped on load), or None;
  zero-area UV triangles are kept and counted in stats["zero_uv_area"];
- corner_colors (T, 3, 4) float32 or None; face_ids (the source polygon), mesh_ids into mesh_names,
  material_ids into materials (textures as lazy `baker.io.images.Texture` handles);
- stats: format, vertices, triangles, polygons, degenerate_dropped, zero_uv_area, uv_missing,
  ngons_triangulated, normals ("file" / "computed" / "mixed"), normals_replaced, warnings (a list
  of sentences), and counters of refused paths or skipped parts where they occur.
"""
from __future__ import annotations

import importlib
import os
from pathlib import Path

from baker.errors import MeshError

# extension -> (module, function)
READERS = {
    ".obj": ("baker.io.obj", "load_obj"),
    ".gltf": ("baker.io.gltf", "load_gltf"),
    ".glb": ("baker.io.gltf", "load_gltf"),
    ".ply": ("baker.io.other", "load_other"),
    ".stl": ("baker.io.other", "load_other"),
    ".off": ("baker.io.other", "load_other"),
    ".usd": ("baker.io.usd", "load_usd"),
    ".usda": ("baker.io.usd", "load_usd"),
    ".usdc": ("baker.io.usd", "load_usd"),
    ".usdz": ("baker.io.usd", "load_usd"),
    ".fbx": ("baker.io.fbx", "load_fbx"),
}

__all__ = ["load_mesh", "check_uv_set", "keep_loaded_meshes", "READERS"]


# how error messages name a file's role; other roles are used as given
ROLE_NAMES = {"low": "low-poly mesh", "high": "high-poly mesh", "cage": "cage mesh", "mesh": "", "": ""}


def _label(path, role: str) -> str:
    name = ROLE_NAMES.get(role, role)
    return f"{name} {path}" if name else f"{path}"


# readers that can pick one of several UV sets (uv_set=)
UV_SETS = {"baker.io.usd", "baker.io.fbx"}


def check_uv_set(path: str | os.PathLike, uv_set: str | int | None, label: str) -> None:
    """Refuse a uv_set other than the first for a format that holds one UV set (all but FBX and USD): before
    anything is read, so the service can refuse it when the file is uploaded."""
    ext = Path(path).suffix.lower()
    if uv_set is not None and str(uv_set) != "0" and ext in READERS and READERS[ext][0] not in UV_SETS:
        raise MeshError(f"{label}: choosing the UV set {uv_set!r} needs an FBX or USD file; meshbake reads one "
                        f"UV set from {ext} files", field="uv_set")


_kept: dict | None = None  # (file identity, arguments) -> Mesh, oldest first; None: keep nothing
_kept_budget = 0


def keep_loaded_meshes(budget_bytes: int) -> None:
    """From now on keep the meshes load_mesh reads, up to budget_bytes of arrays in all (the least recently used
    go first), and hand one out again while its file is unchanged: the same device, inode, size and modification
    time. For the bake daemon, whose users bake the same high-poly mesh again and again (parsing the 1.3M-triangle
    sphere's OBJ took 0.45 s of a 1.6 s warm bake). Only meshes that need nothing but their own file are kept: no textures, no
    material values (an OBJ's .mtl can change beside it). Callers must not modify a mesh they are given: what a bake
    derives from a kept mesh alone is kept with it too (`Mesh.derived`), and counts against the budget."""
    global _kept, _kept_budget
    _kept = {} if _kept is None else _kept
    _kept_budget = int(budget_bytes)


def _mesh_bytes(mesh) -> int:
    derived = [a for value in (mesh.kept or {}).values() for a in (value if isinstance(value, tuple) else (value,))]
    return sum(getattr(a, "nbytes", 0) for a in (mesh.positions, mesh.triangles, mesh.corner_normals,
                                                 mesh.corner_uvs, mesh.corner_colors, mesh.face_ids, mesh.mesh_ids,
                                                 mesh.material_ids, *derived))


def _self_contained(mesh) -> bool:
    from baker.mesh import Material

    plain = Material()
    return all(m.base_color_texture is None and m.metallic_roughness_texture is None and m.emissive_texture is None
               and tuple(m.base_color) == plain.base_color and tuple(m.emissive) == plain.emissive
               and (m.metallic, m.roughness, m.opacity) == (plain.metallic, plain.roughness, plain.opacity)
               for m in mesh.materials)


def load_mesh(path: str | os.PathLike, *, require_uvs: bool = False, role: str = "mesh",
              uv_set: str | int | None = None):
    """Read a mesh file into a `baker.mesh.Mesh`, dispatching on the file's extension.

    require_uvs: refuse a mesh without UV coordinates (the low-poly mesh of a bake needs them).
    role: what the file is for ("low", "high", "cage" or any words), named in error messages.
    uv_set: which UV set becomes corner_uvs, by name or number (0 = the first), in FBX and USD files.
    Where keep_loaded_meshes was called, an unchanged file's mesh is the one read before.
    """
    if _kept is None:
        return _read(path, require_uvs, role, uv_set)
    try:
        st = os.stat(path)
        key = (os.path.realpath(path), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, require_uvs, role,
               None if uv_set is None else str(uv_set))
    except OSError:
        return _read(path, require_uvs, role, uv_set)  # and its error
    mesh = _kept.pop(key, None)
    if mesh is None:
        mesh = _read(path, require_uvs, role, uv_set)
        if not (_self_contained(mesh) and _mesh_bytes(mesh) <= _kept_budget):
            return mesh
        mesh.kept = {}
    _kept[key] = mesh  # the newest last
    while sum(_mesh_bytes(m) for m in _kept.values()) > _kept_budget:
        del _kept[next(iter(_kept))]
    return mesh


def _read(path, require_uvs: bool, role: str, uv_set):
    p = Path(path)
    label = _label(path, role)
    ext = p.suffix.lower()
    if ext not in READERS:
        known = ", ".join(sorted(READERS))
        what = f"extension {ext!r}" if ext else "no extension"
        raise MeshError(f"{label}: unknown mesh format ({what}); meshbake reads {known}")
    try:
        if not p.exists():
            raise MeshError(f"{label}: file not found")
        if not p.is_file():
            raise MeshError(f"{label}: not a regular file")
    except OSError as exc:
        raise MeshError(f"{label}: cannot access file: {exc.strerror or exc}") from None
    check_uv_set(p, uv_set, label)
    module, func = READERS[ext]
    reader = getattr(importlib.import_module(module), func)
    if uv_set is not None and module in UV_SETS:
        return reader(p, label, require_uvs=require_uvs, uv_set=uv_set)
    return reader(p, label, require_uvs=require_uvs)
