"""Stage 2: a conservative uniform voxel grid over the high-poly mesh, stored as CSR arrays.

Every voxel that a triangle so much as touches lists it: each voxel of the triangle's bounding box is kept when
the triangle/box separating-axis test (Akenine-Möller) finds no separating axis, with the box grown by a hair.
The seed sliced triangles along voxel boundaries instead; the SAT over the bounding box lists the same voxels,
is exact by construction, and is simple to check against brute force. A triangle that lies inside one voxel's
slab on some axis skips the axes that cannot separate it there (`_touches`): the same decisions, fewer tests.

Resolution rule: voxels along the longest axis n = 0.85·sqrt(T), clamped to [8, 1024], which gives the seed's
150 for 31k triangles and keeps about three triangles per occupied voxel on surface meshes. The total voxel count
is then capped at MAX_VOXELS (the dense offsets array must fit the memory budget).

Built in parallel, with the same result for any number of threads: the corners are gathered per range of
triangles; one SAT pass per triangle (each writes only its own row) counts its voxels and keeps the first
_KEEP of them, and the few triangles with more are listed again into their own slices; the counting sort by
voxel then runs per range of voxels, each range counted, turned into starts and filled by one iteration that
reads every (triangle, voxel) pair in triangle order, so each voxel lists its triangles in ascending order.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import get_num_threads, njit, prange

from .raycast import build_records

MAX_VOXELS = 1 << 24
_GROW = 1e-6  # relative box growth: touching counts, despite rounding


@dataclass
class Grid:
    origin: np.ndarray  # (3,) float64, corner of voxel (0, 0, 0)
    cell: float  # voxel edge length
    dims: np.ndarray  # (3,) int64
    offsets: np.ndarray  # (X*Y*Z + 1,) int32: voxel v lists tri_index[offsets[v]:offsets[v+1]]
    tri_index: np.ndarray  # (M,) int32
    records: np.ndarray  # (T, 12) float64: the seed's precomputed triangle records (see raycast_records)

    def stats(self) -> dict:
        counts = np.diff(self.offsets)
        occupied = int(np.count_nonzero(counts))
        voxels = int(np.prod(self.dims))
        return {
            "dims": [int(d) for d in self.dims],
            "cell": self.cell,
            "records": int(len(self.tri_index)),
            "avg_tris_per_voxel": len(self.tri_index) / max(voxels, 1),
            "avg_tris_per_occupied": len(self.tri_index) / max(occupied, 1),
            "occupied_voxels": occupied,
            "max_tris_per_voxel": int(counts.max()) if len(counts) else 0,
        }


def resolution_for(triangles: int) -> int:
    """Voxels along the longest axis for a mesh of this many triangles."""
    return int(min(1024, max(8, round(0.85 * math.sqrt(max(triangles, 1))))))


def grid_shape(lo: np.ndarray, hi: np.ndarray, resolution: int) -> tuple[np.ndarray, float, np.ndarray]:
    """Origin, cubic cell size and dims covering [lo, hi] with `resolution` voxels on the longest axis."""
    extent = np.maximum(hi - lo, 0.0)
    longest = float(extent.max())
    if not longest > 0:
        longest = 1.0
    cell = longest / resolution
    dims = np.maximum(np.ceil(extent / cell - 1e-9).astype(np.int64), 1)
    total = float(np.prod(dims.astype(np.float64)))
    if total > MAX_VOXELS:
        cell *= (total / MAX_VOXELS) ** (1.0 / 3.0) * 1.0001
        dims = np.maximum(np.ceil(extent / cell - 1e-9).astype(np.int64), 1)
    # Centre the grid on the mesh: the ceil's leftover goes half to each side.
    pad = (dims * cell - extent) / 2.0
    origin = lo - pad
    return origin, cell, dims


def voxelize(positions: np.ndarray, triangles: np.ndarray, resolution: int | None = None) -> Grid:
    """Build the conservative grid of a triangle mesh. `resolution` overrides the rule above."""
    positions = np.ascontiguousarray(positions, dtype=np.float64)
    triangles = np.ascontiguousarray(triangles, dtype=np.int32)
    if positions.ndim != 2 or positions.shape[1] != 3:
        raise ValueError("positions must be (V, 3)")
    if triangles.ndim != 2 or triangles.shape[1] != 3:
        raise ValueError("triangles must be (T, 3)")
    if len(triangles) == 0:
        raise ValueError("cannot voxelize a mesh without triangles")
    T = len(triangles)
    parts = _parts(T)
    if int(triangles.min()) >= 0 and int(triangles.max()) < len(positions):
        corners = np.empty((T, 3, 3))
        lo_part = np.empty((parts, 3))
        hi_part = np.empty((parts, 3))
        _gather(positions, triangles, corners, lo_part, hi_part)
        lo = lo_part.min(axis=0)  # numpy's min and max: NaN wins, as it does over the corners
        hi = hi_part.max(axis=0)
    else:  # numpy's indexing: negative indices count from the end, others raise IndexError
        corners = positions[triangles]
        lo = corners.min(axis=(0, 1))
        hi = corners.max(axis=(0, 1))
    origin, cell, dims = grid_shape(lo, hi, resolution or resolution_for(T))
    # One SAT pass keeps each triangle's first _KEEP voxels; the few triangles that touch more are listed again.
    counts = np.empty(T, np.int32)  # int32: grid_shape keeps the grid near MAX_VOXELS = 2**24 voxels
    kept = np.empty((T, _KEEP), np.int32)
    _touch_kept(corners, origin, cell, dims, counts, kept)
    if int(counts.sum(dtype=np.int64)) >= 2**31:
        raise ValueError("too many voxel records; lower the grid resolution")
    more = np.flatnonzero(counts > _KEEP)
    more_at = np.zeros(len(more) + 1, np.int64)
    np.cumsum(counts[more], out=more_at[1:], dtype=np.int64)
    more_voxels = np.empty(more_at[-1], np.int32)
    if len(more):
        _touch_listed(corners, origin, cell, dims, more, more_at, more_voxels)
    offsets, tri_index = _csr_by_voxel(counts, kept, more_at, more_voxels, int(np.prod(dims)), _parts(T, 16))
    return Grid(origin, float(cell), dims, offsets, tri_index, build_records(corners))


_KEEP = 8  # voxels per triangle that the first pass keeps (the 1.3M-triangle sphere's touch at most 7)


def _parts(n: int, most: int = 64) -> int:
    """How many ranges a parallel kernel splits its work into: one per thread (results do not depend on it)."""
    return max(1, min(get_num_threads(), most, n))


@njit(cache=True, nogil=True, parallel=True)
def _gather(positions, triangles, corners, lo_part, hi_part):
    """corners[t, c] = positions[triangles[t, c]] (indices checked by the caller), and per range of triangles
    the smallest and largest coordinates, NaN where one is NaN."""
    T = triangles.shape[0]
    parts = lo_part.shape[0]
    for p in prange(parts):
        lo0 = lo1 = lo2 = np.inf
        hi0 = hi1 = hi2 = -np.inf
        for t in range(p * T // parts, (p + 1) * T // parts):
            for c in range(3):
                i = triangles[t, c]
                x = positions[i, 0]
                y = positions[i, 1]
                z = positions[i, 2]
                corners[t, c, 0] = x
                corners[t, c, 1] = y
                corners[t, c, 2] = z
                # "x < lo or x != x": a NaN replaces the bound and then stays, as in numpy's reduction
                if x < lo0 or x != x:
                    lo0 = x
                if x > hi0 or x != x:
                    hi0 = x
                if y < lo1 or y != y:
                    lo1 = y
                if y > hi1 or y != y:
                    hi1 = y
                if z < lo2 or z != z:
                    lo2 = z
                if z > hi2 or z != z:
                    hi2 = z
        lo_part[p, 0] = lo0
        lo_part[p, 1] = lo1
        lo_part[p, 2] = lo2
        hi_part[p, 0] = hi0
        hi_part[p, 1] = hi1
        hi_part[p, 2] = hi2


@njit(cache=True, inline="always")
def _axis_separates(ax, ay, az, v0, v1, v2, hx, hy, hz):
    """True when the axis a separates the triangle (v0, v1, v2, centred on the box) from the box."""
    p0 = ax * v0[0] + ay * v0[1] + az * v0[2]
    p1 = ax * v1[0] + ay * v1[1] + az * v1[2]
    p2 = ax * v2[0] + ay * v2[1] + az * v2[2]
    r = hx * abs(ax) + hy * abs(ay) + hz * abs(az)
    mn = min(p0, p1, p2)
    mx = max(p0, p1, p2)
    return mn > r or mx < -r


@njit(cache=True)
def _tri_box_overlap(tri, cx, cy, cz, h):
    """Separating-axis test of a triangle against the cube of half-size h centred at c. NaN never separates."""
    v0 = (tri[0, 0] - cx, tri[0, 1] - cy, tri[0, 2] - cz)
    v1 = (tri[1, 0] - cx, tri[1, 1] - cy, tri[1, 2] - cz)
    v2 = (tri[2, 0] - cx, tri[2, 1] - cy, tri[2, 2] - cz)
    e0 = (v1[0] - v0[0], v1[1] - v0[1], v1[2] - v0[2])
    e1 = (v2[0] - v1[0], v2[1] - v1[1], v2[2] - v1[2])
    e2 = (v0[0] - v2[0], v0[1] - v2[1], v0[2] - v2[2])
    # Box face normals.
    for k in range(3):
        mn = min(v0[k], v1[k], v2[k])
        mx = max(v0[k], v1[k], v2[k])
        if mn > h or mx < -h:
            return False
    # The nine edge cross axes: cross(unit axis, edge).
    for e in (e0, e1, e2):
        if _axis_separates(0.0, -e[2], e[1], v0, v1, v2, h, h, h):
            return False
        if _axis_separates(e[2], 0.0, -e[0], v0, v1, v2, h, h, h):
            return False
        if _axis_separates(-e[1], e[0], 0.0, v0, v1, v2, h, h, h):
            return False
    # The triangle's plane.
    nx = e0[1] * e1[2] - e0[2] * e1[1]
    ny = e0[2] * e1[0] - e0[0] * e1[2]
    nz = e0[0] * e1[1] - e0[1] * e1[0]
    d = nx * v0[0] + ny * v0[1] + nz * v0[2]
    r = h * (abs(nx) + abs(ny) + abs(nz))
    if d > r or d < -r:
        return False
    return True


@njit(cache=True, inline="always")
def _cell_range(lo, hi, origin, cell, dim):
    # Grown like the box, so a triangle lying on a voxel boundary lists the voxels on both sides.
    a = int(math.floor((lo - origin) / cell - _GROW))
    b = int(math.floor((hi - origin) / cell + _GROW))
    return max(a, 0), min(b, dim - 1)


@njit(cache=True, nogil=True, inline="always")
def _min3(a, b, c):
    """numba's array min of [a, b, c], written out (it iterates with np.nditer): the first NaN, else the first
    of the smallest."""
    if a != a:
        return a
    m = a
    if b != b:
        return b
    if b < m:
        m = b
    if c != c:
        return c
    if c < m:
        m = c
    return m


@njit(cache=True, nogil=True, inline="always")
def _max3(a, b, c):
    """numba's array max of [a, b, c], written out: the first NaN, else the first of the largest."""
    if a != a:
        return a
    m = a
    if b != b:
        return b
    if b > m:
        m = b
    if c != c:
        return c
    if c > m:
        m = c
    return m


