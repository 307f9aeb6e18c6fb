"""Stage 3 and 4: precomputed triangle records (the seed's plane test, Baldwin–Weber barycentrics), their intersector,
and the voxel walks of both ray rules.

Both rules share one walk (`_start`, `_visit`, `_advance`): a 3D DDA over the grid that visits voxels in order of
entry t and stops once the next voxel's entry t is beyond the best hit so far.
- outside-in (the default, every desktop baker's rule): one walk from p + front·n along −n; the first hit before
  p − back·n wins. A cage ray is the same walk from the cage point.
- nearest (the seed's rule): a walk from p along +n up to front, then one along −n that stops at the first
  walk's hit, so the nearest |t| wins.

Comparisons are written in positive form so that NaN fails them; there is no fastmath here.

Where the cast's time goes (1.3M-triangle sphere, 2048², AMD EPYC, 2 threads): per ray 11.9 voxel steps, the first
occupied voxel at step 10, 1.6 occupied voxels, 19 triangles tested, 11 of them past the plane test. The walk alone
is 0.2 s of the 0.67 s; the triangle tests are the rest, at about 31 cycles each, and they are bound by neither
memory (records copied into voxel order: same time) nor the plane test's branch (a branch-free test: same time).
Measured, same hits, and not kept: each voxel's list sorted by height along its dominant normal axis, with a break
once no triangle left can be hit before the limit (cast 0 to 8% faster, 0.11 s to sort); 4-ray packets walking slabs
of their dominant axis (2.5 times slower: a packet meets many more triangles than one ray); a grid with twice or
four times the voxels (cast 0.07 to 0.10 s faster, voxelizing as much slower); each voxel's list copied into arrays
per field, tested in a loop that LLVM vectorises (AVX-512 on this CPU) with the hits picked after it (2 to 11%
slower at this grid; 6% faster only at 94 triangles per voxel, where the cast takes three times as long).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

RULES = {"outside-in": 0, "nearest": 1}

_BARY_EPS = 1e-9  # hits this far outside an edge still count, so shared edges leave no cracks
_MISS = -1

# Record layout, one row of 12 float64 per triangle: the plane normal n = e1 × e2 (unnormalised), vertex 0, and
# the two rows E1 = (e2 × n)/|n|², E2 = (n × e1)/|n|² that map a point q of the plane to its barycentrics
# b1 = E1·(q − v0), b2 = E2·(q − v0): Baldwin and Weber's triangle-space transform. The seed's record projected
# onto the two dominant axes instead; picking those axes per triangle cost a fifth of the cast (measured on
# both benchmark pairs), and measuring from v0 keeps the test translation-invariant.
R_NX, R_NY, R_NZ, R_V0X, R_V0Y, R_V0Z, R_E1X, R_E1Y, R_E1Z, R_E2X, R_E2Y, R_E2Z = range(12)


def build_records(corners: np.ndarray) -> np.ndarray:
    """(T, 3, 3) triangle corners to (T, 12) intersection records. Degenerate triangles get NaN records."""
    corners = np.ascontiguousarray(corners, np.float64)
    if corners.ndim != 3 or corners.shape[1:] != (3, 3):
        raise ValueError("corners must be (T, 3, 3)")
    records = np.empty((len(corners), 12))
    _build_records(corners.reshape(-1, 3), np.arange(3 * len(corners)).reshape(-1, 3), records)
    return records


def mesh_records(positions: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """build_records for a mesh given as positions (V, 3) and triangles (T, 3), read in place: gathering the
    corners first cost the 1.3M-triangle sphere 0.09 s, the records themselves 0.02 s."""
    positions = np.ascontiguousarray(positions, np.float64)
    triangles = np.ascontiguousarray(triangles)
    if positions.ndim != 2 or positions.shape[1] != 3 or triangles.ndim != 2 or triangles.shape[1] != 3:
        raise ValueError("positions must be (V, 3) and triangles (T, 3)")
    if len(triangles) and not (triangles.min() >= 0 and triangles.max() < len(positions)):
        raise ValueError("triangle index out of range")
    records = np.empty((len(triangles), 12))
    _build_records(positions, triangles, records)
    return records


@njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def _build_records(positions, triangles, rec):
    for t in prange(triangles.shape[0]):
        p0, p1, p2 = positions[triangles[t, 0]], positions[triangles[t, 1]], positions[triangles[t, 2]]
        ox, oy, oz = p0[0], p0[1], p0[2]
        ax, ay, az = p1[0] - ox, p1[1] - oy, p1[2] - oz  # e1
        bx, by, bz = p2[0] - ox, p2[1] - oy, p2[2] - oz  # e2
        nx = ay * bz - az * by
        ny = az * bx - ax * bz
        nz = ax * by - ay * bx
        inv = 1.0 / (nx * nx + ny * ny + nz * nz)  # inf for a degenerate triangle: caught below
        rec[t, R_NX] = nx
        rec[t, R_NY] = ny
        rec[t, R_NZ] = nz
        rec[t, R_V0X] = ox
        rec[t, R_V0Y] = oy
        rec[t, R_V0Z] = oz
        rec[t, R_E1X] = (by * nz - bz * ny) * inv
        rec[t, R_E1Y] = (bz * nx - bx * nz) * inv
        rec[t, R_E1Z] = (bx * ny - by * nx) * inv
        rec[t, R_E2X] = (ny * az - nz * ay) * inv
        rec[t, R_E2Y] = (nz * ax - nx * az) * inv
        rec[t, R_E2Z] = (nx * ay - ny * ax) * inv
        finite = inv < math.inf
        for k in range(12):
            finite = finite and abs(rec[t, k]) < math.inf
        if not finite:  # NaN fails every comparison in the intersector: never hit
            for k in range(12):
                rec[t, k] = math.nan


_TINY = 1e-300  # a direction component this small is taken as 0: its reciprocal would overflow


@njit(cache=True, inline="always", error_model="numpy")
def _slab(lo, hi, o, d, inv, t0, t1):
    """Clip [t0, t1] to one axis' slab [lo, hi]; inv = 1/d."""
    if d != 0.0:
        ta = (lo - o) * inv
        tb = (hi - o) * inv
        return max(t0, min(ta, tb)), min(t1, max(ta, tb))
    if o >= lo and o <= hi:
        return t0, t1
    return math.inf, t1


