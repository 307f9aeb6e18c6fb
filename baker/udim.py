"""UDIM tiles: one image per tile of the low mesh's UV layout, from one voxel grid of the high mesh.

Tile 1001 covers UV [0, 1) x [0, 1), 1002 the next to the right, ten across: tile = 1001 + floor(u) + 10 floor(v).
A triangle belongs to the tile that holds its UV centroid. Each tile is baked as an ordinary bake of the whole
low mesh with its UVs shifted by the tile's corner, so the tile's charts fill [0, 1] and every other triangle
falls outside the image and makes no fragments: tangents, default ray distances and cages are the whole
mesh's, exactly as in a single-tile bake, and the grid over the high mesh is built once for all tiles.
"""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from .errors import MeshError, SettingsError


def tile_offset(tile: int) -> tuple[int, int]:
    """(column, row) of a UDIM tile: 1001 -> (0, 0), 1002 -> (1, 0), 1011 -> (0, 1)."""
    return (tile - 1001) % 10, (tile - 1001) // 10


def triangle_tiles(corner_uvs: np.ndarray) -> np.ndarray:
    """(T,) the UDIM tile of each triangle's UV centroid; 0 where it lies outside tiles 1001 to 1100."""
    c = np.asarray(corner_uvs, np.float64).mean(axis=1)
    with np.errstate(invalid="ignore"):
        col, row = np.floor(c[:, 0]), np.floor(c[:, 1])
        ok = (col >= 0) & (col < 10) & (row >= 0) & (row < 10)
    tiles = np.zeros(len(c), np.int64)
    tiles[ok] = 1001 + col[ok].astype(np.int64) + 10 * row[ok].astype(np.int64)
    return tiles


def tiles_to_bake(low, settings) -> list[int]:
    """The tiles `settings.tiles` asks for: every tile with triangles for "auto", else the list (each must be used)."""
    tiles = triangle_tiles(low.corner_uvs)
    used = sorted(int(t) for t in np.unique(tiles) if t)
    if settings.tiles == "auto":
        if not used:
            raise MeshError(f"{low.source or 'the low-poly mesh'}: no UVs lie in UDIM tiles 1001 to 1100",
                            field="low")
        return used
    empty = [t for t in settings.tiles if t not in used]
    if empty:
        have = ", ".join(map(str, used)) or "none"
        raise SettingsError(f"UDIM tile {empty[0]} has no triangles of the low-poly mesh (its tiles: {have})",
                            field="tiles")
    return list(settings.tiles)


def bake_tiles(low, high, settings, *, cage=None, progress=None, cancel=None, memory_limit=None,
               on_tile=None) -> tuple[dict[int, object], dict]:
    """Bake every tile of settings.tiles. Returns ({tile: BakeResult}, the combined report).

    on_tile(tile, result): called as each tile finishes; the result is then not kept (its images can be large).
    """
    from .pipeline import _check_inputs, _ray_distances, bake
    from .voxelize import voxelize

    _check_inputs(low, high, cage)
    tiles = tiles_to_bake(low, settings)
    front, back = _ray_distances(low, settings)  # the whole mesh's defaults, as a single-tile bake has
    tile_settings = settings.model_copy(update={"front": front, "back": back, "tiles": None})
    t0 = time.perf_counter()
    grid = voxelize(high.positions, high.triangles, settings.grid)
    voxelize_s = time.perf_counter() - t0
    of_triangle = triangle_tiles(low.corner_uvs)
    results: dict[int, object] = {}
    per_tile: dict = {}
    first = None
    for i, tile in enumerate(tiles):
        col, row = tile_offset(tile)
        shifted = dataclasses.replace(low, corner_uvs=low.corner_uvs - np.array([col, row], np.float64))

        def tile_progress(stage, fraction, i=i):
            if progress:
                progress(stage, (i + fraction) / len(tiles))

        result = bake(shifted, high, tile_settings, cage=cage, progress=tile_progress, cancel=cancel,
                      memory_limit=memory_limit, grid=grid)
        rep = result.report
        per_tile[str(tile)] = {"triangles": int((of_triangle == tile).sum()), "fragments": rep["fragments"],
                               "rays": {k: rep["rays"][k] for k in ("cast", "hits", "misses", "fallback")},
                               "coverage": rep["coverage"], "total_s": rep["total_s"]}
        if first is None:
            first = rep
        if on_tile is not None:
            on_tile(tile, result)
        else:
            results[tile] = result
    report = dict(first)
    report["settings"] = settings.model_dump(mode="json")
    report["tiles"] = tiles
    report["tile_reports"] = per_tile
    report["triangles_outside_tiles"] = int(np.isin(of_triangle, tiles, invert=True).sum())
    report["grid_built_s"] = round(voxelize_s, 6)
    totals = {k: sum(t["rays"][k] for t in per_tile.values()) for k in ("cast", "hits", "misses", "fallback")}
    report["rays"] = {**first["rays"], **totals}
    report["fragments"] = sum(t["fragments"] for t in per_tile.values())
    report["coverage"] = {k: sum(t["coverage"][k] for t in per_tile.values()) for k in first["coverage"]}
    report["total_s"] = round(sum(t["total_s"] for t in per_tile.values()) + voxelize_s, 6)
    return results, report


def bake_files_tiles(low, high, cage, outdir, settings, load_s, t0, *, progress=None, cancel=None,
                     memory_limit=None):
    """bake_files for UDIM settings: OUTDIR/<map>.<tile>.<ext> for every map and tile, and report.json."""
    import json

    from .encode import write_image
    from .pipeline import EXTENSIONS, OutputFile, estimate_memory, map_format

    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    outputs = []
    encode_s: dict = {}

    def write(tile, result):
        for name, image in result.images.items():
            fmt, colorspace = map_format(settings, name)
            path = out / f"{name}.{tile}.{EXTENSIONS[fmt]}"
            start = time.perf_counter()
            write_image(path, image, fmt, colorspace)
            encode_s[f"{name}.{tile}"] = round(time.perf_counter() - start, 6)
            outputs.append(OutputFile(f"{name}.{tile}", fmt, path))

    _, report = bake_tiles(low, high, settings, cage=cage, progress=progress, cancel=cancel,
                           memory_limit=memory_limit, on_tile=write)
    report["encode_s"] = encode_s
    report["memory_estimate_bytes"] = estimate_memory(low, high, settings)
    report["stages"] = [{"stage": "LoadMeshes", "count": 2 + (cage is not None), "self_s": round(load_s, 6),
                         "total_s": round(load_s, 6), "depth": 0}, *report["stages"]]
    report["total_s"] = round(time.perf_counter() - t0, 6)
    report_path = out / "report.json"
    report_path.write_text(json.dumps(report, indent=2))
    outputs.append(OutputFile("report", "json", report_path))
    if progress:
        progress("done", 1.0)
    return report, outputs
