"""Fallback for formats trimesh reads (PLY, STL, OFF). Imported, with trimesh, only when such a file is read.

Positions are welded by exact equality (STL stores three unshared corners per triangle) and normals
are always baker.mesh.smooth_normals. UVs come from trimesh's texture visuals where the file has
them (PLY with s/t or u/v, already in the OBJ convention); per-vertex colours are read as given.
Scenes with several geometries are concatenated into one part named after the file.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from baker.errors import MeshError
from baker.io import _common
from baker.mesh import Mesh


def load_other(path: Path, label: str, *, require_uvs: bool = False) -> Mesh:
    import trimesh  # lazy: 0.7 s of imports

    try:
        loaded = trimesh.load(str(path), force="mesh", process=False)
    except MeshError:
        raise
    except Exception as exc:  # trimesh raises many types for bad files; all are the file's fault here
        raise MeshError(f"{label}: cannot read {path.suffix.lstrip('.').upper()} file: {exc}") from None
    if not isinstance(loaded, trimesh.Trimesh):
        raise MeshError(f"{label}: the file holds no triangle mesh")
    positions = np.asarray(loaded.vertices, dtype=np.float64).reshape(-1, 3)
    faces = np.asarray(loaded.faces, dtype=np.int64).reshape(-1, 3)
    if len(faces) and (faces.min() < 0 or faces.max() >= len(positions)):
        raise MeshError(f"{label}: a face refers to a vertex that does not exist")
    if not np.isfinite(positions).all():
        k = int((~np.isfinite(positions).all(axis=1)).sum())
        raise MeshError(f"{label}: {k:,} of {len(positions):,} vertices have NaN or infinite coordinates")

    corner_uvs = None
    uv = getattr(loaded.visual, "uv", None)
    if uv is not None and len(uv) == len(positions):
        corner_uvs = np.asarray(uv, dtype=np.float64)[faces]
    corner_colors = None
    if getattr(loaded.visual, "kind", None) == "vertex":
        vc = np.asarray(loaded.visual.vertex_colors, dtype=np.float32)
        if len(vc) == len(positions):
            corner_colors = (vc[:, :4] / 255.0)[faces]

    welded, remap = _common.weld(positions)
    return _common.finish(
        label,
        positions=welded,
        triangles=remap[faces],
        corner_uvs=corner_uvs,
        corner_colors=corner_colors,
        face_ids=np.arange(len(faces)),
        mesh_names=[path.stem or "mesh"],
        source=str(path),
        stats={"format": path.suffix.lstrip(".").lower(), "warnings": []},
        require_uvs=require_uvs,
    )
