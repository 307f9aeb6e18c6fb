"""The bake, stage by stage: voxelize → tangents → fragment → raycast → shade → accumulate → fill → encode.

Every stage is a plain function over numpy arrays with numba kernels inside. Big maps run in bands of texel rows,
so the fragment and hit arrays stay bounded whatever the map size.
"""
from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from . import __version__
from .errors import Canceled, LimitError, MeshError, SettingsError
from .mesh import Mesh
from .settings import BakeSettings, default_distance

Progress = Callable[[str, float], None]  # (stage name, fraction of the whole bake 0..1)
CancelCheck = Callable[[], bool]  # returns True when the bake should stop; bake raises baker.errors.Canceled

# About 100 MB of fragment, hit and value arrays per band. Twice that measured 0.05 to 0.1 s faster on a 16-sample
# Spot 2048² bake (6 bands instead of 11) but peaked at 1209 MiB instead of 843: not worth a worker's memory.
MAX_FRAGMENTS_PER_BAND = 1 << 22
# A one-shot `meshbake bake` bakes in smaller bands, for a lower peak: Spot 2048² peaked at 476 MiB in one band and
# 330 MiB in three, Spot 4096² at 686 and 368 MiB, in the same time within this machine's noise. A process that
# keeps its heap for the next bake (keep_freed_memory: the daemon, workers) pays per band instead (measured: a
# warm Spot 4096² bake took 1.50 s in 3 bands, 1.92 s in 11), and uses the larger ones.
FRESH_FRAGMENTS_PER_BAND = 1 << 20
_heap_kept = False
MAX_BUFFER_BYTES_PER_BAND = 256 << 20  # the band's accumulation buffer and coverage
MAX_BAND_BYTES = 448 << 20  # all of one band: fragments, hits, values, buffer and the band's resolved images
# The footprint's pairs cost about 60 bytes each while it casts; past this many the walk casts (see bake)
FOOTPRINT_PAIRS_PER_TRIANGLE = 2
FOOTPRINT_PAIRS_MIN = 1 << 21
CHUNK = 1 << 20  # fragments per kernel call: the grain of progress reports and cancel checks
FLAT_TANGENT = (0.5, 0.5, 1.0)  # empty texels of a tangent-space map, as Blender writes them
EXTENSIONS = {"png8": "png", "png16": "png", "exr": "exr"}


@dataclass
class OutputFile:
    map: str  # "normal", "ao", ...
    format: str  # "png8" | "png16" | "exr"
    path: Path  # OUTDIR/<map>.<ext>, or report.json (map "report")


@dataclass
class BakeResult:
    images: dict[str, np.ndarray]  # map name -> float32 (H, W, C), values as encoded, row 0 = top
    report: dict = field(default_factory=dict)  # JSON-able: stages, grid, rays, settings, versions
    low: Mesh | None = None  # the low mesh and the tangent frame the bake used, for low_baked.glb
    tangents: np.ndarray | None = None
    signs: np.ndarray | None = None


def _ray_distances(low: Mesh, settings: BakeSettings) -> tuple[float, float]:
    diagonal = low.diagonal()
    front = settings.front if settings.front is not None else default_distance(diagonal)
    back = settings.back if settings.back is not None else front
    if not (front + back > 0):
        raise SettingsError("front + back must be greater than 0, or rays have no length", field="front")
    return float(front), float(back)


def _check_inputs(low: Mesh, high: Mesh, cage: Mesh | None) -> None:
    if low.corner_uvs is None:
        raise MeshError(f"{low.source or 'the low-poly mesh'} has no UVs: the low-poly mesh needs a UV layout")
    if low.triangle_count == 0:
        raise MeshError(f"{low.source or 'the low-poly mesh'} has no triangles")
    if high.triangle_count == 0:
        raise MeshError(f"{high.source or 'the high-poly mesh'} has no triangles")
    if cage is not None and (len(cage.positions) != len(low.positions)
                             or not np.array_equal(cage.triangles, low.triangles)):
        raise MeshError(
            f"the cage does not match the low-poly mesh: it has {len(cage.positions)} vertices and "
            f"{cage.triangle_count} triangles, the low-poly mesh {len(low.positions)} and {low.triangle_count}, "
            "with the same triangles in the same order", field="cage")


def _frame(low: Mesh, settings: BakeSettings, prof) -> tuple[np.ndarray, np.ndarray]:
    if settings.space != "tangent":
        return np.zeros((1, 3, 3), np.float32), np.ones((1, 3), np.float32)
    from .tangents import compute_tangents

    with prof.stage("Tangents", low.triangle_count):
        tangents, signs = compute_tangents(low, settings.tangents)
    return np.ascontiguousarray(tangents, np.float32), np.ascontiguousarray(signs, np.float32)


def _fragments_estimate(corner_uvs: np.ndarray, width: int, height: int, sub: int) -> float:
    """Fragments a bake will make: the UV area in texels (plus a fifth for chart edges) times the samples."""
    from .fragment import uv_area_texels

    return float(np.nansum(uv_area_texels(corner_uvs, width, height))) * sub * sub * 1.2 + 1


def _row_bytes(fragments: float, width: int, height: int, channels: int) -> float:
    """Bytes one texel row costs while its band is baked: its share of the fragment, hit and value arrays, its
    accumulation buffer and coverage, and its resolved images (the normal's 3 channels and 3 per other map)."""
    return fragments / height * (40 + 4 * channels) + width * (4 * (channels + 1) + 4 * (channels - 1) + 8)


