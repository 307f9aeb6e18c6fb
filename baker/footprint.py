"""Stage 4, second backend: the outside-in cast by footprint, a z-buffer over each low triangle's samples.

The walk (`raycast`) tests every triangle of every voxel that a ray crosses: 19 per ray on the 1.3M-triangle
sphere, one of them hit. Here each high triangle H is tested only against the samples whose rays can reach it,
a region of L's sample grid found two ways, each proven to hold every such sample:

- H's corners projected along the ray field of a low triangle L onto L's sample grid, grown by a margin (below).
  Tight where L's normals turn slowly against the rays' length: the spheres.
- H's corners dropped straight onto L's plane and moved back along the rays' lean (`_box`). Tight for a high
  triangle near the plane, and bounded for one far off it, where the margin fails: Spot, whose rays of 0.06
  reach its legs and ears from low triangles 0.1 across whose normals turn 20° and more.

The samples in both regions' boxes, row by row within the smaller region (`_spans`; a box of at most _SMALL_BOX
cells whole, a narrow one as one gathered vector), get the walk's own exact test: about 5 tests per sample on
the sphere at 2048² (3.3 within the spans, which cost more than the tests they spared), 1.9 on Spot at 2048²
with 16 samples (36.7 with the projection's box alone). A sample whose ray has hit the surface above a high
triangle that lies wholly below L's plane skips that triangle. No voxel grid is built at all.

Same rays, same test, same rule: each sample's ray is set up by the walk's operations, tested with the walk's
arithmetic over the union of its voxel spans, [−tol, front + back + tol], and the smallest t wins, the lowest
triangle index on a tie. Only hits within a hair of a voxel boundary, where the walk's spans overlap, can
differ in the last bits.

Pairs (L, H): a coarse grid over the low triangles' prisms (the points within `reach` = max(front, back) of L
along its normals); H is paired with each L whose prism it may meet, by two conservative tests: H's corner
heights over L's plane against ±reach, and each edge line of L in the plane, moved out by reach · tan θ (θ: the
largest angle between a corner normal and L's normal, which bounds every interpolated normal's too).

The margin. L's rays are the lines x = P(b) + s·N(b), P and N affine in the barycentrics b (N is not normalised:
the lines are the same). Let b_j be the projections of H's corners, b̄ = Σλ_j b_j for the hit point's weights λ
in H. Subtracting the two expressions of the hit point and splitting along L's plane (G: the plane to b, g = ‖G‖)
and its normal n gives, with Δ = b − b̄, ρ the diameter of the triangle (b_j), f = ‖∂N/∂b‖, S the largest |s|
involved, τ = max ‖G·N(b_j)‖ and c = min n·N(b_j):

    |Δ| ≤ κρ / (1 − κ),   κ = f·S·(τ/c + g)   (when κ < 1)

so every sample whose ray hits H lies within that distance of the triangle (b_j). For the sphere's triangles it
is about a quarter of a sample. S is bounded by H's corner heights over L's plane (clipped to the reach) over
c: the hit point lies on H. Where κ ≥ ½, or a projection fails, only the second region holds.

The second region. A ray from P(b) meets height h over L's plane at the foot P(b) + h·τ(b), τ = N's part in
the plane over n·N. Both parts are affine in b, so τ(b) runs over the triangle of the corners' τ_i as b runs
over L (a projective image of L); the hit point's foot lies in the triangle of H's corners' feet and its height
between theirs. So every sample that hits H starts in that triangle of feet moved back by −h·τ for such h and τ.

A low triangle whose corner normals do not all lie within 87° of its own normal, or without area in 3D, is not
cast here (`kind` −1): the pipeline casts its samples with the walk.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import get_num_threads, njit, prange

from .fragment import _band, _col_range, _row_range, texel_coordinates
from .raycast import (_BARY_EPS, R_E1X, R_E1Y, R_E1Z, R_E2X, R_E2Y, R_E2Z, R_NX, R_NY, R_NZ, R_V0X, R_V0Y, R_V0Z,
                      _interpolate)

_MIN_COS = 0.05  # corner normals within acos(0.05) ≈ 87° of the face normal; others go to the walk
_KAPPA_MAX = 0.5
_B_TOL = 1e-6  # samples may lie this far (in barycentrics) outside their low triangle; farther ones are walked
_ITERATIONS = 2  # fixed-point steps per projection; each shrinks the error by κ (about 0.06 on the sphere)
NOT_CAST = -1  # kind of a sample left to the walk
_CAP = 8  # low triangles per high triangle in the pairing table; more are found again
CELLS_PER_LOW = 32.0  # coarse cells per low triangle (8 and 128 measured slower)

# per low triangle, in `frames`: plane normal n, rows G1 and G2 (plane to b), the least n·N_i, tan θ, ‖Uᵀ·D‖
# and ‖nᵀ·D‖ (D: the normal's change per unit length in the plane), and B (plane coordinates to b)
F_N, F_G1, F_G2 = 0, 3, 6
F_CMIN, F_TAN, F_GF, F_NF = 9, 10, 11, 12
F_B11, F_B12, F_B22 = 13, 14, 15
F_GN0, F_GN1, F_GN2 = 16, 17, 18  # |∇b_i|: how fast each barycentric changes with distance in the plane
F_COUNT = 19


@dataclass
class Pairs:
    """Which high triangles each low triangle's samples are tested against."""
    frames: np.ndarray  # (L, F_COUNT) float64
    suitable: np.ndarray  # (L,) bool: cast here; the others go to the walk
    starts: np.ndarray  # (L + 1,) int64: L's high triangles are tri[starts[L]:starts[L + 1]], ascending
    tri: np.ndarray  # (P,) int32
    reach: float
    boxes: np.ndarray | None = None  # (P, 4) int32 sample cells of each pair (`_box`), for boxes_key's grid
    shapes: np.ndarray | None = None  # (P, 9) float32 the region within each box, H's top (`_keep_shape`)
    boxes_key: tuple | None = None

    def __len__(self) -> int:
        return len(self.tri)


def _high(positions, triangles):
    positions = np.ascontiguousarray(positions, np.float64)
    triangles = np.asarray(triangles)
    if positions.ndim != 2 or positions.shape[1] != 3 or triangles.ndim != 2 or triangles.shape[1] != 3:
        raise ValueError("high positions must be (V, 3) and triangles (T, 3)")
    if len(triangles) and not (triangles.min() >= 0 and triangles.max() < len(positions)):
        raise ValueError("high triangle index out of range")
    # int32, as meshes hold them: a copy to int64 cost 8 ms a call for 1.3M triangles, twice a bake
    return positions, np.ascontiguousarray(triangles, np.int32)


