"""The bake of a job whose low file holds the high parts too (match: name, no high upload): the file's `_low`
parts are the low mesh and its `_high` parts the high mesh (service.uploads.groups), then the bake goes on as
baker.pipeline.bake_files does for two files (a copy of its body after loading: bake_files takes paths only, so
keep the two alike; a bake_files that took loaded meshes would end the copy).

The low side is read with settings.uv_set and the high side without, as two uploads would be read; the file is
read once when no uv_set is asked for.
"""
from __future__ import annotations

import json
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
    load_s = time.perf_counter() - t0
    if settings.tiles is not None:
        from baker.udim import bake_files_tiles

        return bake_files_tiles(low, high, cage_mesh, outdir, settings, load_s, t0, progress=progress, cancel=cancel,
                                memory_limit=pipeline.DEFAULT_MEMORY_LIMIT)
    # From here as pipeline.bake_files: PNG maps streamed to their files band by band (the same memory budget)
    Path(outdir).mkdir(parents=True, exist_ok=True)
    streams = None if settings.fill else pipeline.MapStreams(Path(outdir), settings, glb=settings.space == "tangent")
    try:
        result = pipeline.bake(low, high, settings, cage=cage_mesh, progress=progress, cancel=cancel,
                               memory_limit=pipeline.DEFAULT_MEMORY_LIMIT, sink=streams)
        result.report["memory_estimate_bytes"] = pipeline.estimate_memory(low, high, settings,
                                                                          streamed=streams is not None)
        loads = 1 + (settings.uv_set is not None) + (cage is not None)
        result.report["stages"].insert(0, {"stage": "LoadMeshes", "count": loads, "self_s": round(load_s, 6),
                                           "total_s": round(load_s, 6), "depth": 0})
        outputs = pipeline.write_outputs(result, outdir, settings, streams=streams)
    except BaseException:
        if streams is not None:
            streams.abort()  # no half-written map is left behind
        raise
    result.report["total_s"] = round(time.perf_counter() - t0, 6)
    (Path(outdir) / "report.json").write_text(json.dumps(result.report, indent=2))
    if progress:
        progress("done", 1.0)
    return result.report, outputs