def _bands(corner_uvs: np.ndarray, width: int, height: int, sub: int, channels: int,
           max_fragments: int = MAX_FRAGMENTS_PER_BAND) -> list[tuple[int, int]]:
    """Row bands that keep the fragment lists and the accumulation buffer of one band bounded.

    Fragments are estimated from the UV area (spread evenly over rows).
    """
    estimate = _fragments_estimate(corner_uvs, width, height, sub)
    by_fragments = math.ceil(estimate / max_fragments)
    by_buffer = math.ceil(width * height * (channels + 1) * 4 / MAX_BUFFER_BYTES_PER_BAND)
    by_total = math.ceil(height * _row_bytes(estimate, width, height, channels) / MAX_BAND_BYTES)
    n = max(1, by_fragments, by_buffer, by_total)
    rows = math.ceil(height / n)
    return [(r, min(r + rows, height)) for r in range(0, height, rows)]


DEFAULT_MEMORY_LIMIT = int(1.75 * 2**30)  # fits a 2 GiB container with room for the interpreter


OCCLUSION_MAPS = ("ao", "bentnormal", "thickness")  # they build a BVH over the high mesh (baker.occlusion)


def estimate_memory(low: Mesh, high: Mesh, settings: BakeSettings, *, streamed: bool = False) -> int:
    """Peak bytes a bake will need, from its sizes alone: meshes, grids, kept images, one band, encoding.

    streamed: PNG maps go to their files band by band (bake_files), so only EXR maps, the miss and fragment
    images and the coverage masks are held whole; `fill` needs every image whole.
    """
    from .maps import accumulated
    from .voxelize import resolution_for

    t, w, h = high.triangle_count, *settings.size
    lo, hi = high.bounds()
    extent = np.maximum(hi - lo, 1e-12)
    n = settings.grid or resolution_for(t)
    voxels = min(float(np.prod(np.ceil(extent / (extent.max() / n)))), 2**24)
    mesh = t * (12 + 36 + (48 if high.corner_uvs is not None else 0)) + len(high.positions) * 24
    grid = voxels * 4 + t * (96 + 4 * 3 + 8 * 3 + 8)
    if any(m in OCCLUSION_MAPS for m in settings.maps):
        grid += t * 300  # the occlusion BVH: nodes, links, parents, leaf triangles, and its build's scratch
    whole = settings.fill or not streamed
    kept = sum(1 if m == "miss" else 3 for m in settings.maps
               if whole or m in ("miss", "fragments") or map_format(settings, m)[0] == "exr")
    images = w * h * (4 * kept + 2)  # + the covered and missed masks
    sub = int(round(math.sqrt(settings.samples)))
    channels = 4 + 3 * len(accumulated(settings.maps))
    first, last = _bands(low.corner_uvs, w, h, sub, channels)[0] if low.corner_uvs is not None else (0, h)
    rows = min(h, last - first + (0 if settings.fill else 2 * settings.padding))
    fragments = _fragments_estimate(low.corner_uvs, w, h, sub) if low.corner_uvs is not None else w * h
    band = rows * _row_bytes(fragments, w, h, channels)
    encode = (w * rows if streamed and not settings.fill else w * h) * 3 * 2 * 2.5
    low_mesh = low.triangle_count * 400
    # A tenth for the heap's fragmentation: a worker that keeps freed pages (keep_freed_memory) measured 1.59 GiB
    # on the 8192² normal+AO+height bake that peaks at 1.45 GiB in a fresh process.
    return int(1.1 * (150 * 2**20 + mesh + grid + images + band + encode + low_mesh))