@njit(cache=True, nogil=True, inline="always")
def _box_range(tri, origin, cell, dims):
    """The voxel ranges of a triangle's bounding box, as tri[:, k].min() / .max() give them to _cell_range."""
    x0, x1 = _cell_range(_min3(tri[0, 0], tri[1, 0], tri[2, 0]), _max3(tri[0, 0], tri[1, 0], tri[2, 0]),
                         origin[0], cell, dims[0])
    y0, y1 = _cell_range(_min3(tri[0, 1], tri[1, 1], tri[2, 1]), _max3(tri[0, 1], tri[1, 1], tri[2, 1]),
                         origin[1], cell, dims[1])
    z0, z1 = _cell_range(_min3(tri[0, 2], tri[1, 2], tri[2, 2]), _max3(tri[0, 2], tri[1, 2], tri[2, 2]),
                         origin[2], cell, dims[2])
    return x0, x1, y0, y1, z0, z1


@njit(cache=True, inline="always")
def _inside_slab(tri, k, c, h):
    """1 when all three corners lie within c ± h on axis k (the box's face axis k then separates nothing), else 0."""
    a = tri[0, k] - c
    b = tri[1, k] - c
    d = tri[2, k] - c
    return 1 if min(a, b, d) >= -h and max(a, b, d) <= h else 0