@njit(cache=True, inline="always", error_model="numpy")
def _axis_setup(lo, cell, inv_cell, dim, o, d, inv, t0):
    """DDA set-up on one axis: (voxel index, t of the next boundary, step, t per voxel)."""
    i = int(math.floor((o + t0 * d - lo) * inv_cell))
    i = min(max(i, 0), dim - 1)
    if d > 0.0:
        return i, (lo + (i + 1) * cell - o) * inv, 1, cell * inv
    if d < 0.0:
        return i, (lo + i * cell - o) * inv, -1, -cell * inv
    return i, math.inf, 0, math.inf


@njit(cache=True, inline="always", error_model="numpy")
def _start(origin, cell, dims, ox, oy, oz, dx, dy, dz, tmax):
    """Clip the segment [0, tmax] to the grid and set up the DDA.

    Returns (ix, iy, iz, tnx, tny, tnz, entry, exit, sx, sy, sz, tdx, tdy, tdz); entry is +inf when the segment
    misses the grid. Four divisions, not fifteen: reciprocals of d and of the cell (measured: 7 to 9% off the
    cast of Spot's short rays).
    """
    dx = 0.0 if abs(dx) <= _TINY else dx  # this way round, NaN stays NaN (and the slabs reject it)
    dy = 0.0 if abs(dy) <= _TINY else dy
    dz = 0.0 if abs(dz) <= _TINY else dz
    ix_ = 1.0 / dx if dx != 0.0 else 0.0
    iy_ = 1.0 / dy if dy != 0.0 else 0.0
    iz_ = 1.0 / dz if dz != 0.0 else 0.0
    t0, t1 = _slab(origin[0], origin[0] + dims[0] * cell, ox, dx, ix_, 0.0, tmax)
    t0, t1 = _slab(origin[1], origin[1] + dims[1] * cell, oy, dy, iy_, t0, t1)
    t0, t1 = _slab(origin[2], origin[2] + dims[2] * cell, oz, dz, iz_, t0, t1)
    if not (t0 <= t1):
        inf = math.inf
        return 0, 0, 0, inf, inf, inf, inf, t1, 0, 0, 0, inf, inf, inf
    inv_cell = 1.0 / cell
    ix, tnx, sx, tdx = _axis_setup(origin[0], cell, inv_cell, dims[0], ox, dx, ix_, t0)
    iy, tny, sy, tdy = _axis_setup(origin[1], cell, inv_cell, dims[1], oy, dy, iy_, t0)
    iz, tnz, sz, tdz = _axis_setup(origin[2], cell, inv_cell, dims[2], oz, dz, iz_, t0)
    return ix, iy, iz, tnx, tny, tnz, t0, t1, sx, sy, sz, tdx, tdy, tdz


