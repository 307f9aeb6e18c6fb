"""Maps computed from the high mesh's geometry at the hit: height, curvature, position and objectnormal.

Every sampler here reads the hit (high triangle, barycentrics of its vertices 1 and 2, signed distance along the
ray) and nothing else, so they cost one pass over the samples each. The hit geometry kernel (`hit_geometry`) is
shared with `baker.occlusion`, which casts its secondary rays from the same points.

Encodings (what the resolvers return, and what report.json says about it):
- height: the signed distance d of the hit along the ray, positive outside the low surface. PNG: 0.5 + d / (2R)
  over the range [-R, R] (R = settings.height_range, default max(front, back)), so 0.5 is on the low surface.
  EXR: d itself.
- curvature: the signed mean curvature H = (k1 + k2) / 2 of the high surface (1/R on a sphere of radius R,
  positive where convex), estimated per vertex with the cotangent Laplacian and interpolated at the hit. PNG:
  0.5 + 0.5 H / s clipped to [0, 1], s = the 95th percentile of |H| over the high mesh's vertices (reported).
  EXR: H itself.
- position: the object-space hit position normalised to the high mesh's bounding box, (p - lo) / (hi - lo).
- objectnormal: the high mesh's interpolated normal in object space, n/2 + 1/2, whatever the normal map's space.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .raycast import _interpolate

CURVATURE_PERCENTILE = 95.0


# --------------------------------------------------------------------------------------------------------------
# What the samplers share: the high mesh's corners and the hit geometry
# --------------------------------------------------------------------------------------------------------------


def high_corners(ctx) -> np.ndarray:
    """The high mesh's (T, 3, 3) float64 corner positions, built once per bake."""
    corners = ctx.cache.get("high_corners")
    if corners is None:
        corners = np.ascontiguousarray(ctx.high.positions[ctx.high.triangles], np.float64)
        ctx.cache["high_corners"] = corners
    return corners


@njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def _hit_geometry(corners, corner_normals, records, hit_tri, hit_bary, points, shading, geometric):
    for f in prange(hit_tri.shape[0]):
        h = hit_tri[f]
        if h < 0:
            for c in range(3):
                points[f, c] = 0.0
                shading[f, c] = 0.0
                geometric[f, c] = 0.0
            continue
        b1 = np.float64(hit_bary[f, 0])
        b2 = np.float64(hit_bary[f, 1])
        b0 = 1.0 - b1 - b2
        px, py, pz = _interpolate(corners[h], b0, b1, b2)
        points[f, 0] = px
        points[f, 1] = py
        points[f, 2] = pz
        sx, sy, sz = _interpolate(corner_normals[h], b0, b1, b2)
        gx = records[h, 0]
        gy = records[h, 1]
        gz = records[h, 2]
        g = math.sqrt(gx * gx + gy * gy + gz * gz)
        if g > 0.0:
            gx /= g
            gy /= g
            gz /= g
        else:
            gx = 0.0
            gy = 0.0
            gz = 0.0
        s = math.sqrt(sx * sx + sy * sy + sz * sz)
        if s > 0.0:
            sx /= s
            sy /= s
            sz /= s
        else:  # no usable shading normal: the face's
            sx = gx
            sy = gy
            sz = gz
        shading[f, 0] = sx
        shading[f, 1] = sy
        shading[f, 2] = sz
        geometric[f, 0] = gx
        geometric[f, 1] = gy
        geometric[f, 2] = gz


def hit_geometry(corners, corner_normals, records, hit_tri, hit_bary):
    """Per sample: the hit point (F, 3) float64, the unit interpolated (shading) normal and the unit face
    (geometric) normal of the hit triangle, both (F, 3) float64; zeros where hit_tri < 0.

    corners (T, 3, 3) and corner_normals (T, 3, 3) are the high mesh's; records are the grid's triangle records,
    whose first three columns are the face normals cross(e01, e02).
    """
    corners = np.ascontiguousarray(corners, np.float64)
    corner_normals = np.ascontiguousarray(corner_normals, np.float32)
    hit_tri = np.ascontiguousarray(hit_tri, np.int32)
    hit_bary = np.ascontiguousarray(hit_bary, np.float32)
    if corners.ndim != 3 or corners.shape[1:] != (3, 3) or corner_normals.shape != corners.shape:
        raise ValueError("corners and corner_normals must both be (T, 3, 3)")
    if records.shape[0] != corners.shape[0]:
        raise ValueError("records must have one row per triangle")
    if hit_bary.shape != (len(hit_tri), 2):
        raise ValueError("hit_bary must be (F, 2)")
    if len(hit_tri) and not int(hit_tri.max(initial=-1)) < len(corners):
        raise ValueError("hit triangle index out of range")
    n = len(hit_tri)
    points = np.empty((n, 3))
    shading = np.empty((n, 3))
    geometric = np.empty((n, 3))
    _hit_geometry(corners, corner_normals, records, hit_tri, hit_bary, points, shading, geometric)
    return points, shading, geometric