@njit(cache=True, inline="always")
def _inside_flags(tri, origin, cell, h, x0, x1, y0, y1, z0, z1):
    """Per axis, 1 when the triangle's bounding box spans one voxel there and the triangle lies inside that voxel's
    slab (the same for every voxel of the box); 0 otherwise, and always 0 on an axis the box spans more of."""
    fx = _inside_slab(tri, 0, origin[0] + (x0 + 0.5) * cell, h) if x0 == x1 else 0
    fy = _inside_slab(tri, 1, origin[1] + (y0 + 0.5) * cell, h) if y0 == y1 else 0
    fz = _inside_slab(tri, 2, origin[2] + (z0 + 0.5) * cell, h) if z0 == z1 else 0
    return fx, fy, fz


@njit(cache=True, inline="always")
def _touches(tri, cx, cy, cz, h, fx, fy, fz):
    """_tri_box_overlap, leaving out the axes that cannot separate (fx, fy, fz from _inside_flags).

    A triangle inside the box's slab on axis k meets the box exactly when its projection along k meets the box's:
    the face axes of the other two and the three edge axes cross(axis k, edge) decide, a subset of the 13 with the
    same arithmetic. Inside two slabs, the third face axis alone decides; inside all three, it touches. On the
    1.3M-triangle sphere, 57% of the triangles' boxes are one or two voxels and 35% are 2 × 2 × 1.
    """
    inside = fx + fy + fz
    if inside == 0:
        return _tri_box_overlap(tri, cx, cy, cz, h)
    if inside == 3:
        return True
    v0 = (tri[0, 0] - cx, tri[0, 1] - cy, tri[0, 2] - cz)
    v1 = (tri[1, 0] - cx, tri[1, 1] - cy, tri[1, 2] - cz)
    v2 = (tri[2, 0] - cx, tri[2, 1] - cy, tri[2, 2] - cz)
    for k, f in ((0, fx), (1, fy), (2, fz)):
        if f == 0:
            if min(v0[k], v1[k], v2[k]) > h or max(v0[k], v1[k], v2[k]) < -h:
                return False
    if inside == 2:
        return True
    e0 = (v1[0] - v0[0], v1[1] - v0[1], v1[2] - v0[2])
    e1 = (v2[0] - v1[0], v2[1] - v1[1], v2[2] - v1[2])
    e2 = (v0[0] - v2[0], v0[1] - v2[1], v0[2] - v2[2])
    for e in (e0, e1, e2):
        if fx == 1:
            if _axis_separates(0.0, -e[2], e[1], v0, v1, v2, h, h, h):
                return False
        elif fy == 1:
            if _axis_separates(e[2], 0.0, -e[0], v0, v1, v2, h, h, h):
                return False
        elif _axis_separates(-e[1], e[0], 0.0, v0, v1, v2, h, h, h):
            return False
    return True