def pair_triangles(low_corners: np.ndarray, low_normals: np.ndarray, positions: np.ndarray,
                   triangles: np.ndarray, front: float, back: float, max_pairs: int | None = None) -> Pairs | None:
    """The (low, high) triangle pairs of a bake and each low triangle's frame, or None where there would be
    more than max_pairs of them (rays long against the meshes pair every high triangle with many low ones).

    low_corners (L, 3, 3) float64 and low_normals (L, 3, 3) float32, as the cast reads them; the high mesh as
    positions (V, 3) and triangles (T, 3)."""
    low_corners = np.ascontiguousarray(low_corners, np.float64)
    low_normals = np.ascontiguousarray(low_normals, np.float32)
    positions, triangles = _high(positions, triangles)
    for name, a in (("low_corners", low_corners), ("low_normals", low_normals)):
        if a.ndim != 3 or a.shape[1:] != (3, 3):
            raise ValueError(f"{name} must be (T, 3, 3)")
    if low_normals.shape != low_corners.shape:
        raise ValueError("low_normals must match low_corners")
    if not (front >= 0 and back >= 0):
        raise ValueError("front and back must be non-negative")
    reach = float(max(front, back))
    n_low = len(low_corners)
    frames = np.zeros((n_low, F_COUNT))
    suitable = np.zeros(n_low, np.bool_)
    boxes = np.zeros((n_low, 2, 3))
    _frames(low_corners, low_normals, reach, frames, suitable, boxes)
    if not suitable.any() or len(triangles) == 0:
        return Pairs(frames, suitable, np.zeros(n_low + 1, np.int64), np.zeros(0, np.int32), reach)
    lo = boxes[suitable, 0].min(axis=0)
    hi = boxes[suitable, 1].max(axis=0)
    # about CELLS_PER_LOW cells per low triangle: each high triangle then meets a handful of prisms
    extent = np.maximum(hi - lo, 1e-12 * max(1.0, float(np.abs(hi).max(initial=0.0))))
    cell = float((np.prod(extent) / (CELLS_PER_LOW * suitable.sum())) ** (1.0 / 3.0))
    cell = max(cell, float(extent.max()) / 256.0)
    dims = np.minimum(np.ceil(extent / cell).astype(np.int64), 256).clip(1)
    cell_lo = np.zeros((n_low, 3), np.int64)
    cell_hi = np.zeros((n_low, 3), np.int64)
    cell_starts, cell_low = _low_cells(boxes, suitable, lo, cell, dims, cell_lo, cell_hi)
    # One geometric pass: each high triangle's first _CAP low triangles into a table (a very few meet more:
    # found again, all of them), then a counting sort by low triangle that keeps each list ascending.
    n_high = len(triangles)
    everyone = np.arange(n_high, dtype=np.int64)
    found = np.empty(n_high * _CAP, np.int32)
    total = np.zeros(n_high, np.int64)
    _pair_pass(positions, triangles, low_corners, frames, boxes, cell_lo, cell_hi, lo, cell, dims, cell_starts,
               cell_low, reach, everyone, everyone * _CAP, _CAP, found, total, True)
    h_starts = np.zeros(n_high + 1, np.int64)
    np.cumsum(total, out=h_starts[1:])
    if max_pairs is not None and h_starts[-1] > max_pairs:
        return None
    ragged = np.empty(int(h_starts[-1]), np.int32)
    _copy_found(found, total, h_starts, ragged)
    more = np.flatnonzero(total > _CAP)
    if len(more):
        _pair_pass(positions, triangles, low_corners, frames, boxes, cell_lo, cell_hi, lo, cell, dims, cell_starts,
                   cell_low, reach, more, h_starts[more], 1 << 62, ragged, total, False)
    del found
    chunks = max(1, min(n_high // 4096, 8 * get_num_threads()))
    counts = np.zeros((chunks, n_low), np.int64)
    _count_by_low(h_starts, ragged, counts)
    starts = np.zeros(n_low + 1, np.int64)
    np.cumsum(counts.sum(axis=0), out=starts[1:])
    # chunk c of low triangle L writes from starts[L] + the counts of L in the chunks before c
    offsets = (starts[:-1][None, :] + np.cumsum(counts, axis=0) - counts).astype(np.int64)
    tri = np.empty(int(starts[-1]), np.int32)
    _fill_by_low(h_starts, ragged, offsets, tri)
    return Pairs(frames, suitable, starts, tri, reach)


@njit(cache=True, nogil=True, inline="always")
def _norm2(a, b, d):
    """Operator 2-norm of a matrix whose Gram matrix is [[a, b], [b, d]], rounded up a little."""
    half = 0.5 * (a + d)
    return math.sqrt(half + math.sqrt(max(0.25 * (a - d) ** 2 + b * b, 0.0))) * (1.0 + 1e-9)


@njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def _frames(low_corners, low_normals, reach, frames, suitable, boxes):
    for t in prange(low_corners.shape[0]):
        v = low_corners[t]
        ax, ay, az = v[1, 0] - v[0, 0], v[1, 1] - v[0, 1], v[1, 2] - v[0, 2]
        bx, by, bz = v[2, 0] - v[0, 0], v[2, 1] - v[0, 1], v[2, 2] - v[0, 2]
        cx = ay * bz - az * by
        cy = az * bx - ax * bz
        cz = ax * by - ay * bx
        area2 = cx * cx + cy * cy + cz * cz
        ok = area2 > 0.0 and area2 < math.inf
        if not ok:
            continue
        inv = 1.0 / area2
        ln = math.sqrt(area2)
        nx, ny, nz = cx / ln, cy / ln, cz / ln
        frames[t, F_N], frames[t, F_N + 1], frames[t, F_N + 2] = nx, ny, nz
        # Baldwin–Weber rows: b1 = G1·(q − P0), b2 = G2·(q − P0) for q in the plane, 0 along n
        frames[t, F_G1] = (by * cz - bz * cy) * inv
        frames[t, F_G1 + 1] = (bz * cx - bx * cz) * inv
        frames[t, F_G1 + 2] = (bx * cy - by * cx) * inv
        frames[t, F_G2] = (cy * az - cz * ay) * inv
        frames[t, F_G2 + 1] = (cz * ax - cx * az) * inv
        frames[t, F_G2 + 2] = (cx * ay - cy * ax) * inv
        nrm = low_normals[t]
        c_min = math.inf
        tan_max = 0.0
        for i in range(3):
            mx, my, mz = np.float64(nrm[i, 0]), np.float64(nrm[i, 1]), np.float64(nrm[i, 2])
            length = math.sqrt(mx * mx + my * my + mz * mz)
            c = mx * nx + my * ny + mz * nz
            if not (length > 0.0 and c >= _MIN_COS * length):
                ok = False
                break
            c_min = min(c_min, c)
            tx, ty, tz = mx - c * nx, my - c * ny, mz - c * nz
            tan_max = max(tan_max, math.sqrt(tx * tx + ty * ty + tz * tz) / c)
        if not ok:
            continue
        f1x = np.float64(nrm[1, 0]) - np.float64(nrm[0, 0])
        f1y = np.float64(nrm[1, 1]) - np.float64(nrm[0, 1])
        f1z = np.float64(nrm[1, 2]) - np.float64(nrm[0, 2])
        f2x = np.float64(nrm[2, 0]) - np.float64(nrm[0, 0])
        f2y = np.float64(nrm[2, 1]) - np.float64(nrm[0, 1])
        f2z = np.float64(nrm[2, 2]) - np.float64(nrm[0, 2])
        g = frames[t]
        frames[t, F_CMIN] = c_min
        frames[t, F_TAN] = tan_max
        # The normal's change per unit length in the plane, D = F·B (B: plane coordinates y to b, over an
        # orthonormal basis u, v of the plane), split into its in-plane part Uᵀ·D (2 × 2, curvature-like) and
        # its part along n. Norms taken over b instead run ten times too large on sliver triangles.
        la = math.sqrt(ax * ax + ay * ay + az * az)
        ux, uy, uz = ax / la, ay / la, az / la
        vx, vy, vz = ny * uz - nz * uy, nz * ux - nx * uz, nx * uy - ny * ux
        e2u = ux * bx + uy * by + uz * bz
        e2v = vx * bx + vy * by + vz * bz
        # B = inverse of [[la, e2u], [0, e2v]]
        b11, b12, b22 = 1.0 / la, -e2u / (la * e2v), 1.0 / e2v
        d1x, d1y, d1z = f1x * b11, f1y * b11, f1z * b11
        d2x, d2y, d2z = f1x * b12 + f2x * b22, f1y * b12 + f2y * b22, f1z * b12 + f2z * b22
        a11 = ux * d1x + uy * d1y + uz * d1z
        a12 = ux * d2x + uy * d2y + uz * d2z
        a21 = vx * d1x + vy * d1y + vz * d1z
        a22 = vx * d2x + vy * d2y + vz * d2z
        frames[t, F_GF] = _norm2(a11 * a11 + a21 * a21, a11 * a12 + a21 * a22, a12 * a12 + a22 * a22)
        n1 = nx * d1x + ny * d1y + nz * d1z
        n2 = nx * d2x + ny * d2y + nz * d2z
        frames[t, F_NF] = math.sqrt(n1 * n1 + n2 * n2) * (1.0 + 1e-9)
        frames[t, F_B11], frames[t, F_B12], frames[t, F_B22] = b11, b12, b22
        frames[t, F_GN1] = math.sqrt(g[F_G1] ** 2 + g[F_G1 + 1] ** 2 + g[F_G1 + 2] ** 2) * (1.0 + 1e-9)
        frames[t, F_GN2] = math.sqrt(g[F_G2] ** 2 + g[F_G2 + 1] ** 2 + g[F_G2 + 2] ** 2) * (1.0 + 1e-9)
        frames[t, F_GN0] = math.sqrt((g[F_G1] + g[F_G2]) ** 2 + (g[F_G1 + 1] + g[F_G2 + 1]) ** 2
                                     + (g[F_G1 + 2] + g[F_G2 + 2]) ** 2) * (1.0 + 1e-9)
        # the prism: P(b) + s·N(b) with |s|·|N(b)| ≤ reach, |N(b)| ≥ c_min: within the corners ± reach/c_min·N_i
        span = reach / c_min * 1.0001 + 1e-12
        for k in range(3):
            lo = math.inf
            hi = -math.inf
            for i in range(3):
                m = np.float64(nrm[i, k])
                lo = min(lo, v[i, k] - span * abs(m))
                hi = max(hi, v[i, k] + span * abs(m))
            grow = 1e-5 * (hi - lo) + 1e-300  # samples up to _B_TOL outside the triangle
            boxes[t, 0, k] = lo - grow
            boxes[t, 1, k] = hi + grow
        for k in range(F_COUNT):
            ok = ok and abs(frames[t, k]) < math.inf
        for k in range(3):
            ok = ok and abs(boxes[t, 0, k]) < math.inf and abs(boxes[t, 1, k]) < math.inf
        suitable[t] = ok


@njit(cache=True, nogil=True)
def _cell_range(lo_pt, hi_pt, lo, cell, dims, out_lo, out_hi):
    inside = True
    for k in range(3):
        a = int(math.floor((lo_pt[k] - lo[k]) / cell))
        b = int(math.floor((hi_pt[k] - lo[k]) / cell))
        if b < 0 or a >= dims[k]:
            inside = False
        out_lo[k] = min(max(a, 0), dims[k] - 1)
        out_hi[k] = min(max(b, 0), dims[k] - 1)
    return inside


@njit(cache=True, nogil=True)
def _low_cells(boxes, suitable, lo, cell, dims, cell_lo, cell_hi):
    """CSR of the low triangles whose prism box meets each coarse cell."""
    n_cells = dims[0] * dims[1] * dims[2]
    counts = np.zeros(n_cells + 1, np.int64)
    for t in range(boxes.shape[0]):
        if not suitable[t]:
            continue
        _cell_range(boxes[t, 0], boxes[t, 1], lo, cell, dims, cell_lo[t], cell_hi[t])
        for x in range(cell_lo[t, 0], cell_hi[t, 0] + 1):
            for y in range(cell_lo[t, 1], cell_hi[t, 1] + 1):
                for z in range(cell_lo[t, 2], cell_hi[t, 2] + 1):
                    counts[(x * dims[1] + y) * dims[2] + z + 1] += 1
    starts = np.cumsum(counts)
    fill = starts[:-1].copy()
    items = np.empty(starts[-1], np.int32)
    for t in range(boxes.shape[0]):
        if not suitable[t]:
            continue
        for x in range(cell_lo[t, 0], cell_hi[t, 0] + 1):
            for y in range(cell_lo[t, 1], cell_hi[t, 1] + 1):
                for z in range(cell_lo[t, 2], cell_hi[t, 2] + 1):
                    c = (x * dims[1] + y) * dims[2] + z
                    items[fill[c]] = t
                    fill[c] += 1
    return starts, items


# High triangles are paired a cluster at a time: _CLUSTER consecutive ones, which lie close together in scans and
# subdivided meshes. A cluster's box finds the low triangles near it once, and each of those is tested against the
# cluster's triangles in one vector loop (for the 1.3M-triangle sphere this pass took 47 to 57% less CPU time than
# one triangle at a time with branches, pair_triangles 43% less; the same pairs). A cluster whose box spans more
# than _CLUSTER_CELLS coarse cells (its triangles lie apart) is paired triangle by triangle, by the same test.
_CLUSTER = 16
_CLUSTER_CELLS = 8


@njit(cache=True, nogil=True, inline="always")
def _corners(positions, triangles, which, i0, m, lo, cell, dims, q, box, k_lo, k_hi):
    """High triangles which[i0:i0 + m]: their corners into q (9, m), coordinate by coordinate; their boxes into
    box[0:6] and the coarse cells these meet into box[6:12] (as _cell_range, in floats; box[6] is −1 for a
    triangle outside the grid or not finite); the cluster's box into k_lo, k_hi. Returns whether it is finite."""
    for i in range(m):
        h = which[i0 + i]
        for j in range(3):
            v = triangles[h, j]
            q[3 * j, i] = positions[v, 0]
            q[3 * j + 1, i] = positions[v, 1]
            q[3 * j + 2, i] = positions[v, 2]
    finite = True
    for k in range(3):
        lo_k = math.inf
        hi_k = -math.inf
        for i in range(m):
            a = min(q[k, i], q[3 + k, i], q[6 + k, i])
            b = max(q[k, i], q[3 + k, i], q[6 + k, i])
            box[k, i] = a
            box[3 + k, i] = b
            ca = math.floor((a - lo[k]) / cell)
            cb = math.floor((b - lo[k]) / cell)
            finite_i = (abs(q[k, i]) < math.inf) & (abs(q[3 + k, i]) < math.inf) & (abs(q[6 + k, i]) < math.inf)
            inside = (cb >= 0.0) & (ca < dims[k]) & finite_i  # (min and max can pass over a NaN)
            box[6 + k, i] = min(max(ca, 0.0), dims[k] - 1.0) if inside else -1.0
            box[9 + k, i] = min(max(cb, 0.0), dims[k] - 1.0)
            lo_k = min(lo_k, a)
            hi_k = max(hi_k, b)
        k_lo[k] = lo_k
        k_hi[k] = hi_k
        finite = finite and abs(lo_k) < math.inf and abs(hi_k) < math.inf
    for i in range(m):
        box[6, i] = box[6, i] if (box[7, i] >= 0.0) & (box[8, i] >= 0.0) else -1.0
    return finite


@njit(cache=True, nogil=True, inline="always")
def _lows_near(k_lo, k_hi, lo, cell, dims, a_lo, a_hi, cell_starts, cell_low, cell_lo, boxes, max_cells, cands):
    """The low triangles whose prism boxes meet the box [k_lo, k_hi] (grown by a hair for hits up to _BARY_EPS
    outside H) into cands, each once; their count, or −1 where the box spans more than max_cells coarse cells."""
    if not _cell_range(k_lo, k_hi, lo, cell, dims, a_lo, a_hi):
        return 0
    if (a_hi[0] - a_lo[0] + 1) * (a_hi[1] - a_lo[1] + 1) * (a_hi[2] - a_lo[2] + 1) > max_cells:
        return -1
    slack = 1e-6 * (k_hi[0] - k_lo[0] + k_hi[1] - k_lo[1] + k_hi[2] - k_lo[2])
    n_c = 0
    for x in range(a_lo[0], a_hi[0] + 1):
        for y in range(a_lo[1], a_hi[1] + 1):
            for z in range(a_lo[2], a_hi[2] + 1):
                cidx = (x * dims[1] + y) * dims[2] + z
                for kk in range(cell_starts[cidx], cell_starts[cidx + 1]):
                    t = cell_low[kk]
                    # each low triangle once: in the first cell both boxes share
                    if (x != max(a_lo[0], cell_lo[t, 0]) or y != max(a_lo[1], cell_lo[t, 1])
                            or z != max(a_lo[2], cell_lo[t, 2])):
                        continue
                    if ((k_hi[0] + slack >= boxes[t, 0, 0]) & (k_lo[0] - slack <= boxes[t, 1, 0])
                            & (k_hi[1] + slack >= boxes[t, 0, 1]) & (k_lo[1] - slack <= boxes[t, 1, 1])
                            & (k_hi[2] + slack >= boxes[t, 0, 2]) & (k_lo[2] - slack <= boxes[t, 1, 2])):
                        cands[n_c] = t
                        n_c += 1
    return n_c


@njit(cache=True, nogil=True, inline="always")
def _pair_lows(q, box, i_a, i_b, cands, n_c, low_corners, frames, boxes, cell_lo, cell_hi, reach, meet, got, out,
               out_at, i0, cap):
    """Each of low triangles cands[:n_c] against high triangles i_a .. i_b − 1 of the cluster (`_corners`), without
    branches: it is appended to the list of each H that may meet its prism (conservative), by three tests. H's
    box (grown by a hair) meets the prism's, in a coarse cell of both (the grid's own rule). H's corner heights over
    L's plane reach into ±reach. No edge line of L in the plane, moved out by reach · tan θ, has all of H's feet
    beyond it (θ: the largest angle between a corner normal and L's normal, which bounds every interpolated
    normal's too; the shift uses the largest height of H within the slab)."""
    tol = 1e-9 * reach + 1e-300
    for kk in range(n_c):
        t = cands[kk]
        b0x, b0y, b0z = boxes[t, 0, 0], boxes[t, 0, 1], boxes[t, 0, 2]
        b1x, b1y, b1z = boxes[t, 1, 0], boxes[t, 1, 1], boxes[t, 1, 2]
        l0x, l0y, l0z = np.float64(cell_lo[t, 0]), np.float64(cell_lo[t, 1]), np.float64(cell_lo[t, 2])
        l1x, l1y, l1z = np.float64(cell_hi[t, 0]), np.float64(cell_hi[t, 1]), np.float64(cell_hi[t, 2])
        px, py, pz = low_corners[t, 0, 0], low_corners[t, 0, 1], low_corners[t, 0, 2]
        nx, ny, nz = frames[t, F_N], frames[t, F_N + 1], frames[t, F_N + 2]
        g1x, g1y, g1z = frames[t, F_G1], frames[t, F_G1 + 1], frames[t, F_G1 + 2]
        g2x, g2y, g2z = frames[t, F_G2], frames[t, F_G2 + 1], frames[t, F_G2 + 2]
        tan_t = frames[t, F_TAN]
        gn0, gn1, gn2 = frames[t, F_GN0], frames[t, F_GN1], frames[t, F_GN2]
        for i in range(i_a, i_b):
            sl = 1e-6 * (box[3, i] - box[0, i] + box[4, i] - box[1, i] + box[5, i] - box[2, i])
            ok = ((box[3, i] + sl >= b0x) & (box[0, i] - sl <= b1x) & (box[4, i] + sl >= b0y)
                  & (box[1, i] - sl <= b1y) & (box[5, i] + sl >= b0z) & (box[2, i] - sl <= b1z))
            ok = (ok & (box[6, i] >= 0.0) & (box[6, i] <= l1x) & (box[9, i] >= l0x) & (box[7, i] <= l1y)
                  & (box[10, i] >= l0y) & (box[8, i] <= l1z) & (box[11, i] >= l0z))
            w0x, w0y, w0z = q[0, i] - px, q[1, i] - py, q[2, i] - pz
            w1x, w1y, w1z = q[3, i] - px, q[4, i] - py, q[5, i] - pz
            w2x, w2y, w2z = q[6, i] - px, q[7, i] - py, q[8, i] - pz
            e0 = w0x * nx + w0y * ny + w0z * nz
            e1 = w1x * nx + w1y * ny + w1z * nz
            e2 = w2x * nx + w2y * ny + w2z * nz
            h_lo = min(e0, e1, e2)
            h_hi = max(e0, e1, e2)
            ok = ok & (h_lo <= reach + tol) & (h_hi >= -reach - tol)
            shift = min(reach, max(abs(h_lo), abs(h_hi))) * tan_t * 1.0001 + tol
            s0, s1, s2 = -shift * gn0 - _B_TOL, -shift * gn1 - _B_TOL, -shift * gn2 - _B_TOL
            c10 = g1x * w0x + g1y * w0y + g1z * w0z
            c11 = g1x * w1x + g1y * w1y + g1z * w1z
            c12 = g1x * w2x + g1y * w2y + g1z * w2z
            c20 = g2x * w0x + g2y * w0y + g2z * w0z
            c21 = g2x * w1x + g2y * w1y + g2z * w1z
            c22 = g2x * w2x + g2y * w2y + g2z * w2z
            out1 = (c10 < s1) & (c11 < s1) & (c12 < s1)
            out2 = (c20 < s2) & (c21 < s2) & (c22 < s2)
            out0 = ((1.0 - c10 - c20) < s0) & ((1.0 - c11 - c21) < s0) & ((1.0 - c12 - c22) < s0)
            meet[i] = ok & (not (out0 | out1 | out2))
        for i in range(i_a, i_b):
            if meet[i]:
                if got[i] < cap:
                    out[out_at[i0 + i] + got[i]] = t
                got[i] += 1


@njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def _pair_pass(positions, triangles, low_corners, frames, boxes, cell_lo, cell_hi, lo, cell, dims, cell_starts,
               cell_low, reach, which, out_at, cap, out, total, count):
    """For high triangles which[i]: the low triangles whose prisms they may meet, the first `cap` of them
    into out[out_at[i]:], and (with count) how many there are into total[which[i]]."""
    n = which.shape[0]
    n_cl = (n + _CLUSTER - 1) // _CLUSTER
    chunks = max(1, min(n_cl // 64, 64))
    for c in prange(chunks):
        a_lo = np.empty(3, np.int64)
        a_hi = np.empty(3, np.int64)
        k_lo = np.empty(3)
        k_hi = np.empty(3)
        q = np.empty((9, _CLUSTER))
        box = np.empty((12, _CLUSTER))
        meet = np.empty(_CLUSTER, np.bool_)
        got = np.zeros(_CLUSTER, np.int64)
        cands = np.empty(low_corners.shape[0], np.int32)
        for cl in range(n_cl * c // chunks, n_cl * (c + 1) // chunks):
            i0 = cl * _CLUSTER
            m = min(n, i0 + _CLUSTER) - i0
            got[:] = 0
            n_c = -1
            if _corners(positions, triangles, which, i0, m, lo, cell, dims, q, box, k_lo, k_hi):
                n_c = _lows_near(k_lo, k_hi, lo, cell, dims, a_lo, a_hi, cell_starts, cell_low, cell_lo, boxes,
                                 _CLUSTER_CELLS, cands)
            if n_c >= 0:
                _pair_lows(q, box, 0, m, cands, n_c, low_corners, frames, boxes, cell_lo, cell_hi, reach, meet, got,
                           out, out_at, i0, cap)
            else:  # triangles apart, or one not finite: one by one
                for i in range(m):
                    if box[6, i] >= 0.0:
                        for k in range(3):
                            k_lo[k] = box[k, i]
                            k_hi[k] = box[3 + k, i]
                        n_1 = _lows_near(k_lo, k_hi, lo, cell, dims, a_lo, a_hi, cell_starts, cell_low, cell_lo,
                                         boxes, 1 << 62, cands)
                        _pair_lows(q, box, i, i + 1, cands, n_1, low_corners, frames, boxes, cell_lo, cell_hi, reach,
                                   meet, got, out, out_at, i0, cap)
            if count:
                for i in range(m):
                    total[which[i0 + i]] = got[i]


@njit(cache=True, nogil=True, parallel=True)
def _copy_found(found, total, h_starts, ragged):
    for h in prange(total.shape[0]):
        if total[h] <= _CAP:
            for k in range(total[h]):
                ragged[h_starts[h] + k] = found[h * _CAP + k]


@njit(cache=True, nogil=True, parallel=True)
def _count_by_low(h_starts, ragged, counts):
    n = h_starts.shape[0] - 1
    chunks = counts.shape[0]
    for c in prange(chunks):
        for k in range(h_starts[n * c // chunks], h_starts[n * (c + 1) // chunks]):
            counts[c, ragged[k]] += 1


@njit(cache=True, nogil=True, parallel=True)
def _fill_by_low(h_starts, ragged, offsets, tri):
    """Each chunk of high triangles, in order, writes its (L, H) pairs at L's next slots: lists ascend by H."""
    n = h_starts.shape[0] - 1
    chunks = offsets.shape[0]
    for c in prange(chunks):
        for h in range(n * c // chunks, n * (c + 1) // chunks):
            for k in range(h_starts[h], h_starts[h + 1]):
                t = ragged[k]
                tri[offsets[c, t]] = h
                offsets[c, t] += 1


@njit(cache=True, nogil=True, inline="always")
def _plane_length(low, d1, d2):
    """|d1·(P1 − P0) + d2·(P2 − P0)|: a step in b as a length."""
    dx = d1 * (low[1, 0] - low[0, 0]) + d2 * (low[2, 0] - low[0, 0])
    dy = d1 * (low[1, 1] - low[0, 1]) + d2 * (low[2, 1] - low[0, 1])
    dz = d1 * (low[1, 2] - low[0, 2]) + d2 * (low[2, 2] - low[0, 2])
    return math.sqrt(dx * dx + dy * dy + dz * dz)


@njit(cache=True, nogil=True, inline="always")
def _foot(x, y, z, low, fr):
    """Barycentrics of the foot of (x, y, z) in low triangle `low`'s plane, and its height over the plane."""
    wx, wy, wz = x - low[0, 0], y - low[0, 1], z - low[0, 2]
    return (fr[F_G1] * wx + fr[F_G1 + 1] * wy + fr[F_G1 + 2] * wz, fr[F_G2] * wx + fr[F_G2 + 1] * wy + fr[F_G2 + 2] * wz,
            fr[F_N] * wx + fr[F_N + 1] * wy + fr[F_N + 2] * wz)


@njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _project(x, y, z, low, nrm, fr):
    """Barycentrics b of the ray of low triangle `low` (3, 3) through (x, y, z): P(b) + s·N(b) = (x, y, z).
    Returns (b1, b2, s, c, tau, error bound in lengths, ok); c = n·N(b), tau = the length of N(b)'s part in
    the plane."""
    p0 = low[0]
    wx, wy, wz = x - p0[0], y - p0[1], z - p0[2]
    nx, ny, nz = fr[F_N], fr[F_N + 1], fr[F_N + 2]
    h = nx * wx + ny * wy + nz * wz
    b1 = fr[F_G1] * wx + fr[F_G1 + 1] * wy + fr[F_G1 + 2] * wz
    b2 = fr[F_G2] * wx + fr[F_G2 + 1] * wy + fr[F_G2 + 2] * wz
    step = 0.0
    for _ in range(_ITERATIONS):
        mx, my, mz = _interpolate(nrm, 1.0 - b1 - b2, b1, b2)
        c = nx * mx + ny * my + nz * mz
        if not (c > 0.0):
            return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False
        s = h / c
        qx, qy, qz = wx - s * mx, wy - s * my, wz - s * mz
        n1 = fr[F_G1] * qx + fr[F_G1 + 1] * qy + fr[F_G1 + 2] * qz
        n2 = fr[F_G2] * qx + fr[F_G2 + 1] * qy + fr[F_G2 + 2] * qz
        d1, d2 = n1 - b1, n2 - b2
        step = _plane_length(low, d1, d2)
        b1, b2 = n1, n2
    mx, my, mz = _interpolate(nrm, 1.0 - b1 - b2, b1, b2)
    c = nx * mx + ny * my + nz * mz
    if not (c > 0.0):
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False
    s = h / c
    tau = math.sqrt(max(mx * mx + my * my + mz * mz - c * c, 0.0))  # |N|'s part in the plane
    # In plane coordinates the step map's derivative is −s·Uᵀ·Q·D = −s·(Uᵀ·D − (Uᵀ·N)(nᵀ·D)/c), Q the
    # projection onto L's plane along N; a quarter more, as it is taken at the last iterate only.
    k = 1.25 * abs(s) * (fr[F_GF] + tau * fr[F_NF] / c)
    if not (k < _KAPPA_MAX):
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False
    err = step * k / (1.0 - k)
    ok = abs(b1) < math.inf and abs(b2) < math.inf and err < math.inf
    return b1, b2, s, c, tau, err, ok


_BLOCK = 1 << 16  # samples of one low triangle whose rays are held at once (a quad's triangle has millions)
_FAR = 1 << 30  # a box without bounds
# A box of at most this many cells is tested whole, without its rows' spans: the 1.3M-triangle sphere's boxes
# hold 13 cells (4 rows), and a span cost more than the tests it spared (its cast 28% less CPU time; the same hits)
_SMALL_BOX = 32
_NARROW = 7  # a small box at most this many cells wide is tested as one gathered vector (`_cast_block`)


@njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _box(pa, pb, pc, low, fr, corners, reach, inv_c, ku, kv, lean, shape):
    """The sample cells [c_lo, c_hi] × [r_lo, r_hi] in which the ray of any sample of L that hits a high
    triangle starts, from its corners' rows of `_boxes` (`_project`'s results, then `_foot`'s). Two regions
    hold every such sample, each a triangle in sample cells grown by (gu, gv); the box is that of both:
    - the projections along L's rays, grown by the margin (module docstring), where the margin holds;
    - the corners' feet in L's plane, moved back along the rays' lean: a ray from P(b) meets height h at the
      foot P(b) + h·τ(b), τ = N's part in the plane over n·N. As b runs over L, τ(b) runs over the triangle
      of the corners' τ_i (a projective image of L), and h over the corners' heights, clipped to the reach;
      lean (3, 2) holds the τ_i in sample cells.
    The smaller region's triangle and growth go to shape[:8], for `_spans`, and H's top to shape[8]: the
    largest height over L's plane of any point that can be hit, or inf where it is above the plane. ku, kv:
    sample cells per unit length in L's plane along the grid's two axes (the norms of the rows of M·B); inv_c: a
    little more than 1 / c_min."""
    u0, v0 = corners[0, 0], corners[0, 1]
    ua, va = corners[1, 0] - u0, corners[1, 1] - v0
    ub, vb = corners[2, 0] - u0, corners[2, 1] - v0
    # rounding: samples find their cell from their barycentrics by the same formula, in float64
    fuzz = 1e-6 * (1.0 + abs(ua) + abs(ub) + abs(va) + abs(vb))
    # heights of the points that can be hit: hits up to _BARY_EPS outside H lie a hair beyond its corners'
    h_big = max(abs(pa[9]), abs(pb[9]), abs(pc[9]))
    h_slack = 1e-8 * (h_big + reach) + 1e-300
    h_reach = reach * (1.0 + 1e-6) + h_slack
    top = max(pa[9], pb[9], pc[9]) + h_slack
    bottom = min(pa[9], pb[9], pc[9]) - h_slack
    shape[8] = top if top < 0.0 else math.inf
    h_lo, h_hi = max(bottom, -h_reach), min(top, h_reach)
    h_max = max(abs(h_lo), abs(h_hi))
    # the start of a ray lies at the foot minus h·τ: its offset within [lu, hu] × [lv, hv]
    lu = lv = math.inf
    hu = hv = -math.inf
    big = 0.0
    for i in range(3):
        for hh in (h_lo, h_hi):
            lu = min(lu, -hh * lean[i, 0])
            hu = max(hu, -hh * lean[i, 0])
            lv = min(lv, -hh * lean[i, 1])
            hv = max(hv, -hh * lean[i, 1])
        big = max(big, abs(lean[i, 0]), abs(lean[i, 1]))
    # samples up to _B_TOL outside L: τ a little outside the triangle of the τ_i (weights down to about
    # −_B_TOL·c_max/c_min, c ≥ _MIN_COS·|N|)
    lean_slack = 1e-3 * big * h_max
    mu, mv = 0.5 * (lu + hu), 0.5 * (lv + hv)
    for j, q in enumerate((pa, pb, pc)):
        shape[2 * j] = u0 + q[7] * ua + q[8] * ub + mu
        shape[2 * j + 1] = v0 + q[7] * va + q[8] * vb + mv
    ulo, uhi = min(shape[0], shape[2], shape[4]), max(shape[0], shape[2], shape[4])
    vlo, vhi = min(shape[1], shape[3], shape[5]), max(shape[1], shape[3], shape[5])
    # and a hair beyond H's feet
    slack = fuzz + lean_slack + 1e-8 * (uhi - ulo + vhi - vlo)
    shape[6] = 0.5 * (hu - lu) + slack
    shape[7] = 0.5 * (hv - lv) + slack
    ulo, uhi, vlo, vhi = ulo - shape[6], uhi + shape[6], vlo - shape[7], vhi + shape[7]
    if not (h_lo <= h_hi):
        return 0, -1, 0, -1  # H lies beyond the reach of every ray
    if not (ulo <= uhi and vlo <= vhi):  # not finite
        ulo, uhi, vlo, vhi = -_FAR, _FAR, -_FAR, _FAR
        shape[6] = math.inf
    a1, a2, sa, ca, ta, ea, oka = pa[0], pa[1], pa[2], pa[3], pa[4], pa[5], pa[6] > 0.0
    b1, b2, sb, cb, tb, eb, okb = pb[0], pb[1], pb[2], pb[3], pb[4], pb[5], pb[6] > 0.0
    c1, c2, sc, cc, tc, ec, okc = pc[0], pc[1], pc[2], pc[3], pc[4], pc[5], pc[6] > 0.0
    # the hit point's |s| is its height over c_min, the height bounded as above
    s_max = max(h_max * inv_c, abs(sa), abs(sb), abs(sc))
    kappa = s_max * (fr[F_GF] + max(ta, tb, tc) * fr[F_NF] / min(ca, cb, cc)) if oka and okb and okc else 1.0
    if kappa < _KAPPA_MAX:
        err = max(ea, eb, ec)
        # the projections' diameter in L's plane, in lengths
        rho = max(_plane_length(low, a1 - b1, a2 - b2), _plane_length(low, b1 - c1, b2 - c2),
                  _plane_length(low, c1 - a1, c2 - a2))
        rho += 2.0 * err
        reach_off = kappa * rho / (1.0 - kappa) + err  # in lengths, in the plane
        gu, gv = ku * reach_off + fuzz, kv * reach_off + fuzz
        xa, ya = u0 + a1 * ua + a2 * ub, v0 + a1 * va + a2 * vb
        xb, yb = u0 + b1 * ua + b2 * ub, v0 + b1 * va + b2 * vb
        xc, yc = u0 + c1 * ua + c2 * ub, v0 + c1 * va + c2 * vb
        pulo, puhi = min(xa, xb, xc) - gu, max(xa, xb, xc) + gu
        pvlo, pvhi = min(ya, yb, yc) - gv, max(ya, yb, yc) + gv
        if pulo <= puhi and pvlo <= pvhi:
            if (puhi - pulo) * (pvhi - pvlo) < (uhi - ulo) * (vhi - vlo):
                shape[0], shape[1], shape[2], shape[3], shape[4], shape[5] = xa, ya, xb, yb, xc, yc
                shape[6], shape[7] = gu, gv
            ulo, uhi, vlo, vhi = max(ulo, pulo), min(uhi, puhi), max(vlo, pvlo), min(vhi, pvhi)
    if not (ulo <= uhi and vlo <= vhi):
        return 0, -1, 0, -1  # no sample's ray meets H
    return (int(math.floor(max(ulo, -_FAR))), int(math.floor(min(uhi, _FAR))),
            int(math.floor(max(vlo, -_FAR))), int(math.floor(min(vhi, _FAR))))


_SHAPE_FAR = 1e6  # shapes reaching farther than this many cells from their box are not kept (float32)


@njit(cache=True, nogil=True, inline="always")
def _keep_shape(shape, c_lo, r_lo, out):
    """shape (`_box`) relative to its box's corner, in float32, grown to cover the rounding; a growth of inf
    where it would not fit (`_spans` then gives whole rows)."""
    big = 0.0
    for j in range(3):
        big = max(big, abs(shape[2 * j] - c_lo), abs(shape[2 * j + 1] - r_lo))
    out[8] = np.float32(shape[8] * (1.0 - 1e-6))  # H's top, below the plane: rounded up
    if not (big < _SHAPE_FAR and shape[6] < _SHAPE_FAR and shape[7] < _SHAPE_FAR):
        out[6] = np.float32(math.inf)
        return
    for j in range(3):
        out[2 * j] = np.float32(shape[2 * j] - c_lo)
        out[2 * j + 1] = np.float32(shape[2 * j + 1] - r_lo)
    rounding = 1e-3 + 1e-6 * big
    out[6] = np.float32(shape[6] + rounding)
    out[7] = np.float32(shape[7] + rounding)


@njit(cache=True, nogil=True, inline="always")
def _spans(shape, y0, count, first, last):
    """The columns (relative to the box) of shape's cells in rows y0 .. y0 + count − 1 (relative): in each row y,
    its triangle's extent over the rows [y − gv, y + 1 + gv], grown by gu, into first[:count] and last[:count]
    (last < first where there is none).

    Every value is computed and then chosen, for all of a box's rows at once: row by row, with branches and six
    divisions, the spans cost about as much as the tests they spared (a band of a 16-sample Spot bake: 0.115 spans
    and 2.9 tests a sample); this way that band's cast took 10 to 12% less CPU time, the same spans."""
    gu = np.float64(shape[6])
    if not (gu < math.inf):
        for r in range(count):
            first[r] = -(1 << 30)
            last[r] = 1 << 30
        return
    gv = np.float64(shape[7])
    ax, ay = np.float64(shape[0]), np.float64(shape[1])
    bx, by = np.float64(shape[2]), np.float64(shape[3])
    cx, cy = np.float64(shape[4]), np.float64(shape[5])
    inf = math.inf
    for r0 in range(count):
        r = np.uint64(r0)
        y = np.float64(y0 + r0)
        ya = y - gv
        yb = y + 1.0 + gv
        lo = inf
        hi = -inf
        for px, py, qx, qy in ((ax, ay, bx, by), (bx, by, cx, cy), (cx, cy, ax, ay)):
            inside = (py >= ya) & (py <= yb)  # the corner
            lo = min(lo, px if inside else inf)
            hi = max(hi, px if inside else -inf)
            sloped = py != qy  # the edge to the next corner, where it crosses the rows' bounds
            dy = qy - py if sloped else 1.0
            e_lo = min(py, qy)
            e_hi = max(py, qy)
            for yy in (ya, yb):
                x = px + (yy - py) * (qx - px) / dy
                on = sloped & (yy >= e_lo) & (yy <= e_hi)
                lo = min(lo, x if on else inf)
                hi = max(hi, x if on else -inf)
        ok = lo <= hi
        f_lo = math.floor(lo - gu) if ok else 0.0
        f_hi = math.floor(hi + gu) if ok else -1.0
        first[r] = np.int64(f_lo)
        last[r] = np.int64(f_hi)


@njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def _boxes(starts, tri, frames, suitable, positions, triangles, low_corners, low_normals, xy, reach, runs, stamps,
           slots, out, shapes):
    """Every pair's box and shape (`_box`, `_keep_shape`); low triangles [runs[k], runs[k + 1]) are one parallel task."""
    for k in prange(runs.shape[0] - 1):
        # each high vertex is projected once per low triangle, not once per triangle that has it (six); one
        # vertex table per run
        stamp = stamps[k]
        slot = slots[k]
        for t in range(runs[k], runs[k + 1]):
            if not suitable[t]:
                continue
            fr = frames[t]
            corners = xy[t]
            ua, va = corners[1, 0] - corners[0, 0], corners[1, 1] - corners[0, 1]
            ub, vb = corners[2, 0] - corners[0, 0], corners[2, 1] - corners[0, 1]
            # M·B: plane coordinates to sample cells; the norm of each row bounds one axis' stretch
            ku = math.sqrt((ua * fr[F_B11]) ** 2 + (ua * fr[F_B12] + ub * fr[F_B22]) ** 2) * (1.0 + 1e-9)
            kv = math.sqrt((va * fr[F_B11]) ** 2 + (va * fr[F_B12] + vb * fr[F_B22]) ** 2) * (1.0 + 1e-9)
            inv_c = 1.0 / (0.999 * fr[F_CMIN])
            nrm = low_normals[t]
            low = low_corners[t]
            done = np.empty((3 * (starts[t + 1] - starts[t]), 10))
            shape = np.empty(9)
            lean = np.empty((3, 2))
            for i in range(3):  # τ_i = (N_i − c_i·n) / c_i, in sample cells
                c_i = fr[F_N] * nrm[i, 0] + fr[F_N + 1] * nrm[i, 1] + fr[F_N + 2] * nrm[i, 2]
                tx = (nrm[i, 0] - c_i * fr[F_N]) / c_i
                ty = (nrm[i, 1] - c_i * fr[F_N + 1]) / c_i
                tz = (nrm[i, 2] - c_i * fr[F_N + 2]) / c_i
                d1 = fr[F_G1] * tx + fr[F_G1 + 1] * ty + fr[F_G1 + 2] * tz
                d2 = fr[F_G2] * tx + fr[F_G2 + 1] * ty + fr[F_G2 + 2] * tz
                lean[i, 0] = d1 * ua + d2 * ub
                lean[i, 1] = d1 * va + d2 * vb
            n_done = 0
            for p in range(starts[t], starts[t + 1]):
                for j in range(3):
                    v = triangles[tri[p], j]
                    if stamp[v] != t:
                        stamp[v] = t
                        slot[v] = n_done
                        q1, q2, sv, cv, tv, ev, ok = _project(positions[v, 0], positions[v, 1], positions[v, 2], low,
                                                             nrm, fr)
                        row = done[n_done]
                        row[0], row[1], row[2], row[3], row[4], row[5] = q1, q2, sv, cv, tv, ev
                        row[6] = 1.0 if ok else 0.0
                        row[7], row[8], row[9] = _foot(positions[v, 0], positions[v, 1], positions[v, 2], low, fr)
                        n_done += 1
                h = tri[p]
                c_lo, c_hi, r_lo, r_hi = _box(done[slot[triangles[h, 0]]], done[slot[triangles[h, 1]]],
                                              done[slot[triangles[h, 2]]], low, fr, corners, reach, inv_c, ku, kv,
                                              lean, shape)
                out[p, 0] = c_lo
                out[p, 1] = c_hi
                out[p, 2] = r_lo
                out[p, 3] = r_hi
                _keep_shape(shape, c_lo, r_lo, shapes[p])


def _runs(counts: np.ndarray, parts: int | None = None) -> np.ndarray:
    """Split indices 0..len(counts) into `parts` runs (default: 4 per thread) of about equal total count."""
    starts = np.zeros(len(counts) + 1, np.int64)
    np.cumsum(counts, out=starts[1:])
    parts = max(1, min(len(counts), parts or 4 * get_num_threads()))
    runs = np.searchsorted(starts[:-1], starts[-1] * np.arange(parts + 1, dtype=np.int64) // parts)
    runs = runs.astype(np.int64)
    runs[0] = 0
    runs[-1] = len(counts)
    return runs


@njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def _cast(starts, tri, all_boxes, all_shapes, suitable, records, low_corners, low_normals, xy, y0, y1, gw, first,
          runs, bary, texel, front, back, skip_back, hit_tri, hit_bary, hit_dist, hit_kind, counts, largest,
          hist_back, hist_scale):
    """Low triangles [runs[k], runs[k + 1]) are one parallel task (a band's triangles are often one run of
    indices: split evenly by index, one thread would get them all). Each task tallies its own samples into
    counts[k] and largest[k] (raycast._tally's counts: cast, front, back, fallback, then the histogram)."""
    for k in prange(runs.shape[0] - 1):
        for t in range(runs[k], runs[k + 1]):
            _cast_low(t, starts, tri, all_boxes, all_shapes, suitable, records, low_corners, low_normals, xy, y0, y1,
                      gw, first, bary, texel, front, back, skip_back, hit_tri, hit_bary, hit_dist, hit_kind, counts[k],
                      largest[k:k + 1], hist_back, hist_scale)


@njit(cache=True, nogil=True, error_model="numpy")
def _cast_low(t, starts, tri, all_boxes, all_shapes, suitable, records, low_corners, low_normals, xy, y0, y1, gw, first,
              bary, texel, front, back, skip_back, hit_tri, hit_bary, hit_dist, hit_kind, counts, largest, hist_back,
              hist_scale):
    tmax = front + back
    tol = 1e-9 * (1.0 + tmax)
    f0 = first[t]
    f1 = first[t + 1]
    if f1 == f0:
        return
    if not suitable[t]:
        _not_cast(f0, f1, hit_tri, hit_bary, hit_dist, hit_kind)
        return
    corners = xy[t]
    # L's sample cells in this band, in fragment's order: each (row, column) piece is one fragment
    ja, jb = _row_range(corners, y0, y1)
    if jb <= ja:
        _not_cast(f0, f1, hit_tri, hit_bary, hit_dist, hit_kind)
        return
    poly = np.empty((10, 2))
    band = np.empty((10, 2))
    row_ia = np.zeros(jb - ja, np.int64)
    row_ib = np.zeros(jb - ja, np.int64)
    count = 0
    for j in range(ja, jb):
        m = _band(corners, poly, band, j)
        if m >= 3:
            ia, ib = _col_range(poly, m, gw)
            if ib > ia:
                row_ia[j - ja] = ia
                row_ib[j - ja] = ib
                count += ib - ia
    if count != f1 - f0:  # not fragment's enumeration (cannot happen): left to the walk
        _not_cast(f0, f1, hit_tri, hit_bary, hit_dist, hit_kind)
        return
    col_lo = gw
    col_hi = 0
    for r in range(jb - ja):
        if row_ib[r] > row_ia[r]:
            col_lo = min(col_lo, row_ia[r])
            col_hi = max(col_hi, row_ib[r])
    nrm = low_normals[t]
    p_a = starts[t]
    boxes = all_boxes[p_a:starts[t + 1]]
    shapes = all_shapes[p_a:starts[t + 1]]
    # blocks of rows, at most _BLOCK samples each (one row at least)
    ra = ja
    f_row = f0
    while ra < jb:
        rb = ra
        held = 0
        while rb < jb and (rb == ra or held + row_ib[rb - ja] - row_ia[rb - ja] <= _BLOCK):
            held += max(row_ib[rb - ja] - row_ia[rb - ja], 0)
            rb += 1
        _cast_block(f_row, held, ra, rb, ja, row_ia, row_ib, boxes, shapes, p_a, tri, records, low_corners[t], nrm,
                    corners, bary, texel, front, tmax, tol, skip_back, hit_tri, hit_bary, hit_dist, hit_kind, counts,
                    largest, hist_back, hist_scale)
        f_row += held
        ra = rb


@njit(cache=True, nogil=True, inline="always")
def _not_cast(f0, f1, hit_tri, hit_bary, hit_dist, hit_kind):
    """Samples f0 .. f1 − 1 left to the walk (the arrays come uninitialised: zeroing them cost 0.05 s)."""
    for f in range(f0, f1):
        hit_tri[f] = -1
        hit_kind[f] = NOT_CAST
        hit_bary[f, 0] = 0.0
        hit_bary[f, 1] = 0.0
        hit_dist[f] = 0.0


@njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _test(records, h, ray, r, tmax, tol, skip_back):
    """raycast._visit's test of high triangle h against held ray r, over the union of the walk's voxel spans:
    (hit, t, b1, b2), t and the barycentrics already divided."""
    dx, dy, dz = ray[3, r], ray[4, r], ray[5, r]
    rnx = records[h, R_NX]
    rny = records[h, R_NY]
    rnz = records[h, R_NZ]
    wx = ray[0, r] - records[h, R_V0X]
    wy = ray[1, r] - records[h, R_V0Y]
    wz = ray[2, r] - records[h, R_V0Z]
    den = rnx * dx + rny * dy + rnz * dz
    num = -(rnx * wx + rny * wy + rnz * wz)
    flip = -1.0 if den < 0.0 else 1.0
    den *= flip
    num *= flip
    if not ((den > 0.0) & (num >= -tol * den) & (num <= (tmax + tol) * den) & (num < ray[6, r] * den)):
        return False, 0.0, 0.0, 0.0
    e1x = records[h, R_E1X]
    e1y = records[h, R_E1Y]
    e1z = records[h, R_E1Z]
    e2x = records[h, R_E2X]
    e2y = records[h, R_E2Y]
    e2z = records[h, R_E2Z]
    b1 = den * (e1x * wx + e1y * wy + e1z * wz) + num * (e1x * dx + e1y * dy + e1z * dz)
    b2 = den * (e2x * wx + e2y * wy + e2z * wz) + num * (e2x * dx + e2y * dy + e2z * dz)
    eps = _BARY_EPS * den
    ok = (b1 >= -eps) & (b2 >= -eps) & (b1 + b2 <= den + eps)
    if skip_back:
        ok = ok & (rnx * dx + rny * dy + rnz * dz <= 0.0)  # −d is the low normal
    if not ok:
        return False, 0.0, 0.0, 0.0
    inv = 1.0 / den
    return True, max(num * inv, 0.0), b1 * inv, b2 * inv


@njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _nearer(best, ox, oy, oz, dx, dy, dz, rnx, rny, rnz, v0x, v0y, v0z, e1x, e1y, e1z, e2x, e2y, e2z, t_least, tmax,
            tol, skip_back):
    """_test without branches, for the loops that vectorise: whether the ray (origin, direction) meets the
    triangle nearer than its best t so far, and (t, b1, b2) of that hit, computed whatever the answer. Every value
    is computed before it is chosen: loads behind a choice kept LLVM from vectorising."""
    wx, wy, wz = ox - v0x, oy - v0y, oz - v0z
    facing = rnx * dx + rny * dy + rnz * dz
    den = abs(facing)
    num = -(rnx * wx + rny * wy + rnz * wz)
    num = num if facing >= 0.0 else -num
    b1 = den * (e1x * wx + e1y * wy + e1z * wz) + num * (e1x * dx + e1y * dy + e1z * dz)
    b2 = den * (e2x * wx + e2y * wy + e2z * wz) + num * (e2x * dx + e2y * dy + e2z * dz)
    eps = _BARY_EPS * den
    ok = ((best >= 0.0) & (not (best < t_least)) & (den > 0.0) & (num >= -tol * den)
          & (num <= (tmax + tol) * den) & (num < best * den) & (b1 >= -eps) & (b2 >= -eps)
          & (b1 + b2 <= den + eps) & ((facing <= 0.0) | (not skip_back)))  # −d is the low normal
    inv = 1.0 / den
    t_new = num * inv
    return ok, (t_new if t_new > 0.0 else 0.0), b1 * inv, b2 * inv


@njit(cache=True, nogil=True, inline="always")
def _largest(a):
    """max(a) of float32 values >= 0, in 8 running maxima: one would wait on its own last step."""
    m = np.zeros(8, np.float32)
    n8 = a.shape[0] - a.shape[0] % 8
    for i in range(0, n8, 8):
        for k in range(8):
            m[k] = max(m[k], a[i + k])
    for i in range(n8, a.shape[0]):
        m[0] = max(m[0], a[i])
    return m.max()


@njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _cast_block(f_row, held, ra, rb, ja, row_ia, row_ib, boxes, shapes, p_a, tri, records, low_pos, nrm, corners, bary,
                texel, front, tmax, tol, skip_back, hit_tri, hit_bary, hit_dist, hit_kind, counts, largest, hist_back,
                hist_scale):
    """Rows [ra, rb) of one low triangle: its fragments f_row .. f_row + held − 1.

    A sample is found by the cell its ray starts in, from its own barycentrics: a sliver piece's centroid can
    lie cells away from its texel, and float32 barycentrics a hair outside it. The few samples whose cell is
    not the one fragment enumerated them in are tested on their own against every box that holds their cell.
    The others are held in fragment's order, so a pair's row of cells is a run of samples, tested without
    branches (the Spot and sphere casts measured 2% and 4% faster than with a table from cells to samples and
    a test that returned early)."""
    if held == 0:
        return
    b_lo = 1 << 62
    b_hi = 0
    for j in range(ra, rb):
        if row_ib[j - ja] > row_ia[j - ja]:
            b_lo = min(b_lo, row_ia[j - ja])
            b_hi = max(b_hi, row_ib[j - ja])
    cell_of = np.empty((held, 2), np.int64)  # each stray's (column, row)
    strays = np.empty(held, np.int32)
    n_strays = 0
    u0, v0 = corners[0, 0], corners[0, 1]
    ua, va = corners[1, 0] - u0, corners[1, 1] - v0
    ub, vb = corners[2, 0] - u0, corners[2, 1] - v0
    # the rays as the walk sets them up (raycast._cast_samples); best t in row 6, -1 where there is no ray; the
    # best triangle (-1: none yet) and its barycentrics in rows 7 to 9. Set up from the barycentrics read flat and
    # the corners held in scalars: that loop vectorises.
    flat_b = bary.reshape(-1)  # indexed [f, 0], the runtime row length kept the loops from vectorising
    fb = np.uint64(2 * f_row)
    tx_b = texel[f_row:f_row + held]
    p0x, p0y, p0z = low_pos[0, 0], low_pos[0, 1], low_pos[0, 2]
    p1x, p1y, p1z = low_pos[1, 0], low_pos[1, 1], low_pos[1, 2]
    p2x, p2y, p2z = low_pos[2, 0], low_pos[2, 1], low_pos[2, 2]
    n0x, n0y, n0z = np.float64(nrm[0, 0]), np.float64(nrm[0, 1]), np.float64(nrm[0, 2])
    n1x, n1y, n1z = np.float64(nrm[1, 0]), np.float64(nrm[1, 1]), np.float64(nrm[1, 2])
    n2x, n2y, n2z = np.float64(nrm[2, 0]), np.float64(nrm[2, 1]), np.float64(nrm[2, 2])
    ray = np.empty((10, held + 1))
    ray[:, held] = 0.0
    ray[6, held] = -1.0  # a spare column without a ray, the padding of a narrow box's gathered tests
    span_lo = np.empty(rb - ra, np.int64)  # a box's spans in the block's rows (`_spans`)
    span_hi = np.empty(rb - ra, np.int64)
    q_at = np.empty(_SMALL_BOX + 4, np.int64)
    q_ray = np.empty((7, _SMALL_BOX + 4))
    q_ok = np.empty(_SMALL_BOX + 4, np.bool_)
    q_hit = np.empty((3, _SMALL_BOX + 4))
    for r0 in range(held):
        r = np.uint64(r0)
        b1 = np.float64(flat_b[fb + np.uint64(2) * r])
        b2 = np.float64(flat_b[fb + np.uint64(2) * r + np.uint64(1)])
        b0 = 1.0 - b1 - b2
        px = b0 * p0x + b1 * p1x + b2 * p2x
        py = b0 * p0y + b1 * p1y + b2 * p2y
        pz = b0 * p0z + b1 * p1z + b2 * p2z
        nx = b0 * n0x + b1 * n1x + b2 * n2x
        ny = b0 * n0y + b1 * n1y + b2 * n2y
        nz = b0 * n0z + b1 * n1z + b2 * n2z
        length = math.sqrt(nx * nx + ny * ny + nz * nz)
        inside = (b0 >= -_B_TOL) & (b1 >= -_B_TOL) & (b2 >= -_B_TOL)
        good = (tx_b[r] >= 0) & (length > 0.0)
        nx /= length
        ny /= length
        nz /= length
        ray[0, r] = px + front * nx
        ray[1, r] = py + front * ny
        ray[2, r] = pz + front * nz
        ray[3, r] = -nx
        ray[4, r] = -ny
        ray[5, r] = -nz
        # -2: outside the prism the pairs were made for (NOT_CAST)
        ray[6, r] = math.inf if good & inside else (-2.0 if good else -1.0)
        ray[7, r] = -1.0
        ray[8, r] = 0.0
        ray[9, r] = 0.0
    # Sample r is the fragment of its row's cell in fragment's order (row_first: the first of each row), and
    # its ray starts in that cell unless it is a sliver piece whose centroid lies elsewhere: such strays are
    # tested on their own, after the rows, against every box that holds their cell (their best is −1 until then).
    row_first = np.empty(rb - ra, np.int64)
    next_r = 0
    for j in range(ra, rb):
        row_first[j - ra] = next_r
        next_r += max(row_ib[j - ja] - row_ia[j - ja], 0)
    # Flags first, without branches, so that the loop vectorises, then the strays gathered; the cell is computed
    # here, not stored. (With the branch-free tally below: the cast 12 to 15% less CPU time, the same hits.)
    hk = hit_kind[f_row:f_row + held]
    stray = np.empty(held, np.bool_)
    for j in range(ra, rb):
        rf = row_first[j - ra]
        base = np.float64(row_ia[j - ja] - rf)
        fj = np.float64(j)
        for r0 in range(rf, rf + max(row_ib[j - ja] - row_ia[j - ja], 0)):
            r = np.uint64(r0)
            t0 = ray[6, r]
            hk[r] = NOT_CAST if t0 == -2.0 else 0
            c1 = np.float64(flat_b[fb + np.uint64(2) * r])
            c2 = np.float64(flat_b[fb + np.uint64(2) * r + np.uint64(1)])
            cu = u0 + c1 * ua + c2 * ub
            cv = v0 + c1 * va + c2 * vb
            in_cell = (math.floor(cu) == base + np.float64(r0)) & (math.floor(cv) == fj)
            live = t0 > 0.0
            stray[r] = live & (not in_cell)
            ray[6, r] = t0 if live & in_cell else -1.0
    for r in range(held):
        if stray[r]:
            strays[n_strays] = r
            c1 = np.float64(bary[f_row + r, 0])
            c2 = np.float64(bary[f_row + r, 1])
            cu = u0 + c1 * ua + c2 * ub
            cv = v0 + c1 * va + c2 * vb
            cell_of[n_strays, 0] = int(math.floor(min(max(cu, -_FAR), _FAR)))
            cell_of[n_strays, 1] = int(math.floor(min(max(cv, -_FAR), _FAR)))
            n_strays += 1
    # A ray that has hit the surface above a high triangle wholly below L's plane cannot reach it (t ≥ front −
    # top) and skips the test. (Testing those triangles last measured no faster, and changes which of two
    # triangles that share an edge wins a tie.)
    for p in range(boxes.shape[0]):
        r_lo = max(boxes[p, 2], ra)
        r_hi = min(boxes[p, 3], rb - 1)
        c_lo = max(boxes[p, 0], b_lo)
        c_hi = min(boxes[p, 1], b_hi - 1)
        if r_lo > r_hi or c_lo > c_hi:
            continue
        h = tri[p_a + p]
        t_least = front - np.float64(shapes[p, 8])  # −inf where H's top is above the plane
        rnx, rny, rnz = records[h, R_NX], records[h, R_NY], records[h, R_NZ]
        v0x, v0y, v0z = records[h, R_V0X], records[h, R_V0Y], records[h, R_V0Z]
        e1x, e1y, e1z = records[h, R_E1X], records[h, R_E1Y], records[h, R_E1Z]
        e2x, e2y, e2z = records[h, R_E2X], records[h, R_E2Y], records[h, R_E2Z]
        hf = np.float64(h)
        small = (r_hi - r_lo + 1) * (c_hi - c_lo + 1) <= _SMALL_BOX
        if small and c_hi - c_lo < _NARROW:
            # A narrow box's rows are too short for the vector loop below: its rays are gathered, tested as one
            # vector (padded with the spare column to a multiple of 4) and the hits written back. The sphere's
            # boxes are 3 or 4 cells wide: its cast 15 to 18% less CPU time (Spot's at 16 samples −9% and +2% in two
            # runs: noise), the same hits. (Gathered straight into the test, LLVM would not vectorise it.)
            n_q = 0
            for j in range(r_lo, r_hi + 1):
                first_col = row_ia[j - ja]
                shift = row_first[j - ra] - first_col
                for r0 in range(max(c_lo, first_col) + shift, min(c_hi, row_ib[j - ja] - 1) + shift + 1):
                    q_at[n_q] = r0
                    n_q += 1
            n_pad = (n_q + 3) & ~3
            q_at[n_q:n_pad] = held
            for q in range(n_pad):
                r = np.uint64(q_at[q])
                for k in range(7):
                    q_ray[k, q] = ray[k, r]
            for q in range(n_pad):
                q_ok[q], q_hit[0, q], q_hit[1, q], q_hit[2, q] = _nearer(
                    q_ray[6, q], q_ray[0, q], q_ray[1, q], q_ray[2, q], q_ray[3, q], q_ray[4, q], q_ray[5, q], rnx,
                    rny, rnz, v0x, v0y, v0z, e1x, e1y, e1z, e2x, e2y, e2z, t_least, tmax, tol, skip_back)
            for q in range(n_q):
                if q_ok[q]:
                    r = np.uint64(q_at[q])
                    ray[6, r] = q_hit[0, q]
                    ray[7, r] = hf
                    ray[8, r] = q_hit[1, q]
                    ray[9, r] = q_hit[2, q]
            continue
        if not small:  # (the test is exact: the spans only spare tests)
            _spans(shapes[p], r_lo - boxes[p, 2], r_hi - r_lo + 1, span_lo, span_hi)
        for j in range(r_lo, r_hi + 1):
            first_col = row_ia[j - ja]
            lo = max(c_lo, first_col)
            hi = min(c_hi, row_ib[j - ja] - 1)
            if not small:
                lo = max(lo, boxes[p, 0] + span_lo[j - r_lo])
                hi = min(hi, boxes[p, 0] + span_hi[j - r_lo])
            shift = row_first[j - ra] - first_col
            for r0 in range(lo + shift, hi + shift + 1):
                # a ray keeps its best unless this triangle is nearer. Each entry is read before any store and the
                # index is unsigned: numba's select for negative indices kept LLVM from vectorising (measured:
                # tests 25 to 30% faster, the same hits bit for bit)
                r = np.uint64(r0)
                best = ray[6, r]
                h_old = ray[7, r]
                c1_old = ray[8, r]
                c2_old = ray[9, r]
                ok, t_new, c1_new, c2_new = _nearer(best, ray[0, r], ray[1, r], ray[2, r], ray[3, r], ray[4, r],
                                                    ray[5, r], rnx, rny, rnz, v0x, v0y, v0z, e1x, e1y, e1z, e2x, e2y,
                                                    e2z, t_least, tmax, tol, skip_back)
                ray[6, r] = t_new if ok else best
                ray[7, r] = hf if ok else h_old
                ray[8, r] = c1_new if ok else c1_old
                ray[9, r] = c2_new if ok else c2_old
    for k in range(n_strays):
        r = strays[k]
        ray[6, r] = math.inf
        ci = cell_of[k, 0]
        cj = cell_of[k, 1]
        for p in range(boxes.shape[0]):
            if not (boxes[p, 0] <= ci and ci <= boxes[p, 1] and boxes[p, 2] <= cj and cj <= boxes[p, 3]):
                continue
            hit, t_hit, h1, h2 = _test(records, tri[p_a + p], ray, r, tmax, tol, skip_back)
            if hit:
                ray[6, r] = t_hit
                ray[7, r] = tri[p_a + p]
                ray[8, r] = h1
                ray[9, r] = h2
    # the tally, as raycast._tally counts it, while the sample is at hand (a pass of its own cost 0.11 s on 39M
    # samples); samples left to the walk are tallied after it. Counted in locals, a histogram bin by runs: each
    # count kept in the array waited on its own last store (the tally was 14% of the cast's time). The outputs,
    # counts and bins without branches, in four loops of few outputs each, then the bins' runs. (One loop for
    # all seven outputs, and the barycentrics gathered into a block of their own before the rays: the cast 5 to
    # 9% more CPU time, Spot at 16 samples and the sphere, the same hits.)
    bins = counts.shape[0] - 4
    n_cast = n_front = n_back = 0
    most = largest[0]
    hd = hit_dist[f_row:f_row + held]
    ht = hit_tri[f_row:f_row + held]
    hb = hit_bary.reshape(-1)  # flat: indexed [f, 0], the runtime row length kept the loop from vectorising
    b0 = np.uint64(2 * f_row)
    tx = texel[f_row:f_row + held]
    bin_of = np.empty(held, np.int32)
    reach = np.empty(held, np.float32)  # |d| of each counted hit, 0 for the others: its maximum after the loop
    zero = np.float32(0.0)
    for r0 in range(held):  # every entry of the block's samples is written here (kind in the cells' loop)
        r = np.uint64(r0)
        t6 = ray[6, r]
        h7 = ray[7, r]
        hit = (t6 >= 0.0) & (h7 >= 0.0)
        hd[r] = np.float32(front - t6) if t6 >= 0.0 else zero
        ht[r] = np.int32(h7) if hit else np.int32(-1)
    for r0 in range(held):
        r = np.uint64(r0)
        hit = ht[r] >= 0
        hb[b0 + np.uint64(2) * r] = np.float32(ray[8, r]) if hit else zero
        hb[b0 + np.uint64(2) * r + np.uint64(1)] = np.float32(ray[9, r]) if hit else zero
    for r0 in range(held):
        r = np.uint64(r0)
        hit = ht[r] >= 0
        kind = np.int8(1) if hit else hk[r]
        hk[r] = kind
        counted = (tx[r] >= 0) & (kind != NOT_CAST)
        n_cast += 1 if counted else 0
        ch = counted & hit
        d = hd[r]
        n_front += 1 if ch & (d > 0) else 0
        n_back += 1 if ch & (not (d > 0)) else 0
    for r0 in range(held):
        r = np.uint64(r0)
        ch = (ht[r] >= 0) & (tx[r] >= 0) & (hk[r] != NOT_CAST)
        d = hd[r]
        reach[r] = abs(d) if ch else zero
        x = (d + hist_back) * hist_scale
        k = min(np.int32(x) if x > 0 else np.int32(0), np.int32(bins - 1))
        bin_of[r] = k if ch else np.int32(-1)
    most = max(most, _largest(reach))
    run_bin = 0
    run_n = 0
    for r in range(held):
        k = bin_of[r]
        if k >= 0:
            if k != run_bin:
                counts[4 + run_bin] += run_n
                run_bin = k
                run_n = 0
            run_n += 1
    counts[4 + run_bin] += run_n
    counts[0] += n_cast
    counts[1] += n_front
    counts[2] += n_back
    largest[0] = most


def cast_footprint(pairs: Pairs, records: np.ndarray, positions: np.ndarray, triangles: np.ndarray, frags,
                   low_corners: np.ndarray, low_normals: np.ndarray, corner_uvs: np.ndarray, width: int, height: int,
                   sub: int, rows: tuple[int, int], front: float, back: float, ignore_backfaces: bool = False,
                   tally: tuple[float, float, int] | None = None):
    """cast_samples' outside-in rule, without a cage, for the fragments that `fragment(corner_uvs, width, height,
    sub, rows)` returned (all of them, in its order). Returns (triangle or -1, barycentrics, signed distance,
    kind: 0 miss, 1 hit, NOT_CAST for the samples of low triangles left to the walk).

    tally: (back, span, bins) of raycast.tally_hits; then a fifth item, what tally_hits would return over the
    samples cast here (those with texel >= 0 and a kind other than NOT_CAST), counted as they are cast."""
    positions, triangles = _high(positions, triangles)
    if records.shape != (len(triangles), 12):
        raise ValueError("records must have one row of 12 per high triangle")
    low_corners = np.ascontiguousarray(low_corners, np.float64)
    low_normals = np.ascontiguousarray(low_normals, np.float32)
    if len(pairs.starts) != len(low_corners) + 1:
        raise ValueError("pairs were made for another low mesh")
    if not max(front, back) <= pairs.reach:
        raise ValueError("pairs were made for shorter rays")
    n = len(frags.texel)
    n_low = len(low_corners)
    first = frags.starts  # fragment() gives each triangle's range; a scan of 39M samples cost 0.25 s a bake
    if first is None or len(first) != n_low + 1:
        first = np.zeros(n_low + 1, np.int64)
        np.cumsum(np.bincount(frags.triangle, minlength=n_low), out=first[1:])
        if n and not (np.diff(frags.triangle) >= 0).all():
            raise ValueError("fragments must be in fragment()'s order")
    hit_tri = np.empty(n, np.int32)
    hit_bary = np.empty((n, 2), np.float32)
    hit_dist = np.empty(n, np.float32)
    hit_kind = np.empty(n, np.int8)
    xy = texel_coordinates(np.ascontiguousarray(corner_uvs, np.float64), width, height, sub)
    key = (width, height, sub)
    if pairs.boxes_key != key:  # once per bake, not per band
        pairs.boxes = np.empty((len(pairs.tri), 4), np.int32)
        pairs.shapes = np.empty((len(pairs.tri), 9), np.float32)
        tables = min(get_num_threads(), 8)  # a vertex table each: 8 bytes per high vertex
        _boxes(pairs.starts, pairs.tri, pairs.frames, pairs.suitable, positions, triangles, low_corners, low_normals,
               xy, pairs.reach, _runs(np.diff(pairs.starts), tables), np.full((tables, len(positions)), -1, np.int32),
               np.empty((tables, len(positions)), np.int32), pairs.boxes, pairs.shapes)
        pairs.boxes_key = key
    runs = _runs(np.diff(first))
    hist_back, span, bins = tally if tally is not None else (0.0, 1.0, 1)
    counts = np.zeros((len(runs) - 1, 4 + int(bins)), np.int64)
    largest = np.zeros(len(runs) - 1, np.float32)
    _cast(pairs.starts, pairs.tri, pairs.boxes, pairs.shapes, pairs.suitable, records, low_corners, low_normals, xy,
          rows[0] * sub, rows[1] * sub, width * sub, first, runs, frags.bary, frags.texel, float(front), float(back),
          bool(ignore_backfaces), hit_tri, hit_bary, hit_dist, hit_kind, counts, largest, np.float32(hist_back),
          np.float32(bins / span))
    if tally is None:
        return hit_tri, hit_bary, hit_dist, hit_kind
    totals = counts.sum(axis=0)
    return (hit_tri, hit_bary, hit_dist, hit_kind,
            (tuple(int(c) for c in totals[:4]), float(largest.max(initial=0.0)), totals[4:]))