@njit(cache=True, inline="always", error_model="numpy")
def _visit(offsets, tri_index, records, dims, ix, iy, iz, ox, oy, oz, dx, dy, dz, t_lo, t_hi,
           best_t, best_tri, best_b1, best_b2, nx, ny, nz, skip_back):
    """Test the triangles of one voxel against o + t·d; keep the smallest t in [t_lo, t_hi] below best_t.

    [t_lo, t_hi] is the voxel's own stretch of the ray (`_span`): a hit beyond it lies in a later voxel, which
    lists the triangle too and is visited before any voxel past the hit. Testing against the whole ray instead,
    17 of the 19 triangles a ray meets on the 1.3M-triangle sphere passed the plane test, as the ray crosses the
    planes of nearly all the triangles near it.

    With skip_back, faces whose normal points against the reference normal n (the low surface's) are ignored.
    The tests run on quantities scaled by |n·d|, so the one division happens only for a hit (measured: a third of
    the cast was divisions). Two branches per triangle, each test joined with & rather than `and`: the plane
    test, then the edges and the update together, which is rarely taken. Against a separate intersector that
    returned NaN on a miss, on the 1.3M-triangle sphere (17 of 19 triangles per ray pass the plane test) this
    took 12% off the cast, the same triangles hit; on Spot it measured the same within noise. NaN fails every
    comparison.
    """
    v = (ix * dims[1] + iy) * dims[2] + iz
    for k in range(offsets[v], offsets[v + 1]):
        tri = tri_index[k]
        rnx = records[tri, R_NX]
        rny = records[tri, R_NY]
        rnz = records[tri, R_NZ]
        wx = ox - records[tri, R_V0X]
        wy = oy - records[tri, R_V0Y]
        wz = oz - records[tri, R_V0Z]
        den = rnx * dx + rny * dy + rnz * dz
        num = -(rnx * wx + rny * wy + rnz * wz)
        flip = -1.0 if den < 0.0 else 1.0
        den *= flip  # num = t·den with den > 0: every range check on t becomes one on num
        num *= flip
        if not ((den > 0.0) & (num >= t_lo * den) & (num <= t_hi * den) & (num < best_t * den)):
            continue
        # (hit − v0)·den = w·den + num·d, mapped by the two rows
        e1x = records[tri, R_E1X]
        e1y = records[tri, R_E1Y]
        e1z = records[tri, R_E1Z]
        e2x = records[tri, R_E2X]
        e2y = records[tri, R_E2Y]
        e2z = records[tri, R_E2Z]
        b1 = den * (e1x * wx + e1y * wy + e1z * wz) + num * (e1x * dx + e1y * dy + e1z * dz)
        b2 = den * (e2x * wx + e2y * wy + e2z * wz) + num * (e2x * dx + e2y * dy + e2z * dz)
        eps = _BARY_EPS * den
        ok = (b1 >= -eps) & (b2 >= -eps) & (b1 + b2 <= den + eps)
        if skip_back:
            ok = ok & (rnx * nx + rny * ny + rnz * nz >= 0.0)
        if ok:
            inv = 1.0 / den
            best_t = max(num * inv, 0.0)
            best_tri = tri
            best_b1 = b1 * inv
            best_b2 = b2 * inv
    return best_t, best_tri, best_b1, best_b2


@njit(cache=True, inline="always")
def _span(entry, tnx, tny, tnz, tmax, cell):
    """The stretch [t_lo, t_hi] of the ray inside the current voxel, clipped to [0, tmax], with tolerances: a
    hair of the cell, more than the grid's own growth of each box, and the end points' 1e-9·(1 + tmax)."""
    tol = 1e-9 * (1.0 + tmax)
    hair = 4e-6 * cell
    return max(entry - hair, 0.0) - tol, min(min(tnx, tny, tnz) + hair, tmax) + tol