@njit(cache=True, nogil=True, parallel=True)
def _touch_kept(corners, origin, cell, dims, counts, kept):
    """Per triangle, the voxels of its bounding box that it touches, in ascending order: how many into counts[t],
    the first kept.shape[1] of them into kept[t]. Each triangle writes only its own row."""
    h = 0.5 * cell * (1.0 + _GROW)
    most = kept.shape[1]
    for t in prange(corners.shape[0]):
        tri = corners[t]
        x0, x1, y0, y1, z0, z1 = _box_range(tri, origin, cell, dims)
        fx, fy, fz = _inside_flags(tri, origin, cell, h, x0, x1, y0, y1, z0, z1)
        k = 0
        for x in range(x0, x1 + 1):
            cx = origin[0] + (x + 0.5) * cell
            for y in range(y0, y1 + 1):
                cy = origin[1] + (y + 0.5) * cell
                for z in range(z0, z1 + 1):
                    if _touches(tri, cx, cy, origin[2] + (z + 0.5) * cell, h, fx, fy, fz):
                        if k < most:
                            kept[t, k] = (x * dims[1] + y) * dims[2] + z
                        k += 1
        counts[t] = k


@njit(cache=True, nogil=True, parallel=True)
def _touch_listed(corners, origin, cell, dims, listed, at, voxels):
    """_touch_kept's voxels of the triangles `listed`, all of them: those of listed[i] into voxels[at[i]:]."""
    h = 0.5 * cell * (1.0 + _GROW)
    for i in prange(len(listed)):
        tri = corners[listed[i]]
        x0, x1, y0, y1, z0, z1 = _box_range(tri, origin, cell, dims)
        fx, fy, fz = _inside_flags(tri, origin, cell, h, x0, x1, y0, y1, z0, z1)
        k = at[i]
        for x in range(x0, x1 + 1):
            cx = origin[0] + (x + 0.5) * cell
            for y in range(y0, y1 + 1):
                cy = origin[1] + (y + 0.5) * cell
                for z in range(z0, z1 + 1):
                    if _touches(tri, cx, cy, origin[2] + (z + 0.5) * cell, h, fx, fy, fz):
                        voxels[k] = (x * dims[1] + y) * dims[2] + z
                        k += 1