def bake(low: Mesh, high: Mesh, settings: BakeSettings, *, cage: Mesh | None = None,
         progress: Progress | None = None, cancel: CancelCheck | None = None,
         memory_limit: int | None = None, grid=None, sink: "MapStreams | None" = None) -> BakeResult:
    """Bake the maps of `settings` from high onto low's UV layout.

    With memory_limit (bytes), a bake whose estimated peak would pass it is refused before it starts.
    grid: the high mesh's voxel grid when the caller built it already (UDIM tiles share one; baker.udim).
    sink: takes the maps it wants band by band, top to bottom, as they are finished (bake_files streams PNG
    maps to their files this way); those maps are then absent from the result's images.
    """
    from .accumulate import accumulate, missed_texels, new_buffer, resolve_channels, resolve_normals
    from .fragment import fragment
    from .maps import REGISTRY, Hits, SampleContext, accumulated
    from .raycast import cast_samples
    from .report import Profile
    from .shade import shade_groups, shade_normals
    from .voxelize import voxelize

    prof = Profile()
    report_progress = progress or (lambda stage, fraction: None)

    def check_cancel():
        if cancel is not None and cancel():
            raise Canceled("the bake was canceled")

    _check_inputs(low, high, cage)
    need = estimate_memory(low, high, settings, streamed=sink is not None)  # once: the high mesh's bounds cost
    if memory_limit is not None and need > memory_limit:
        raise LimitError(f"this bake needs about {need / 2**30:.2f} GiB, over the memory limit of "
                         f"{memory_limit / 2**30:.2f} GiB: lower the size or the maps, or raise the limit",
                         field="memory_limit")
    missing = [m for m in settings.maps if m not in REGISTRY]
    if missing:
        raise SettingsError(f"map {missing[0]!r} is not available in this version", field="maps")
    aux = accumulated(settings.maps)
    front, back = _ray_distances(low, settings)
    width, height = settings.size
    sub = int(round(math.sqrt(settings.samples)))
    low_corners = np.ascontiguousarray(low.corner_positions(), np.float64)
    low_normals = np.ascontiguousarray(low.corner_normals, np.float32)
    high_normals = np.ascontiguousarray(high.corner_normals, np.float32)
    # The outside-in cast without a cage runs by footprint (baker.footprint): the same hits as the walk, faster
    # on every benchmark pair (half the time for Spot with 16 samples; pairing included against the grid's
    # build: 0.71x for the 1.3M-triangle sphere), and no voxel grid unless a low triangle the footprint cannot
    # take needs one. Rays long against the meshes would pair each high triangle
    # with many low ones; past a cap on the pairs the walk casts. Bakes whose maps need the grid anyway
    # (secondary rays, hit geometry) keep the walk: the footprint's records and pairs would sit beside the grid.
    by_footprint = (settings.rays == "outside-in" and cage is None and settings.cage_offset is None
                    and settings.fallback != "nearest" and settings.match != "name" and not aux)
    pairs = records = None
    if by_footprint:
        from .footprint import pair_triangles
        from .raycast import mesh_records

        report_progress("pair", 0.0)
        with prof.stage("PairTriangles", high.triangle_count):
            pairs = pair_triangles(low_corners, low_normals, high.positions, high.triangles, front, back,
                                   FOOTPRINT_PAIRS_PER_TRIANGLE * high.triangle_count + FOOTPRINT_PAIRS_MIN)
            if pairs is not None:
                records = grid.records if grid is not None else high.derived(
                    "records", lambda: mesh_records(high.positions, high.triangles))
    needs_grid = pairs is None or not pairs.suitable.all()
    plan = group_grids = None
    if needs_grid:
        report_progress("voxelize", 0.0)
        with prof.stage("VoxelizeMesh", high.triangle_count):
            if grid is None:
                grid = voxelize(high.positions, high.triangles, settings.grid)
            if settings.match == "name":  # bake groups: one grid per group as well (baker.groups)
                from .groups import build_grids, plan_groups

                plan = plan_groups(low, high, settings)
                group_grids = build_grids(plan, high, settings.grid)
    check_cancel()

    def walk_grid():  # for samples the footprint leaves to the walk: built on first need if not above
        nonlocal grid
        if grid is None:
            grid = voxelize(high.positions, high.triangles, settings.grid)
        return grid

    tangents, signs = _frame(low, settings, prof)
    cage_corners = None
    if cage is not None:
        cage_corners = np.ascontiguousarray(cage.corner_positions(), np.float64)
    elif settings.cage_offset is not None:
        from .mesh import smooth_normals

        push = smooth_normals(low.positions, low.triangles)  # averaged across hard edges: no gaps at splits
        cage_corners = low_corners + settings.cage_offset * push.astype(np.float64)

    ctx = SampleContext(settings, grid, low, high, low_corners, low_normals, high_normals, tangents, signs,
                        front, back, (plan, group_grids) if plan is not None else None)
    high_corners = None
    if settings.fallback == "nearest":
        high_corners = np.ascontiguousarray(high.corner_positions(), np.float64)
    tally = RayTally(front, back, cage_corners is not None)
    fragments_total = 0
    channels = 4 + 3 * len(aux)
    # (estimate_memory counts the larger bands of a process that keeps its heap: never less than this bake needs)
    bands = _bands(low.corner_uvs, width, height, sub, channels,
                   MAX_FRAGMENTS_PER_BAND if _heap_kept else min(MAX_FRAGMENTS_PER_BAND, FRESH_FRAGMENTS_PER_BAND))
    # Padding reaches `padding` texels, so each band is baked with that many rows of halo on both sides and
    # only its own rows are kept: the result is the same as one whole-image pass. Each row is cast once: a band
    # casts the rows below the last one its predecessor cast, and takes the rows above from the predecessor's
    # buffer (casting every halo again cost a 16-sample 2048² bake 16% more rays, over its 11 bands).
    halo = 0 if settings.fill else settings.padding
    cast_end = 0  # rows [0, cast_end) are cast and accumulated; the last window's are in band_buffer
    window_start = 0
    background = FLAT_TANGENT if settings.space == "tangent" else (0.0, 0.0, 0.0)
    images: dict[str, np.ndarray] = {}
    covered = np.zeros((height, width), np.bool_)
    missed = np.zeros((height, width), np.bool_)
    report_maps: dict = {}

    # One buffer and one value array serve every band: fresh pages cost the kernel a page fault and a zeroing
    # each (measured at about 1 GB/s here), refilling them in place far less.
    most = max((min(height, r1 + halo) - max(0, r0 - halo)) * width for r0, r1 in bands)
    band_buffer, band_coverage = new_buffer(most, len(aux))
    sample_channels = channels if sub == 1 else channels - 4
    value_store = np.empty((0, sample_channels), np.float32)
    hit_store = (np.empty(0, np.int32), np.empty((0, 2), np.float32))

    def keep(name: str, band_image: np.ndarray, r0: int, r1: int, a: int) -> None:
        if sink is not None and sink.wants(name):
            with prof.stage("EncodeBands", 1):
                sink.write(name, band_image[r0 - a:r1 - a])
            return
        if name == "normal" and "normal" not in settings.maps:
            return  # accumulated for the coverage only
        if name not in images:
            images[name] = np.empty((height, width, band_image.shape[2]), np.float32)
        images[name][r0:r1] = band_image[r0 - a:r1 - a]

    with prof.stage("GenerateNormalMap"):
        for band_index, (r0, r1) in enumerate(bands):
            a, b = max(0, r0 - halo), min(height, r1 + halo)
            fresh = max(a, cast_end)  # rows [a, fresh) were cast by earlier bands
            with prof.stage("FragmentTriangle", low.triangle_count):
                # (a supersampled bake by footprint reads no sample's triangle)
                frags = fragment(low.corner_uvs, width, height, sub, (fresh, b), triangles=sub == 1 or pairs is None)
            fragments_total += len(frags)
            # per sample: every channel at one sample, only the other maps' channels when supersampled
            if len(value_store) < len(frags) and (sub == 1 or aux):
                value_store = np.empty((int(len(frags) * 1.1) + 1, sample_channels), np.float32)
            values = value_store[:len(frags)]
            if sub > 1 and pairs is None and len(hit_store[0]) < len(frags):  # the band's hits, for shade_groups
                room = int(len(frags) * 1.1) + 1
                hit_store = (np.empty(room, np.int32), np.empty((room, 2), np.float32))
            footprint_hits = None
            if pairs is not None:
                check_cancel()
                with prof.stage("RayCastFootprint", len(frags)):
                    footprint_hits = _cast_by_footprint(pairs, records, high, walk_grid, frags, low, low_corners,
                                                        low_normals, width, height, sub, (fresh, b), front, back,
                                                        settings, tally)
            for start in range(0, len(frags), CHUNK):
                check_cancel()
                part = _slice(frags, start, start + CHUNK)
                if footprint_hits is not None:
                    hit_tri, hit_bary, hit_dist, hit_kind = (a[start:start + CHUNK] for a in footprint_hits)
                else:
                    with prof.stage("RayCastVoxelGrid", len(part)):
                        if plan is None:
                            hit_tri, hit_bary, hit_dist, hit_kind = cast_samples(
                                grid, settings.rays, part, low_corners, low_normals, cage_corners, front, back,
                                settings.ignore_backfaces, high_corners)
                        else:
                            from .groups import cast_grouped

                            hit_tri, hit_bary, hit_dist, hit_kind = cast_grouped(
                                plan, group_grids, settings.rays, part, low_corners, low_normals, cage_corners,
                                front, back, settings.ignore_backfaces, high_corners)
                if footprint_hits is None:  # the footprint tallies as it casts
                    tally.add(part.texel, fresh * width, b * width, hit_kind, hit_dist)
                if sub == 1:
                    with prof.stage("ShadeNormals", len(part)):
                        shade_normals(hit_tri, hit_bary, part, high_normals, low_normals, tangents, signs,
                                      settings.space, settings.bitangent == "per-vertex", settings.green_up,
                                      values[start:start + CHUNK])
                elif footprint_hits is None:
                    hit_store[0][start:start + len(part)] = hit_tri
                    hit_store[1][start:start + len(part)] = hit_bary
                hits_part = Hits(hit_tri, hit_bary, hit_dist)
                for k, spec in enumerate(aux):
                    with prof.stage("Sample:" + spec.name, len(part)):
                        c = (4 if sub == 1 else 0) + 3 * k
                        spec.sampler(ctx, part, hits_part, values[start:start + CHUNK, c:c + 3])
                done = (band_index + (start + len(part)) / max(len(frags), 1)) / len(bands)
                report_progress("raycast", 0.05 + 0.8 * done)
            if sub > 1:  # each (low triangle, texel) group of samples summed, then shaded once
                band_hits = footprint_hits if footprint_hits is not None else hit_store
                with prof.stage("ShadeNormals", len(frags)):
                    items, item_values = shade_groups(
                        band_hits[0][:len(frags)], band_hits[1][:len(frags)], frags, values, low.corner_uvs,
                        width, height, (fresh, b), high_normals, low_normals, tangents, signs, settings.space,
                        settings.bitangent == "per-vertex", settings.green_up)
                del band_hits
            else:
                items, item_values = frags, values
            del frags, values, footprint_hits
            buffer, coverage = _band_window(band_buffer, band_coverage, a, b, fresh, window_start, width,
                                            band_index == 0)
            cast_end, window_start = b, a
            with prof.stage("Accumulate", len(items)):
                accumulate(items, item_values, buffer, coverage, first_texel=a * width)
            del items, item_values
            with prof.stage("ConvertTo32BitNormalized", 1):
                encoded, band_covered = resolve_normals(buffer, background)
                encoded = encoded.reshape(b - a, width, 3)
                band_covered = band_covered.reshape(b - a, width)
            covered[r0:r1] = band_covered[r0 - a:r1 - a]
            missed_texels(buffer, coverage, (r0 - a) * width, missed[r0:r1].reshape(-1))
            with prof.stage("FilterUncastPixels", 1):
                encoded = _pad(encoded, band_covered, settings)
            keep("normal", encoded, r0, r1, a)
            for k, spec in enumerate(aux):
                with prof.stage("Resolve:" + spec.name, 1):
                    mean = resolve_channels(buffer, 4 + 3 * k).reshape(b - a, width, 3)
                    image = spec.resolve(ctx, mean, band_covered, report_maps) if spec.resolve else mean
                    image = np.ascontiguousarray(image, np.float32)
                    image[~band_covered] = spec.background
                with prof.stage("FilterUncastPixels", 1):
                    image = _pad(image, band_covered, settings)
                keep(spec.name, image, r0, r1, a)
            check_cancel()
    report_progress("fill", 0.9)
    if settings.fill:
        from .fill import fill_all

        with prof.stage("FilterUncastPixels", 1):
            for name in list(images):
                images[name] = fill_all(images[name], covered)
    if "fragments" in settings.maps:
        from .fragment import debug_image

        with prof.stage("FragmentDebugImage", 1):
            images["fragments"] = debug_image(low.corner_uvs, width, height)
    if "miss" in settings.maps:
        images["miss"] = missed.reshape(height, width, 1).astype(np.float32)
    report_progress("encode", 0.95)
    report = {
        "baker": "meshbake " + __version__,
        "size": [width, height],
        "settings": settings.model_dump(mode="json"),
        "front": front,
        "back": back,
        "rays_rule": settings.rays,
        "tangents": {"algorithm": settings.tangents if settings.space == "tangent" else None,
                     "bitangent": settings.bitangent, "triangulation": "fan (0,1,2), (0,2,3), ...",
                     "green": "up" if settings.green_up else "down"},
        "meshes": {name: _mesh_info(m) for name, m in (("low", low), ("high", high), ("cage", cage)) if m},
        "grid": grid.stats() if grid is not None else None,
        "cast": _cast_report(pairs),
        "fragments": fragments_total,
        "bands": len(bands),
        "rays": tally.report(),
        "maps": report_maps,
        "coverage": {"texels_covered": int(covered.sum()), "texels_missed": int(missed.sum())},
        "threads": _threads(),
        "memory_estimate_bytes": need,
        "stages": prof.as_list(),
        "total_s": round(prof.measured(), 6),
    }
    if plan is not None:
        report["groups"] = plan.report
    if settings.space == "tangent":
        return BakeResult(images, report, low, tangents, signs)
    return BakeResult(images, report)