@njit(cache=True, inline="always")
def _advance(ix, iy, iz, tnx, tny, tnz, exit_t, sx, sy, sz, tdx, tdy, tdz, dims):
    """Step to the next voxel. Returns the new state; entry is +inf once the walk leaves the grid or the segment."""
    if tnx <= tny and tnx <= tnz:
        entry = tnx
        ix += sx
        tnx += tdx
        out = ix < 0 or ix >= dims[0]
    elif tny <= tnz:
        entry = tny
        iy += sy
        tny += tdy
        out = iy < 0 or iy >= dims[1]
    else:
        entry = tnz
        iz += sz
        tnz += tdz
        out = iz < 0 or iz >= dims[2]
    if out or not (entry <= exit_t):
        entry = math.inf
    return ix, iy, iz, tnx, tny, tnz, entry


@njit(cache=True, inline="always", error_model="numpy")
def cast_first(grid, ox, oy, oz, dx, dy, dz, tmax, nx, ny, nz, skip_back):
    """First hit along o + t·d, t in [0, tmax], d of unit length (each voxel's span has tolerances in lengths).
    Returns (t, triangle or -1, b1, b2)."""
    origin, cell, dims, offsets, tri_index, records = grid
    (ix, iy, iz, tnx, tny, tnz, entry, exit_t, sx, sy, sz, tdx, tdy, tdz) = _start(
        origin, cell, dims, ox, oy, oz, dx, dy, dz, tmax)
    best_t = math.inf
    best_tri = _MISS
    b1 = 0.0
    b2 = 0.0
    while entry < math.inf and entry <= best_t:
        t_lo, t_hi = _span(entry, tnx, tny, tnz, tmax, cell)
        best_t, best_tri, b1, b2 = _visit(offsets, tri_index, records, dims, ix, iy, iz, ox, oy, oz, dx, dy, dz,
                                          t_lo, t_hi, best_t, best_tri, b1, b2, nx, ny, nz, skip_back)
        ix, iy, iz, tnx, tny, tnz, entry = _advance(ix, iy, iz, tnx, tny, tnz, exit_t, sx, sy, sz, tdx, tdy, tdz,
                                                    dims)
    return best_t, best_tri, b1, b2


@njit(cache=True, inline="always", error_model="numpy")
def cast_nearest(grid, px, py, pz, nx, ny, nz, front, back, skip_back):
    """Nearest hit to p along the line p + s·n, s in [−back, front]. Returns (signed s, triangle or -1, b1, b2).

    Two walks from p, along +n up to front and then along −n, the second stopping at the first one's hit: the
    nearest |s| wins, and at equal |s| the hit in front. The seed stepped the two walks in turn, nearer voxel
    first; walking them one after the other visits a few more empty voxels when the hit lies behind, and makes
    the loop one walk that numba inlines once (two interleaved walks took it 40 s more to compile).
    """
    origin, cell, dims, offsets, tri_index, records = grid
    best_t = math.inf
    best_tri = _MISS
    b1 = 0.0
    b2 = 0.0
    sign = 1.0
    for side in range(2):
        s = 1.0 if side == 0 else -1.0
        reach = front if side == 0 else back
        dx, dy, dz = s * nx, s * ny, s * nz
        (ix, iy, iz, tnx, tny, tnz, entry, exit_t, sx, sy, sz, tdx, tdy, tdz) = _start(
            origin, cell, dims, px, py, pz, dx, dy, dz, reach)
        while entry < math.inf and entry <= best_t:
            before = best_t
            t_lo, t_hi = _span(entry, tnx, tny, tnz, reach, cell)
            best_t, best_tri, b1, b2 = _visit(offsets, tri_index, records, dims, ix, iy, iz, px, py, pz, dx, dy, dz,
                                              t_lo, t_hi, best_t, best_tri, b1, b2, nx, ny, nz, skip_back)
            if best_t < before:
                sign = s
            ix, iy, iz, tnx, tny, tnz, entry = _advance(ix, iy, iz, tnx, tny, tnz, exit_t, sx, sy, sz, tdx, tdy, tdz,
                                                        dims)
    return sign * best_t, best_tri, b1, b2


def grid_tuple(grid) -> tuple:
    """The grid as the plain tuple the kernels take."""
    return (grid.origin, float(grid.cell), grid.dims, grid.offsets, grid.tri_index, grid.records)