def _csr_by_voxel(counts, kept, more_at, more_voxels, voxels, parts):
    """Counting sort of the (voxel, triangle) pairs by voxel; triangles stay in ascending order within a voxel.

    Deterministic in parallel: range p of the voxels is counted, summed and filled by iteration p alone, which reads
    every pair in triangle order and keeps those of its own voxels; no two iterations write the same element.
    """
    offsets = np.zeros(voxels + 1, np.int32)  # int32 halves the largest array; records stay < 2**31
    sums = np.zeros(parts, np.int64)
    _count_by_voxel(counts, kept, more_at, more_voxels, offsets, sums)
    starts = np.zeros(parts, np.int64)
    np.cumsum(sums[:-1], out=starts[1:])
    _starts_by_voxel(offsets, starts)
    tri_index = np.empty(int(sums.sum()), np.int32)
    _fill_by_voxel(counts, kept, more_at, more_voxels, offsets, tri_index, parts)
    return offsets, tri_index


@njit(cache=True, nogil=True, parallel=True)
def _count_by_voxel(counts, kept, more_at, more_voxels, offsets, sums):
    """offsets[v + 1] (zero on entry) = how many triangles list voxel v; sums[p]: their total over voxel range p."""
    parts = len(sums)
    voxels = len(offsets) - 1
    most = kept.shape[1]
    for p in prange(parts):
        v0 = p * voxels // parts
        v1 = (p + 1) * voxels // parts
        s = 0
        more_i = 0
        for t in range(len(counts)):
            n = counts[t]
            if n <= most:
                for j in range(n):
                    v = kept[t, j]
                    if v >= v0 and v < v1:
                        offsets[v + 1] += 1
                        s += 1
            else:
                at = more_at[more_i]
                more_i += 1
                for j in range(n):
                    v = more_voxels[at + j]
                    if v >= v0 and v < v1:
                        offsets[v + 1] += 1
                        s += 1
        sums[p] = s


@njit(cache=True, nogil=True, parallel=True)
def _starts_by_voxel(offsets, starts):
    """Counts to starts, range by range: offsets[v + 1] becomes the position of voxel v's first triangle."""
    parts = len(starts)
    voxels = len(offsets) - 1
    for p in prange(parts):
        run = starts[p]
        for i in range(p * voxels // parts + 1, (p + 1) * voxels // parts + 1):
            c = offsets[i]
            offsets[i] = run
            run += c


@njit(cache=True, nogil=True, parallel=True)
def _fill_by_voxel(counts, kept, more_at, more_voxels, offsets, tri_index, parts):
    """Each triangle into its voxels' lists, in triangle order; offsets[v + 1] moves from voxel v's start to its
    end, which is voxel v + 1's start, so that offsets ends as the CSR offsets."""
    voxels = len(offsets) - 1
    most = kept.shape[1]
    for p in prange(parts):
        v0 = p * voxels // parts
        v1 = (p + 1) * voxels // parts
        more_i = 0
        for t in range(len(counts)):
            n = counts[t]
            if n <= most:
                for j in range(n):
                    v = kept[t, j]
                    if v >= v0 and v < v1:
                        tri_index[offsets[v + 1]] = t
                        offsets[v + 1] += 1
            else:
                at = more_at[more_i]
                more_i += 1
                for j in range(n):
                    v = more_voxels[at + j]
                    if v >= v0 and v < v1:
                        tri_index[offsets[v + 1]] = t
                        offsets[v + 1] += 1