def _band_window(band_buffer, band_coverage, a: int, b: int, fresh: int, window_start: int, width: int,
                 first_band: bool):
    """The accumulation buffer and coverage of rows [a, b): rows [a, fresh) moved up from the last window
    (numpy copes with the overlap), the others cleared."""
    buffer, coverage = band_buffer[:(b - a) * width], band_coverage[:(b - a) * width]
    kept = (fresh - a) * width
    if kept:
        buffer[:kept] = band_buffer[(a - window_start) * width:(fresh - window_start) * width]
        coverage[:kept] = band_coverage[(a - window_start) * width:(fresh - window_start) * width]
    if not first_band:
        buffer[kept:].fill(0.0)
        coverage[kept:].fill(0.0)
    return buffer, coverage


def _cast_by_footprint(pairs, records, high: Mesh, walk_grid, frags, low: Mesh, low_corners, low_normals,
                       width: int, height: int, sub: int, rows: tuple[int, int], front: float, back: float,
                       settings: BakeSettings, tally: "RayTally"):
    """One band's hits by footprint; the samples of the low triangles it leaves (kind NOT_CAST) by the walk, on
    the grid that walk_grid() returns. All of them are added to the tally (every fragment of the band is in its
    rows)."""
    from .footprint import NOT_CAST, cast_footprint
    from .raycast import cast_samples, tally_hits

    *hits, cast_here = cast_footprint(pairs, records, high.positions, high.triangles, frags, low_corners, low_normals,
                                      low.corner_uvs, width, height, sub, rows, front, back, settings.ignore_backfaces,
                                      tally=(back, front + back, tally.BINS))
    tally.add_totals(*cast_here)
    left = np.flatnonzero(hits[3] == NOT_CAST)
    if len(left):
        triangle = (frags.triangle[left] if frags.triangle is not None
                    else (np.searchsorted(frags.starts, left, side="right") - 1).astype(np.int32))
        part = type(frags)(frags.texel[left], frags.area[left], triangle, frags.bary[left])
        walked = cast_samples(walk_grid(), settings.rays, part, low_corners, low_normals, None, front, back,
                              settings.ignore_backfaces)
        for whole, some in zip(hits, walked):
            whole[left] = some
        tally.add_totals(*tally_hits(part.texel, 0, width * height, walked[3], walked[2], back, front + back,
                                     tally.BINS))
    return hits