def cast_lines(grid, points, normals, front: float, back: float, rule: str = "outside-in",
               ignore_backfaces: bool = False):
    """Cast one line per point along its normal, by rule. Returns (distance, triangle, barycentrics).

    distance is the signed offset of the hit along n from the point (positive outside), triangle is -1 on a miss,
    barycentrics are the weights of the hit triangle's vertices 1 and 2. The lines go through the bake's own
    kernel, each point a sample of a low triangle with its three corners there: so, as a low mesh's normals are,
    the normals are held as float32 and normalised, and distance and barycentrics come back as float32.
    """
    if rule not in RULES:
        raise ValueError(f"unknown ray rule {rule!r}")
    points = np.ascontiguousarray(points, np.float64).reshape(-1, 3)
    normals = np.ascontiguousarray(normals, np.float64).reshape(-1, 3)
    if points.shape != normals.shape:
        raise ValueError("points and normals must have the same shape")
    if not (front >= 0 and back >= 0):
        raise ValueError("front and back must be non-negative")
    n = len(points)
    low_corners = np.ascontiguousarray(np.repeat(points[:, None, :], 3, axis=1))
    low_normals = np.ascontiguousarray(np.repeat(normals[:, None, :], 3, axis=1), np.float32)
    hit_tri = np.empty(n, np.int32)
    hit_bary = np.zeros((n, 2), np.float32)
    hit_dist = np.zeros(n, np.float32)
    hit_kind = np.empty(n, np.int8)
    _cast_samples(grid_tuple(grid), RULES[rule], np.arange(n, dtype=np.int32), np.zeros((n, 2), np.float32),
                  np.zeros(n, np.int64), low_corners, low_normals, low_corners, False, float(front), float(back),
                  bool(ignore_backfaces), False, np.zeros((1, 3, 3)), hit_tri, hit_bary, hit_dist, hit_kind)
    return hit_dist, hit_tri, hit_bary


@njit(cache=True, inline="always")
def _closest_on_triangle(tri, px, py, pz):
    """Squared distance from p to a triangle (3, 3), and the barycentrics (b1, b2) of the closest point.

    Voronoi regions of the vertices, then the edges, then the face, after Ericson's Real-Time Collision Detection.
    """
    ax, ay, az = tri[0, 0], tri[0, 1], tri[0, 2]
    abx, aby, abz = tri[1, 0] - ax, tri[1, 1] - ay, tri[1, 2] - az
    acx, acy, acz = tri[2, 0] - ax, tri[2, 1] - ay, tri[2, 2] - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    bpx, bpy, bpz = px - tri[1, 0], py - tri[1, 1], pz - tri[1, 2]
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    cpx, cpy, cpz = px - tri[2, 0], py - tri[2, 1], pz - tri[2, 2]
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    if d1 <= 0.0 and d2 <= 0.0:
        b1, b2 = 0.0, 0.0
    elif d3 >= 0.0 and d4 <= d3:
        b1, b2 = 1.0, 0.0
    elif d6 >= 0.0 and d5 <= d6:
        b1, b2 = 0.0, 1.0
    elif vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        b1, b2 = d1 / (d1 - d3), 0.0
    elif vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        b1, b2 = 0.0, d2 / (d2 - d6)
    elif va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        b1, b2 = 1.0 - w, w
    else:
        denom = va + vb + vc
        b1, b2 = vb / denom, vc / denom
    qx = ax + b1 * abx + b2 * acx - px
    qy = ay + b1 * aby + b2 * acy - py
    qz = az + b1 * abz + b2 * acz - pz
    return qx * qx + qy * qy + qz * qz, b1, b2


@njit(cache=True, inline="always")
def _closest_in_voxel(offsets, tri_index, corners, dims, x, y, z, px, py, pz, best, best_tri, best_b1, best_b2):
    v = (x * dims[1] + y) * dims[2] + z
    for k in range(offsets[v], offsets[v + 1]):
        t = tri_index[k]
        d2, b1, b2 = _closest_on_triangle(corners[t], px, py, pz)
        if d2 < best:
            best, best_tri, best_b1, best_b2 = d2, t, b1, b2
    return best, best_tri, best_b1, best_b2


