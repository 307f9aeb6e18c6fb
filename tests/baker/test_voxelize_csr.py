"""The parallel voxelizer builds exactly the CSR of the plain algorithm: per triangle the voxels of its bounding box
that the SAT keeps, then per voxel its triangles in ascending order (so the raycast sees the same lists)."""
from __future__ import annotations

import numpy as np
import pytest
from numba import njit

import baker.voxelize as V


def reference_grid(positions, triangles, resolution=None):
    """The grid the serial algorithm builds, in plain Python over the same overlap and cell-range functions."""
    corners = positions[triangles]
    lo = corners.min(axis=(0, 1))
    hi = corners.max(axis=(0, 1))
    origin, cell, dims = V.grid_shape(lo, hi, resolution or V.resolution_for(len(triangles)))
    h = 0.5 * cell * (1.0 + V._GROW)
    pairs = []
    for t, tri in enumerate(corners):
        ranges = [V._cell_range(tri[:, k].min(), tri[:, k].max(), origin[k], cell, dims[k]) for k in range(3)]
        flags = V._inside_flags(tri, origin, cell, h, *ranges[0], *ranges[1], *ranges[2])
        for x in range(ranges[0][0], ranges[0][1] + 1):
            for y in range(ranges[1][0], ranges[1][1] + 1):
                for z in range(ranges[2][0], ranges[2][1] + 1):
                    c = origin + (np.array([x, y, z]) + 0.5) * cell
                    if V._touches(tri, c[0], c[1], c[2], h, *flags):
                        pairs.append(((x * dims[1] + y) * dims[2] + z, t))
    pairs = np.array(pairs, np.int64).reshape(-1, 2)
    order = np.argsort(pairs[:, 0], kind="stable")  # pairs were made in triangle order
    voxels = int(np.prod(dims))
    offsets = np.zeros(voxels + 1, np.int32)
    np.cumsum(np.bincount(pairs[:, 0], minlength=voxels), out=offsets[1:])
    return origin, cell, dims, offsets, pairs[order, 1].astype(np.int32)


def assert_grid_equal(grid, ref):
    origin, cell, dims, offsets, tri_index = ref
    assert grid.origin.tobytes() == origin.tobytes() and grid.cell == cell and list(grid.dims) == list(dims)
    assert grid.offsets.dtype == np.int32 and grid.tri_index.dtype == np.int32
    assert np.array_equal(grid.offsets, offsets)
    assert np.array_equal(grid.tri_index, tri_index)


def soup(rng, n, spread, size):
    centres = rng.uniform(-spread, spread, (n, 1, 3))
    return (centres + rng.normal(0, size, (n, 3, 3))).reshape(-1, 3), np.arange(3 * n).reshape(-1, 3)


@pytest.mark.parametrize("seed", range(4))
def test_csr_matches_the_serial_algorithm(seed):
    rng = np.random.default_rng(seed)
    # small triangles, triangles that touch many voxels (more than the first pass keeps), both at once
    for size, resolution in ((0.05, None), (2.0, 12), (0.3, 40)):
        positions, triangles = soup(rng, 400, 5.0, size)
        if seed % 2:  # and a few large ones among them
            big, big_triangles = soup(rng, 5, 5.0, 4.0)
            triangles = np.concatenate([triangles, big_triangles + len(positions)])
            positions = np.concatenate([positions, big])
        grid = V.voxelize(positions, triangles, resolution)
        assert_grid_equal(grid, reference_grid(positions, triangles, resolution))


def test_boundaries_degenerates_and_shared_vertices():
    rng = np.random.default_rng(9)
    positions = rng.integers(0, 9, (300, 3)) / 2.0  # vertices on voxel boundaries and centres
    triangles = rng.integers(0, 300, (900, 3))
    triangles[::10, 1] = triangles[::10, 0]  # repeated corners
    grid = V.voxelize(positions, triangles, 8)
    ref = reference_grid(positions, triangles, 8)
    assert_grid_equal(grid, ref)
    counts = np.bincount(ref[4], minlength=len(triangles))
    assert counts.max() > V._KEEP  # the listing pass for triangles with more voxels ran


def test_the_result_does_not_depend_on_the_number_of_ranges():
    rng = np.random.default_rng(3)
    positions, triangles = soup(rng, 2000, 3.0, 0.4)
    grid = V.voxelize(positions, triangles, 30)
    corners = positions[triangles]
    counts = np.empty(len(triangles), np.int32)
    kept = np.empty((len(triangles), V._KEEP), np.int32)
    V._touch_kept(corners, grid.origin, grid.cell, grid.dims, counts, kept)
    more = np.flatnonzero(counts > V._KEEP)
    more_at = np.zeros(len(more) + 1, np.int64)
    np.cumsum(counts[more], out=more_at[1:])
    more_voxels = np.empty(more_at[-1], np.int32)
    V._touch_listed(corners, grid.origin, grid.cell, grid.dims, more, more_at, more_voxels)
    assert len(more) > 0
    for parts in (1, 2, 3, 7, 64):
        offsets, tri_index = V._csr_by_voxel(counts, kept, more_at, more_voxels, int(np.prod(grid.dims)), parts)
        assert np.array_equal(offsets, grid.offsets) and np.array_equal(tri_index, grid.tri_index), parts


def test_gathered_corners_and_bounds_are_numpys():
    """The kernel's gather and bounds against numpy's indexing path (negative indices take that path)."""
    rng = np.random.default_rng(4)
    positions, triangles = soup(rng, 500, 2.0, 0.2)
    a = V.voxelize(positions, triangles)
    b = V.voxelize(positions, triangles - len(positions))
    for name in ("origin", "dims", "offsets", "tri_index", "records"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
    with pytest.raises(IndexError):
        V.voxelize(positions, triangles + len(positions))
    lo_part = np.empty((3, 3))
    hi_part = np.empty((3, 3))
    corners = np.empty((len(triangles), 3, 3))
    positions[7, 1] = np.nan
    V._gather(positions, triangles.astype(np.int32), corners, lo_part, hi_part)
    assert np.array_equal(corners, positions[triangles], equal_nan=True)
    lo, hi = lo_part.min(axis=0), hi_part.max(axis=0)
    want_lo, want_hi = corners.min(axis=(0, 1)), corners.max(axis=(0, 1))
    assert np.array_equal(lo, want_lo, equal_nan=True) and np.isnan(lo[1]) and np.isnan(hi[1])
    assert np.array_equal(hi, want_hi, equal_nan=True)


@njit
def _array_min_max(a, b, c):
    x = np.array([a, b, c])
    return x.min(), x.max(), V._min3(a, b, c), V._max3(a, b, c)


def test_min3_max3_are_numbas_array_min_max():
    nan = np.nan
    for a, b, c in [(1.0, 2.0, 3.0), (3.0, 2.0, 1.0), (0.0, -0.0, 1.0), (-0.0, 0.0, -1.0), (1.0, 1.0, 1.0),
                    (nan, 1.0, 2.0), (1.0, nan, 0.0), (2.0, 1.0, nan), (-np.inf, np.inf, 0.0), (0.0, 0.0, -0.0)]:
        mn, mx, mn3, mx3 = _array_min_max(a, b, c)
        assert np.float64(mn).tobytes() == np.float64(mn3).tobytes() or (np.isnan(mn) and np.isnan(mn3))
        assert np.float64(mx).tobytes() == np.float64(mx3).tobytes() or (np.isnan(mx) and np.isnan(mx3))