def _cast_report(pairs) -> dict:
    if pairs is None:
        return {"method": "walk"}
    return {"method": "footprint", "pairs": len(pairs), "low_triangles_walked": int((~pairs.suitable).sum())}


class RayTally:
    """Where the rays hit: counts of front, back, missed and fallback samples, and a histogram of distances."""

    BINS = 24

    def __init__(self, front: float, back: float, cage: bool):
        self.front, self.back, self.cage = front, back, cage
        self.cast = self.front_hits = self.back_hits = self.fallback = 0
        self.histogram = np.zeros(self.BINS, np.int64)
        self.largest = 0.0

    def add(self, texel: np.ndarray, lo: int, hi: int, kind: np.ndarray, distance: np.ndarray) -> None:
        """Count the samples whose texel lies in [lo, hi) (the rows a band cast; zero-area pieces, texel -1, are
        not counted)."""
        from .raycast import tally_hits

        self.add_totals(*tally_hits(texel, lo, hi, kind, distance, self.back, self.front + self.back, self.BINS))

    def add_totals(self, counts: tuple[int, int, int, int], largest: float, histogram: np.ndarray) -> None:
        """Add what raycast.tally_hits returns: (cast, front, back, fallback), largest |d|, histogram."""
        cast, front, back, fallback = counts
        self.cast += cast
        self.front_hits += front
        self.back_hits += back
        self.fallback += fallback
        self.largest = max(self.largest, largest)
        self.histogram += histogram

    def report(self) -> dict:
        hits = self.front_hits + self.back_hits
        misses = self.cast - hits - self.fallback
        share = (lambda n: round(n / self.cast, 6)) if self.cast else (lambda n: 0.0)
        edges = np.linspace(-self.back, self.front, self.BINS + 1)
        return {"cast": self.cast, "hits": hits, "misses": misses, "fallback": self.fallback,
                "fractions": {"front": share(self.front_hits), "back": share(self.back_hits),
                              "missed": share(misses), "fallback": share(self.fallback)},
                "largest_distance": self.largest,
                "distance_histogram": {"edges": [round(float(e), 6) for e in edges],
                                       "counts": [int(c) for c in self.histogram]},
                "hint": self._hint(misses)}

    def _hint(self, misses: int) -> str:
        if self.cast and misses / self.cast > 0.01:
            return "over 1% of rays missed: raise front/back, or use a cage"
        edge = self.histogram[0] + self.histogram[-1]
        if self.cast and edge > 0.05 * max(self.front_hits + self.back_hits, 1):
            return "many hits lie at the ends of the ray range: it may be too short"
        return ""


