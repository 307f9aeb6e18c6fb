"""Stage 2: a conservative uniform voxel grid over the high-poly mesh, stored as CSR arrays.

Every voxel that a triangle so much as touches lists it: each voxel of the triangle's bounding box is kept when
the triangle/box separating-axis test (Akenine-Möller) finds no separating axis, with the box grown by a hair.
The seed sliced triangles along voxel boundaries instead; the SAT over the bounding box lists the same voxels,
is exact by construction, and is simple to check against brute force.

Resolution rule: voxels along the longest axis n = 0.85·sqrt(T), clamped to [8, 1024], which gives the seed's
150 for 31k triangles and keeps about three triangles per occupied voxel on surface meshes. The total voxel count
is then capped at MAX_VOXELS (the dense offsets array must fit the memory budget).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit, prange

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
    corners = positions[triangles]
    lo = corners.min(axis=(0, 1))
    hi = corners.max(axis=(0, 1))
    origin, cell, dims = grid_shape(lo, hi, resolution or resolution_for(len(triangles)))
    counts = np.zeros(len(triangles), np.int64)
    _touched_voxels(corners, origin, cell, dims, counts, np.empty(0, np.int64), False)
    starts = np.zeros(len(triangles) + 1, np.int64)
    np.cumsum(counts, out=starts[1:])
    if starts[-1] >= 2**31:
        raise ValueError("too many voxel records; lower the grid resolution")
    voxel_of = np.empty(starts[-1], np.int64)
    _touched_voxels(corners, origin, cell, dims, starts, voxel_of, True)
    offsets, tri_index = _csr_by_voxel(voxel_of, starts, int(np.prod(dims)))
    return Grid(origin, float(cell), dims, offsets, tri_index, build_records(corners))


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


@njit(cache=True, nogil=True, parallel=True)
def _touched_voxels(corners, origin, cell, dims, starts, voxel_of, write):
    """Per triangle, the voxels of its bounding box that it touches. Pass one (write False) counts them into
    starts[t]; pass two writes them into voxel_of from starts[t], each triangle into its own range."""
    h = 0.5 * cell * (1.0 + _GROW)
    for t in prange(corners.shape[0]):
        tri = corners[t]
        x0, x1 = _cell_range(tri[:, 0].min(), tri[:, 0].max(), origin[0], cell, dims[0])
        y0, y1 = _cell_range(tri[:, 1].min(), tri[:, 1].max(), origin[1], cell, dims[1])
        z0, z1 = _cell_range(tri[:, 2].min(), tri[:, 2].max(), origin[2], cell, dims[2])
        k = starts[t] if write else 0
        for x in range(x0, x1 + 1):
            cx = origin[0] + (x + 0.5) * cell
            for y in range(y0, y1 + 1):
                cy = origin[1] + (y + 0.5) * cell
                for z in range(z0, z1 + 1):
                    if _tri_box_overlap(tri, cx, cy, origin[2] + (z + 0.5) * cell, h):
                        if write:
                            voxel_of[k] = (x * dims[1] + y) * dims[2] + z
                        k += 1
        if not write:
            starts[t] = k


@njit(cache=True, nogil=True)
def _csr_by_voxel(voxel_of, starts, voxels):
    """Counting sort of (voxel, triangle) pairs by voxel; triangles stay in ascending order within a voxel."""
    offsets = np.zeros(voxels + 1, np.int32)  # int32 halves the largest array; records stay < 2**31
    for v in voxel_of:
        offsets[v + 1] += 1
    for v in range(voxels):
        offsets[v + 1] += offsets[v]
    fill = offsets[:-1].copy()
    tri_index = np.empty(len(voxel_of), np.int32)
    for t in range(len(starts) - 1):
        for k in range(starts[t], starts[t + 1]):
            v = voxel_of[k]
            tri_index[fill[v]] = t
            fill[v] += 1
    return offsets, tri_index