@njit(cache=True, error_model="numpy")
def closest_point(grid, corners, px, py, pz, max_dist):
    """Nearest surface point within max_dist of p, searched in growing shells of voxels.

    Returns (distance, triangle or -1, b1, b2). A shell r voxels out is at least (r − 1)·cell from the clamped
    point, and clamping onto the grid box only brings points closer, so the search stops once that bound passes
    the best distance.
    """
    origin, cell, dims, offsets, tri_index, records = grid
    if not (px == px and py == py and pz == pz):
        return math.inf, _MISS, 0.0, 0.0
    c = [0, 0, 0]
    p = (px, py, pz)
    for k in range(3):
        q = min(max(p[k], origin[k]), origin[k] + dims[k] * cell)
        c[k] = min(max(int(math.floor((q - origin[k]) / cell)), 0), dims[k] - 1)
    best = max_dist * max_dist
    best_tri = _MISS
    b1 = 0.0
    b2 = 0.0
    for r in range(max(dims[0], dims[1], dims[2]) + 1):
        if r > 0 and ((r - 1) * cell) ** 2 > best:
            break
        for dx in range(-r, r + 1):
            x = c[0] + dx
            if x < 0 or x >= dims[0]:
                continue
            for dy in range(-r, r + 1):
                y = c[1] + dy
                if y < 0 or y >= dims[1]:
                    continue
                face = abs(dx) == r or abs(dy) == r
                step = 1 if face else 2 * r
                for dz in range(-r, r + 1, max(step, 1)):
                    z = c[2] + dz
                    if z < 0 or z >= dims[2]:
                        continue
                    best, best_tri, b1, b2 = _closest_in_voxel(offsets, tri_index, corners, dims, x, y, z,
                                                               px, py, pz, best, best_tri, b1, b2)
    return math.sqrt(best), best_tri, b1, b2


@njit(cache=True, inline="always")
def _interpolate(a, b0, b1, b2):
    """Barycentric blend of the three rows of a (3, 3) corner array."""
    return (b0 * a[0, 0] + b1 * a[1, 0] + b2 * a[2, 0],
            b0 * a[0, 1] + b1 * a[1, 1] + b2 * a[2, 1],
            b0 * a[0, 2] + b1 * a[1, 2] + b2 * a[2, 2])


@njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def _cast_samples(grid, rule, triangle, bary, texel, low_pos, low_nrm, cage_pos, use_cage, front, back, skip_back,
                  fallback, high_corners, hit_tri, hit_bary, hit_dist, hit_kind):
    reach = 2.0 * grid[1] * (grid[2][0] + grid[2][1] + grid[2][2])  # farther than any two points of the grid
    for f in prange(triangle.shape[0]):
        hit_tri[f] = _MISS
        hit_kind[f] = 0
        if texel[f] < 0:
            continue
        t = triangle[f]
        b1 = np.float64(bary[f, 0])
        b2 = np.float64(bary[f, 1])
        b0 = 1.0 - b1 - b2
        px, py, pz = _interpolate(low_pos[t], b0, b1, b2)
        if use_cage:
            cx, cy, cz = _interpolate(cage_pos[t], b0, b1, b2)
            nx, ny, nz = cx - px, cy - py, cz - pz  # outward, from the low point to the cage point
        else:
            nx, ny, nz = _interpolate(low_nrm[t], b0, b1, b2)
        length = math.sqrt(nx * nx + ny * ny + nz * nz)
        if not (length > 0.0):
            continue
        nx /= length
        ny /= length
        nz /= length
        if use_cage or rule == 0:
            # One call site for both first-hit walks: every inlined copy of a walk costs numba seconds to compile.
            # Outside-in starts `front` out along n, a cage ray at the cage point; both run inwards `back` past p.
            if use_cage:
                ox, oy, oz, start = cx, cy, cz, length
            else:
                ox, oy, oz, start = px + front * nx, py + front * ny, pz + front * nz, front
            t_hit, tri, h1, h2 = cast_first(grid, ox, oy, oz, -nx, -ny, -nz, start + back, nx, ny, nz, skip_back)
            s = start - t_hit
        else:
            s, tri, h1, h2 = cast_nearest(grid, px, py, pz, nx, ny, nz, front, back, skip_back)
        if tri < 0 and fallback and not use_cage:
            _, tri, h1, h2 = closest_point(grid, high_corners, px, py, pz, reach)
            if tri >= 0:
                c = high_corners[tri]
                qx, qy, qz = _interpolate(c, 1.0 - h1 - h2, h1, h2)
                s = (qx - px) * nx + (qy - py) * ny + (qz - pz) * nz
                hit_kind[f] = 2
        if tri >= 0 and hit_kind[f] == 0:
            hit_kind[f] = 1
        hit_tri[f] = tri
        hit_bary[f, 0] = h1
        hit_bary[f, 1] = h2
        hit_dist[f] = s