def _slice(frags, a: int, b: int):
    from .fragment import Fragments

    triangle = frags.triangle[a:b] if frags.triangle is not None else None
    return Fragments(frags.texel[a:b], frags.area[a:b], triangle, frags.bary[a:b])


def _pad(image: np.ndarray, covered: np.ndarray, settings: BakeSettings) -> np.ndarray:
    if settings.fill or settings.padding == 0:
        return image  # the whole-image fill runs once, after every band
    from .fill import pad

    out, _ = pad(image, covered, settings.padding, inplace=True)  # the band image is ours alone
    return out


def _mesh_info(mesh: Mesh) -> dict:
    return {"source": os.path.basename(mesh.source) if mesh.source else "", "triangles": mesh.triangle_count,
            "vertices": int(len(mesh.positions)), **{k: v for k, v in mesh.stats.items()
                                                     if isinstance(v, (int, float, str))}}


def _threads() -> int:
    import numba

    return int(numba.get_num_threads())


def map_format(settings: BakeSettings, name: str) -> tuple[str, str]:
    """(format, colour space) a map is written in."""
    from .maps import spec

    entry = spec(name)
    return settings.format or entry.default_format, entry.colorspace


class MapStreams:
    """The bake's sink in bake_files: PNG maps are encoded band by band into their files as the bake finishes
    each band, so an 8192² bake never holds a whole map. EXR maps, the miss and fragment images, and every map
    of a `fill` bake (which needs whole images) stay with the result and are written after it.

    With glb, the 8-bit textures of low_baked.glb are encoded alongside, into memory.
    """

    def __init__(self, outdir: Path, settings: BakeSettings, glb: bool):
        self.outdir, self.settings, self.glb = Path(outdir), settings, glb
        self.open: dict[str, tuple] = {}  # map -> (PngStream, file, temporary path, OutputFile)
        self.textures: dict[str, tuple] = {}  # glTF slot -> (PngStream, BytesIO)
        self.encode_s: dict[str, float] = {}

    def wants(self, name: str) -> bool:
        return (name in self.settings.maps and name not in ("miss", "fragments")
                and map_format(self.settings, name)[0] != "exr")

    def write(self, name: str, rows: np.ndarray) -> None:
        from .encode import PngStream

        t0 = time.perf_counter()
        if name not in self.open:
            fmt, colorspace = map_format(self.settings, name)
            path = self.outdir / f"{name}.{EXTENSIONS[fmt]}"
            tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
            f = open(tmp, "wb")
            stream = PngStream(f, self.settings.size[0], self.settings.size[1], rows.shape[2],
                               16 if fmt == "png16" else 8, colorspace)
            self.open[name] = (stream, f, tmp, OutputFile(name, fmt, path))
        self.open[name][0].write(rows)
        if self.glb:
            self._texture(name, rows)
        self.encode_s[name] = self.encode_s.get(name, 0.0) + time.perf_counter() - t0

    def _texture(self, name: str, rows: np.ndarray) -> None:
        import io

        from .encode import PngStream

        texture = _glb_texture(name, rows, self.settings)
        if texture is None:
            return
        slot, pixels, colorspace = texture
        if slot not in self.textures:
            buffer = io.BytesIO()
            self.textures[slot] = (PngStream(buffer, self.settings.size[0], self.settings.size[1],
                                             pixels.shape[2], 8, colorspace), buffer)
        self.textures[slot][0].write(pixels)

    def finish(self) -> dict[str, OutputFile]:
        """Close and rename every streamed file; returns them by map."""
        done = {}
        for name, (stream, f, tmp, output) in self.open.items():
            f.close()
            if not stream.complete:
                raise RuntimeError(f"{name}: {stream.rows} of {stream.height} rows were baked")
            os.replace(tmp, output.path)
            done[name] = output
        self.open = {}
        return done

    def glb_textures(self) -> dict[str, bytes]:
        return {slot: buffer.getvalue() for slot, (stream, buffer) in self.textures.items() if stream.complete}

    def abort(self) -> None:
        for _, f, tmp, _ in self.open.values():
            f.close()
            tmp.unlink(missing_ok=True)
        self.open = {}