def sample_geometry(ctx, hits):
    """hit_geometry for one chunk's hits, memoised so that several maps of one chunk compute it once."""
    memo = ctx.cache.get("hit_geometry")
    if memo is not None and memo[0] is hits:
        return memo[1]
    value = hit_geometry(high_corners(ctx), ctx.high_normals, ctx.grid.records, hits.triangle, hits.bary)
    ctx.cache["hit_geometry"] = (hits, value)
    return value


def _write(out, hits, values):
    """Copy (F, k) values into out's first k channels where the sample hit; zero elsewhere."""
    out[...] = 0.0
    k = values.shape[1]
    out[:, :k] = values
    out[hits.triangle < 0] = 0.0


def _raw(ctx) -> bool:
    """EXR keeps measured values as they are; PNG needs them mapped into [0, 1]."""
    return ctx.settings.format == "exr"


# --------------------------------------------------------------------------------------------------------------
# height
# --------------------------------------------------------------------------------------------------------------


def height_range(ctx) -> float:
    value = ctx.settings.height_range
    return float(value) if value is not None else float(max(ctx.front, ctx.back))


def sample_height(ctx, frags, hits, out):
    _write(out, hits, np.asarray(hits.distance, np.float32)[:, None])


def resolve_height(ctx, mean, covered, report_maps):
    r = height_range(ctx)
    d = mean[..., :1]
    raw = _raw(ctx)
    report_maps["height"] = {"range": [-r, r], "unit": "object space distance along the ray, positive outside",
                             "encoding": "raw" if raw else "0.5 + d / (2 * range)"}
    if raw:
        return d.astype(np.float32)
    return np.clip(0.5 + d / (2.0 * r), 0.0, 1.0).astype(np.float32) if r > 0 else np.full_like(d, 0.5)


# --------------------------------------------------------------------------------------------------------------
# position, objectnormal
# --------------------------------------------------------------------------------------------------------------


def high_bounds(ctx) -> tuple[np.ndarray, np.ndarray]:
    bounds = ctx.cache.get("high_bounds")
    if bounds is None:
        bounds = ctx.high.bounds()
        ctx.cache["high_bounds"] = bounds
    return bounds


def sample_position(ctx, frags, hits, out):
    points, _, _ = sample_geometry(ctx, hits)
    _write(out, hits, points)


def resolve_position(ctx, mean, covered, report_maps):
    lo, hi = high_bounds(ctx)
    extent = hi - lo
    scale = np.divide(1.0, extent, out=np.zeros(3), where=extent > 0)
    image = (mean - lo) * scale
    image[..., extent <= 0] = 0.5
    report_maps["position"] = {"bounds_min": [float(v) for v in lo], "bounds_max": [float(v) for v in hi],
                               "encoding": "(p - bounds_min) / (bounds_max - bounds_min)"}
    return np.clip(image, 0.0, 1.0).astype(np.float32)


def encode_directions(mean: np.ndarray) -> np.ndarray:
    """(H, W, 3) summed directions to unit n/2 + 1/2; (0.5, 0.5, 0.5) where the sum vanishes."""
    length = np.linalg.norm(mean, axis=-1, keepdims=True)
    unit = np.divide(mean, length, out=np.zeros_like(mean), where=length > 0)
    return (0.5 * unit + 0.5).astype(np.float32)


def sample_objectnormal(ctx, frags, hits, out):
    _, shading, _ = sample_geometry(ctx, hits)
    _write(out, hits, shading)


def resolve_objectnormal(ctx, mean, covered, report_maps):
    report_maps["objectnormal"] = {"space": "object", "encoding": "n / 2 + 1 / 2"}
    return encode_directions(mean)


# --------------------------------------------------------------------------------------------------------------
# curvature
# --------------------------------------------------------------------------------------------------------------


