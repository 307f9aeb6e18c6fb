"""Bake groups (match: name) at submission, and one low file that holds the high parts too.

The names are checked by baker.groups.plan_groups itself, on stand-in meshes of one triangle per part (what the
quick look read), so a submission is refused with the words a bake would fail with, before it is queued.

One file for both sides: with match: name and no high upload, the low file's `<name>_low` parts are the low mesh
and its `<name>_high` parts the high mesh, as if exported apart. Every part must say which it is; `_cage` parts
are refused (a cage goes as its own upload, with the low mesh's triangles, or as cage_offset).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from baker.errors import MeshError
from baker.groups import HIGH, LOW, plan_groups
from baker.mesh import Mesh

CAGE = "_cage"
SUFFIXES = {"low": LOW, "high": HIGH, "cage": CAGE}


def side_of(name: str) -> str | None:
    """low, high or cage by the part name's suffix (any letter case, as baker.groups matches), or None."""
    lower = name.lower()
    for side, suffix in SUFFIXES.items():
        if lower.endswith(suffix) and len(name) > len(suffix):
            return side
    return None


def missing_uvs(mesh: Mesh) -> np.ndarray:
    """Per triangle: it had no UVs in the file (the loaders set those corners to (0, 0) and count them)."""
    if mesh.corner_uvs is None:
        return np.ones(mesh.triangle_count, bool)
    if not mesh.stats.get("uv_missing"):
        return np.zeros(mesh.triangle_count, bool)
    return (mesh.corner_uvs == 0).all(axis=(1, 2))


def split_sides(filename: str, parts: list[dict]) -> tuple[list[dict], list[dict]]:
    """The low and high parts of one file holding both. Refuses a file that does not say which part is which."""
    sides: dict[str, list[dict]] = {"low": [], "high": [], "cage": []}
    for part in parts:
        side = side_of(part["name"])
        if side is None:
            raise MeshError(f"low: {filename} holds the part {part['name']!r}, whose name ends in neither _low nor "
                            "_high; with match: name and no high upload, the low file holds both sides and each "
                            "part's name says which it is (rename it, or upload the high mesh as high)", field="low")
        sides[side].append(part)
    if sides["cage"]:
        raise MeshError(f"low: {filename} holds the cage part {sides['cage'][0]['name']!r}; a cage is not read from "
                        "the low file: upload it as cage, or use cage_offset", field="low")
    if not sides["high"]:
        raise MeshError(f"high is required: {filename} holds no <name>_high parts to bake from (with match: name "
                        "and no high upload, the high mesh is the low file's _high parts)", field="high")
    if not sides["low"]:
        raise MeshError(f"low: {filename} holds no <name>_low parts to bake into", field="low")
    missing = sum(p["uv_missing"] for p in sides["low"])
    if missing:
        total = sum(p["triangles"] for p in sides["low"])
        what = "have no UVs" if missing == total else f"have {missing:,} of {total:,} triangles without UVs"
        raise MeshError(f"low: the _low parts of {filename} {what}; the maps are baked into the low mesh's UV "
                        "layout", field="low")
    return sides["low"], sides["high"]


def _stand_in(parts: list[dict], source: str) -> Mesh:
    n = len(parts)
    return Mesh(np.zeros((3, 3)), np.zeros((n, 3), np.int32), np.zeros((n, 3, 3), np.float32),
                mesh_ids=np.arange(n, dtype=np.int32), mesh_names=[p["name"] for p in parts], source=source)


def check_names(settings, low_name: str, low_parts: list[dict], high_name: str, high_parts: list[dict]) -> None:
    """Refuse names that cannot be matched, with plan_groups' own messages (naming the client's files)."""
    plan_groups(_stand_in(low_parts, low_name), _stand_in(high_parts, high_name), settings)


def select(mesh: Mesh, side: str) -> Mesh:
    """The parts of mesh on one side (by name), as their own mesh: vertices renumbered, everything else kept."""
    names = mesh.mesh_names
    wanted = np.array([side_of(str(n)) == side for n in names], bool)
    keep = wanted[mesh.mesh_ids] if len(names) else np.zeros(mesh.triangle_count, bool)
    used, inverse = np.unique(mesh.triangles[keep], return_inverse=True)
    ids, id_inverse = np.unique(mesh.mesh_ids[keep], return_inverse=True)

    def rows(a):
        return None if a is None else a[keep]

    stats = dict(mesh.stats, triangles=int(keep.sum()), vertices=len(used))
    stats["uv_missing"] = int(missing_uvs(mesh)[keep].sum()) if mesh.corner_uvs is not None else 0
    return dataclasses.replace(
        mesh, positions=mesh.positions[used], triangles=inverse.reshape(-1, 3).astype(mesh.triangles.dtype),
        corner_normals=mesh.corner_normals[keep], corner_uvs=rows(mesh.corner_uvs),
        corner_colors=rows(mesh.corner_colors), face_ids=mesh.face_ids[keep],
        mesh_ids=id_inverse.astype(mesh.mesh_ids.dtype), material_ids=mesh.material_ids[keep],
        mesh_names=[names[i] for i in ids], stats=stats)