def cast_samples(grid, rule: str, frags, low_corners, low_normals, cage_corners=None, front: float = 0.0,
                 back: float = 0.0, ignore_backfaces: bool = False, high_corners=None):
    """Cast one ray per fragment from the low surface.

    Returns (triangle or -1, barycentrics, signed distance, kind: 0 miss, 1 ray hit, 2 fallback).
    Without a cage the ray runs along the interpolated, normalised low normal, by rule. With a cage it runs from
    the interpolated cage point through the low point and on by `back`; the first hit wins. Given high_corners,
    a ray that finds nothing takes the nearest surface point instead (the `fallback: nearest` setting).
    """
    n = len(frags.texel)
    hit_tri = np.empty(n, np.int32)
    hit_bary = np.zeros((n, 2), np.float32)
    hit_dist = np.zeros(n, np.float32)
    hit_kind = np.empty(n, np.int8)
    use_cage = cage_corners is not None
    cage = cage_corners if use_cage else low_corners
    fallback = high_corners is not None
    corners = high_corners if fallback else np.zeros((1, 3, 3))
    _cast_samples(grid_tuple(grid), RULES[rule], frags.triangle, frags.bary, frags.texel, low_corners,
                  low_normals, cage, use_cage, float(front), float(back), bool(ignore_backfaces), fallback,
                  corners, hit_tri, hit_bary, hit_dist, hit_kind)
    return hit_tri, hit_bary, hit_dist, hit_kind


@njit(cache=True, nogil=True, parallel=True)
def _tally(texel, lo, hi, kind, dist, back, scale, bins):
    """Counts over the samples whose texel is in [lo, hi): cast, front hits, back hits, fallbacks, the largest
    |distance| of a ray hit and the histogram of ray-hit distances. Integer sums: the same on any thread count.
    Each block counts in scalars and a histogram of its own, written out once (counting into the shared arrays
    took 8 to 14 ms per million samples against 4.7; a 16-sample 2048² bake tallies 39 million)."""
    n = texel.shape[0]
    blocks = max(1, min(64, n // 65536))
    part = np.zeros((blocks, 4), np.int64)
    largest = np.zeros(blocks, np.float32)
    hist = np.zeros((blocks, bins), np.int64)
    for b in prange(blocks):
        cast = 0
        front = 0
        behind = 0
        fallback = 0
        big = np.float32(0.0)
        counts = np.zeros(bins, np.int64)
        for f in range(n * b // blocks, n * (b + 1) // blocks):
            if not (texel[f] >= lo and texel[f] < hi):
                continue
            cast += 1
            if kind[f] == 2:
                fallback += 1
            if kind[f] != 1:
                continue
            d = dist[f]
            if d > 0:
                front += 1
            else:
                behind += 1
            if abs(d) > big:
                big = abs(d)
            x = (d + back) * scale  # float32, as numpy computed it before
            k = int(x) if x > 0 else 0
            counts[min(k, bins - 1)] += 1
        part[b, 0] = cast
        part[b, 1] = front
        part[b, 2] = behind
        part[b, 3] = fallback
        largest[b] = big
        for j in range(bins):
            hist[b, j] = counts[j]
    return part.sum(axis=0), largest.max(), hist.sum(axis=0)


def tally_hits(texel: np.ndarray, lo: int, hi: int, kind: np.ndarray, dist: np.ndarray, back: float, span: float,
               bins: int):
    """(cast, front, back, fallback), largest |d| and the distance histogram of the samples with texel in [lo, hi).

    Bin k holds ray hits with (d + back) / span · bins in [k, k + 1), clipped to the first and last bins.
    """
    if not (len(texel) == len(kind) == len(dist)):
        raise ValueError("texel, kind and dist must have one entry per sample")
    counts, largest, hist = _tally(texel, int(lo), int(hi), kind, np.ascontiguousarray(dist, np.float32),
                                   np.float32(back), np.float32(bins / span), int(bins))
    return tuple(int(c) for c in counts), float(largest), hist