def weld(positions: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge vertices at bitwise-equal positions (glTF splits them at UV seams). Returns (positions, triangles)."""
    positions = np.ascontiguousarray(positions, np.float64)
    unique, inverse = np.unique(positions + 0.0, axis=0, return_inverse=True)  # + 0.0: -0 and 0 are one point
    return unique, inverse.reshape(-1)[triangles].astype(np.int64)


def vertex_mean_curvature(positions: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Signed mean curvature H per vertex (1/R on a sphere of radius R with outward-facing triangles).

    Cotangent Laplacian over barycentric vertex areas: Δx_i = (1 / 2A_i) Σ_j (cot α_ij + cot β_ij)(x_j − x_i),
    which tends to −2 H n; H = −(Δx · n) / 2 with n the angle-weighted vertex normal. Vertices on an open
    boundary (where the Laplacian is one-sided) take the mean of their interior neighbours. Degenerate
    triangles add nothing.
    """
    from .mesh import smooth_normals

    positions = np.asarray(positions, np.float64)
    triangles = np.asarray(triangles, np.int64)
    if positions.ndim != 2 or positions.shape[1] != 3 or triangles.ndim != 2 or triangles.shape[1] != 3:
        raise ValueError("positions must be (V, 3) and triangles (T, 3)")
    n = len(positions)
    p = positions[triangles]
    cross = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    double_area = np.linalg.norm(cross, axis=1)
    lap = np.zeros((n, 3))
    area = np.zeros(n)
    ok = double_area > 0
    for c in range(3):
        i, j, k = c, (c + 1) % 3, (c + 2) % 3
        # cot of the angle at corner k weighs the opposite edge (i, j), both ways.
        a = p[:, i] - p[:, k]
        b = p[:, j] - p[:, k]
        cot = np.divide((a * b).sum(1), double_area, out=np.zeros(len(p)), where=ok)
        edge = p[:, j] - p[:, i]
        for axis in range(3):
            w = cot * edge[:, axis]
            lap[:, axis] += np.bincount(triangles[:, i], w, minlength=n)
            lap[:, axis] -= np.bincount(triangles[:, j], w, minlength=n)
        area += np.bincount(triangles[:, c], double_area / 6.0, minlength=n)
    normals = np.zeros((n, 3))
    corner_normals = smooth_normals(positions, triangles.astype(np.int32)).astype(np.float64)
    for c in range(3):
        normals[triangles[:, c]] = corner_normals[:, c]
    laplace = np.divide(lap, 2.0 * area[:, None], out=np.zeros_like(lap), where=area[:, None] > 0)
    h = -0.5 * (laplace * normals).sum(1)
    # Open boundaries: edges used by one triangle.
    edges = np.sort(np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]]), axis=1)
    unique, counts = np.unique(edges, axis=0, return_counts=True)
    boundary = np.zeros(n, bool)
    boundary[unique[counts == 1].ravel()] = True
    if boundary.any():
        interior = ~boundary
        total = np.zeros(n)
        count = np.zeros(n)
        for a, b in ((0, 1), (1, 0)):
            src = unique[:, a]
            dst = unique[:, b]
            take = interior[src]
            total += np.bincount(dst[take], h[src[take]], minlength=n)
            count += np.bincount(dst[take], minlength=n)
        h[boundary] = np.divide(total, count, out=np.zeros(n), where=count > 0)[boundary]
    return h


def _corner_curvature(ctx) -> tuple[np.ndarray, float]:
    memo = ctx.cache.get("curvature")
    if memo is None:
        positions, triangles = weld(ctx.high.positions, ctx.high.triangles)
        h = vertex_mean_curvature(positions, triangles)
        magnitude = np.abs(h[np.isfinite(h)])
        scale = float(np.percentile(magnitude, CURVATURE_PERCENTILE)) if len(magnitude) else 0.0
        if not scale > 0:
            scale = float(magnitude.max()) if len(magnitude) and magnitude.max() > 0 else 1.0
        memo = (np.ascontiguousarray(h[triangles], np.float64), scale)
        ctx.cache["curvature"] = memo
    return memo


@njit(cache=True, nogil=True, parallel=True)
def _interpolate_corner_values(values, hit_tri, hit_bary, out):
    for f in prange(hit_tri.shape[0]):
        h = hit_tri[f]
        if h < 0:
            out[f] = 0.0
            continue
        b1 = np.float64(hit_bary[f, 0])
        b2 = np.float64(hit_bary[f, 1])
        out[f] = (1.0 - b1 - b2) * values[h, 0] + b1 * values[h, 1] + b2 * values[h, 2]


def interpolate_corner_values(values: np.ndarray, hit_tri: np.ndarray, hit_bary: np.ndarray) -> np.ndarray:
    """(T, 3) per-corner scalars blended at each hit; 0 where hit_tri < 0."""
    values = np.ascontiguousarray(values, np.float64)
    if values.ndim != 2 or values.shape[1] != 3:
        raise ValueError("values must be (T, 3)")
    if len(hit_tri) and not int(np.max(hit_tri, initial=-1)) < len(values):
        raise ValueError("hit triangle index out of range")
    out = np.empty(len(hit_tri))
    _interpolate_corner_values(values, np.ascontiguousarray(hit_tri, np.int32),
                               np.ascontiguousarray(hit_bary, np.float32), out)
    return out


def sample_curvature(ctx, frags, hits, out):
    corner_h, _ = _corner_curvature(ctx)
    _write(out, hits, interpolate_corner_values(corner_h, hits.triangle, hits.bary)[:, None])


def resolve_curvature(ctx, mean, covered, report_maps):
    _, scale = _corner_curvature(ctx)
    h = mean[..., :1]
    raw = _raw(ctx)
    report_maps["curvature"] = {"scale": scale, "unit": "mean curvature (1 / object space distance), convex > 0",
                                "encoding": "raw" if raw else "0.5 + 0.5 * H / scale",
                                "scale_rule": f"{CURVATURE_PERCENTILE:g}th percentile of |H| over the high "
                                              "mesh's vertices"}
    if raw:
        return h.astype(np.float32)
    return np.clip(0.5 + 0.5 * h / scale, 0.0, 1.0).astype(np.float32)
