"""The bake of a job whose low file holds the high parts too (match: name, no high upload): the file's `_low`
parts are the low mesh and its `_high` parts the high mesh (service.uploads.groups), then the bake goes on as
baker.pipeline.bake_files does for two files (baker.pipeline.bake_loaded).

The low side is read with settings.uv_set and the high side without, as two uploads would be read; the file is
read once when no uv_set is asked for.
"""
from __future__ import annotations

import time
from pathlib import Path

from baker.errors import MeshError

from ..uploads.groups import missing_uvs, select


def bake_one_file(pipeline, path: Path, outdir: Path, settings, *, cage: Path | None = None, progress=None,
                  cancel=None):
    """pipeline.bake_files(path, path, ...) with the file split by part names. Returns (report, outputs)."""
    from baker.io import load_mesh

    t0 = time.perf_counter()
    if progress:
        progress("load", 0.0)
    whole = load_mesh(path, role="low", uv_set=settings.uv_set)
    low = select(whole, "low")
    high = select(whole if settings.uv_set is None else load_mesh(path, role="high"), "high")
    del whole
    if low.triangle_count == 0 or high.triangle_count == 0:
        raise MeshError(f"{path.name}: with no high upload the file needs both <name>_low and <name>_high parts",
                        field="low" if low.triangle_count == 0 else "high")
    if missing_uvs(low).any():
        raise MeshError(f"low: the _low parts of {path.name} have triangles without UVs; the maps are baked into "
                        "the low mesh's UV layout", field="low")
    cage_mesh = load_mesh(cage, role="cage") if cage is not None else None
    loads = 1 + (settings.uv_set is not None) + (cage is not None)
    return pipeline.bake_loaded(low, high, outdir, settings, cage=cage_mesh, loads=loads, started=t0,
                                progress=progress, cancel=cancel, memory_limit=pipeline.DEFAULT_MEMORY_LIMIT)