def write_outputs(result: BakeResult, outdir: str | Path, settings: BakeSettings, *,
                  streams: MapStreams | None = None) -> list[OutputFile]:
    """Write every map as OUTDIR/<map>.<ext>, and report.json. streams: maps bake already wrote band by band."""
    from .encode import write_image

    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    streamed = streams.finish() if streams is not None else {}
    if streams is not None:
        for name, seconds in streams.encode_s.items():
            result.report.setdefault("encode_s", {})[name] = round(seconds, 6)
    files = []
    for name in dict.fromkeys([*settings.maps, *result.images]):
        if name in streamed:
            files.append(streamed[name])
            continue
        if name not in result.images:
            continue
        fmt, colorspace = map_format(settings, name)
        path = out / f"{name}.{EXTENSIONS[fmt]}"
        t0 = time.perf_counter()
        write_image(path, result.images[name], fmt, colorspace)
        result.report.setdefault("encode_s", {})[name] = round(time.perf_counter() - t0, 6)
        files.append(OutputFile(name, fmt, path))
    if result.tangents is not None and "normal" in settings.maps:
        path = out / "low_baked.glb"
        textures = streams.glb_textures() if streams is not None else {}
        _write_atomic(path, _baked_glb(result, settings, textures))
        files.append(OutputFile("low_baked", "glb", path))
    report_path = out / "report.json"
    report_path.write_text(json.dumps(result.report, indent=2))
    files.append(OutputFile("report", "json", report_path))
    return files


GLB_SLOTS = {"normal": ("normal", "linear"), "basecolor": ("basecolor", "srgb"), "ao": ("occlusion", "linear"),
             "emissive": ("emissive", "srgb")}


def _glb_texture(name: str, pixels: np.ndarray, settings: BakeSettings):
    """(glTF slot, pixels as the slot wants them, colour space), or None for a map glTF has no slot for.

    glTF decodes normal maps green up, and reads occlusion from the red channel.
    """
    if name not in GLB_SLOTS:
        return None
    slot, colorspace = GLB_SLOTS[name]
    if name == "normal" and not settings.green_up:
        pixels = pixels.copy()
        pixels[..., 1] = 1.0 - pixels[..., 1]
    if name == "ao":
        pixels = np.repeat(pixels[..., :1], 3, axis=2)
    return slot, pixels, colorspace


def _baked_glb(result: BakeResult, settings: BakeSettings, textures: dict[str, bytes]) -> bytes:
    """low_baked.glb: the maps glTF has a slot for, 8-bit. textures: slots already encoded (streamed maps)."""
    from .encode import encode_png
    from .export import baked_glb

    textures = dict(textures)
    for name, image in result.images.items():
        texture = _glb_texture(name, image, settings)
        if texture is not None and texture[0] not in textures:
            slot, pixels, colorspace = texture
            textures[slot] = encode_png(pixels, 8, colorspace)
    textures = {slot: textures[slot] for slot, _ in GLB_SLOTS.values() if slot in textures}
    extras = {"tangents": settings.tangents, "bitangent": settings.bitangent,
              "triangulation": result.report["tangents"]["triangulation"], "baker": result.report["baker"]}
    return baked_glb(result.low, result.tangents, result.signs, textures, extras)


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def bake_files(low: str | Path, high: str | Path, outdir: str | Path, settings: BakeSettings, *,
               cage: str | Path | None = None, progress: Progress | None = None,
               cancel: CancelCheck | None = None,
               memory_limit: int | None = DEFAULT_MEMORY_LIMIT) -> tuple[dict, list[OutputFile]]:
    """Load, bake, write every map and report.json into outdir. Returns (report, outputs)."""
    from .io import load_mesh

    t0 = time.perf_counter()
    if progress:
        progress("load", 0.0)
    low_mesh = load_mesh(low, require_uvs=True, role="low", uv_set=settings.uv_set)
    high_mesh = load_mesh(high, role="high")
    cage_mesh = load_mesh(cage, role="cage") if cage is not None else None
    return bake_loaded(low_mesh, high_mesh, outdir, settings, cage=cage_mesh, loads=2 + (cage is not None),
                       started=t0, progress=progress, cancel=cancel, memory_limit=memory_limit)


def bake_loaded(low: Mesh, high: Mesh, outdir: str | Path, settings: BakeSettings, *, cage: Mesh | None = None,
                loads: int = 2, started: float | None = None, progress: Progress | None = None,
                cancel: CancelCheck | None = None,
                memory_limit: int | None = DEFAULT_MEMORY_LIMIT) -> tuple[dict, list[OutputFile]]:
    """bake_files for meshes already loaded (started: perf_counter() when loading began, for the report's
    LoadMeshes stage and total; loads: how many files were read). PNG maps are streamed to their files."""
    t0 = time.perf_counter() if started is None else started
    load_s = time.perf_counter() - t0
    if settings.tiles is not None:  # UDIM: one image per tile, written as each tile finishes
        from .udim import bake_files_tiles

        return bake_files_tiles(low, high, cage, outdir, settings, load_s, t0, progress=progress,
                                cancel=cancel, memory_limit=memory_limit)
    Path(outdir).mkdir(parents=True, exist_ok=True)
    streams = None if settings.fill else MapStreams(Path(outdir), settings, glb=settings.space == "tangent")
    try:
        result = bake(low, high, settings, cage=cage, progress=progress, cancel=cancel,
                      memory_limit=memory_limit, sink=streams)
        result.report["stages"].insert(0, {"stage": "LoadMeshes", "count": loads, "self_s": round(load_s, 6),
                                           "total_s": round(load_s, 6), "depth": 0})
        outputs = write_outputs(result, outdir, settings, streams=streams)
    except BaseException:
        if streams is not None:
            streams.abort()  # no half-written map is left behind
        raise
    result.report["total_s"] = round(time.perf_counter() - t0, 6)
    (Path(outdir) / "report.json").write_text(json.dumps(result.report, indent=2))
    if progress:
        progress("done", 1.0)
    return result.report, outputs


def keep_freed_memory() -> bool:
    """For processes that bake again and again (the daemon, workers): serve big arrays from the heap and keep
    pages that are freed, up to 1 GiB, instead of unmapping them; such a process then bakes in the larger bands
    (MAX_FRAGMENTS_PER_BAND).

    A fresh page costs a fault and a kernel zeroing (about 1 GB/s here); glibc maps every array over 32 MiB
    afresh, so each bake paid for its buffers again (measured: 7,900 faults per warm Spot 2048² bake; 4
    after this). glibc only; elsewhere it does nothing and returns False.

    One arena for every thread, too: glibc gives a new thread an arena of its own, whose heap starts empty, so
    a bake on a new thread (the daemon's connection threads, Dramatiq's worker threads) faulted its buffers in
    again (measured: 6,500 to 26,000 faults per warm Spot 4096² bake on a new thread, and 0.3 to 1 s; 16 to 25
    with one arena).
    """
    global _heap_kept
    _heap_kept = _keep_heap()
    return _heap_kept


def reserve_heap(nbytes: int) -> bool:
    """Fault in nbytes of the kept heap now (after keep_freed_memory), so that a process's first bake does not.

    A bake's arrays come from the heap; the first bake in a process faults every page in, and on this VM a fresh
    page cost 3 to 25 µs (the host backs it too): the daemon's first warm Spot 2048² bake took 0.28 to
    0.67 s against 0.22 s for the next, 16,000 to 18,000 faults. After 384 MiB reserved, 0.24 to 0.25 s and 76
    faults; the reserve itself took 0.38 to 0.78 s, paid once at start. Returns False (and does nothing) where the
    heap is not kept: glibc would unmap the array when it is freed.
    """
    if not _heap_kept or nbytes <= 0:
        return False
    block = np.empty(int(nbytes), np.uint8)
    block.fill(1)  # written, not calloc'd: fresh heap is known to be zero, and calloc would touch nothing
    del block
    return True


def reuse_freed_memory() -> bool:
    """For a one-shot `meshbake bake` process: the same heap settings as keep_freed_memory, so the arrays that
    one stage frees serve the next stage's instead of being unmapped and faulted in afresh, but the bands stay
    small (FRESH_FRAGMENTS_PER_BAND), since there is no next bake to keep them for.

    Measured on whole one-shot commands, interleaved, 6 runs each: the 1.3M-triangle sphere at 2048² took 28%
    fewer page faults (62,600 against 87,400) and a median of 2.81 s against 3.20 s, for 7% more peak RSS (716
    against 671 MiB); Spot at 2048² 24% fewer faults, 1.90 s against 1.94 s, 2% more RSS.
    """
    return _keep_heap()


def _keep_heap() -> bool:
    import ctypes

    try:
        # glibc's soname: musl and macOS have no library of that name. (ctypes.util.find_library runs ldconfig,
        # 12 ms here: a one-shot command's start-up.)
        libc = ctypes.CDLL("libc.so.6")
        m_trim_threshold, m_mmap_max, m_arena_max = -1, -4, -8
        return (bool(libc.mallopt(m_mmap_max, 0)) and bool(libc.mallopt(m_trim_threshold, 1 << 30))
                and bool(libc.mallopt(m_arena_max, 1)))
    except (OSError, AttributeError):
        return False


def warm_up() -> None:
    """Compile or load every kernel from the cache with tiny bakes, so the first real job starts at once.

    Every map, both ray rules, both spaces, cage and fallback paths, the fills and every encoder run once:
    numba compiles per argument type, so this goes through the same code as a real job.
    """
    import tempfile

    from .maps import REGISTRY
    from .mesh import smooth_normals

    positions = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float64)
    triangles = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    uvs = positions[triangles][..., :2].copy()
    quad = Mesh(positions, triangles, smooth_normals(positions, triangles), uvs, source="warm-up")
    every_map = ",".join(REGISTRY)
    runs = [BakeSettings(size=8, space=space, rays=rays, front=0.1, back=0.1)
            for space in ("tangent", "object") for rays in ("outside-in", "nearest")]
    runs += [BakeSettings(size=8, front=0.1, back=0.1, fill=True, samples=4, cage_offset=0.05, maps=every_map,
                          ao_rays=2, fallback="nearest"),
             BakeSettings(size=8, front=0.1, back=0.1, bitangent="per-vertex", tangents="per-triangle",
                          maps=every_map, ao_rays=2)]
    from .io import obj

    obj.warm_up()  # the OBJ reader's kernels: on an empty cache they compile for seconds on the first file
    with tempfile.TemporaryDirectory(prefix="meshbake-warm-up-") as tmp:
        for settings in runs:
            result = bake(quad, quad, settings)
            for fmt in ("png16", "png8", "exr"):
                write_outputs(result, tmp, settings.model_copy(update={"format": fmt}))
