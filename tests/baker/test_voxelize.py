"""The voxelizer never misses a voxel that a triangle touches (checked against an exact SAT in Fractions)."""
import numpy as np
import pytest

from baker.voxelize import resolution_for, voxelize
from tests.reference.brute import triangle_touches_box

ANCHORS = np.array([[[0, 0, 0], [0.5, 0, 0], [0, 0.5, 0]], [[8, 8, 8], [7.5, 8, 8], [8, 7.5, 8]]], float)


def _grid_of(tris):
    """Voxelize with anchors that pin the grid to [0, 8]³ with unit cells, so exact boundaries are known."""
    corners = np.concatenate([ANCHORS, tris])
    grid = voxelize(corners.reshape(-1, 3), np.arange(len(corners) * 3).reshape(-1, 3), resolution=8)
    assert np.allclose(grid.origin, 0) and grid.cell == 1.0 and list(grid.dims) == [8, 8, 8]
    return corners, grid


def _listed(grid, t):
    voxels = set()
    for v in range(int(np.prod(grid.dims))):
        if t in grid.tri_index[grid.offsets[v]:grid.offsets[v + 1]]:
            voxels.add((v // 64, (v // 8) % 8, v % 8))
    return voxels


def _check_conservative(corners, grid, first=2):
    checked = 0
    for t in range(first, len(corners)):
        listed = _listed(grid, t)
        lo = np.clip(np.floor(corners[t].min(0)).astype(int) - 1, 0, 7)
        hi = np.clip(np.floor(corners[t].max(0)).astype(int) + 1, 0, 7)
        for x in range(lo[0], hi[0] + 1):
            for y in range(lo[1], hi[1] + 1):
                for z in range(lo[2], hi[2] + 1):
                    if triangle_touches_box(corners[t], (x, y, z), (x + 1, y + 1, z + 1)):
                        checked += 1
                        assert (x, y, z) in listed, f"triangle {t} touches voxel {(x, y, z)} but is not listed"
    return checked


def test_random_triangles_are_listed_in_every_voxel_they_touch():
    rng = np.random.default_rng(1)
    centres = rng.uniform(1, 7, (150, 1, 3))
    tris = centres + rng.normal(0, 0.8, (150, 3, 3))
    corners, grid = _grid_of(np.clip(tris, 0, 8))
    assert _check_conservative(corners, grid) > 500


def test_edge_on_axis_aligned_and_degenerate_triangles():
    rng = np.random.default_rng(2)
    tris = []
    for _ in range(60):  # axis-aligned, vertices on half-integers: faces and edges lie exactly on voxel boundaries
        t = rng.integers(2, 14, (3, 3)) / 2.0
        t[:, rng.integers(3)] = rng.integers(1, 8)
        tris.append(t)
    for _ in range(30):  # degenerate: collinear points and single points on boundaries
        a, b = rng.integers(1, 8, 3).astype(float), rng.integers(1, 8, 3).astype(float)
        tris.append(np.array([a, (a + b) / 2, b]))
        tris.append(np.array([a, a, a]))
    corners, grid = _grid_of(np.array(tris))
    assert _check_conservative(corners, grid) > 200


def test_no_voxel_lists_a_triangle_far_from_it():
    """Conservative, not sloppy: a listed voxel is within a hair of the triangle."""
    rng = np.random.default_rng(3)
    tris = rng.uniform(1, 7, (40, 1, 3)) + rng.normal(0, 0.5, (40, 3, 3))
    corners, grid = _grid_of(np.clip(tris, 0, 8))
    for t in range(2, len(corners)):
        for x, y, z in _listed(grid, t):
            grown = 1e-4
            assert triangle_touches_box(corners[t], (x - grown, y - grown, z - grown),
                                        (x + 1 + grown, y + 1 + grown, z + 1 + grown))


def test_resolution_rule_gives_the_seeds_150_for_31k_triangles():
    assert resolution_for(31280) == 150
    assert resolution_for(1) == 8 and resolution_for(10**9) == 1024


def test_statistics_count_records():
    corners, grid = _grid_of(np.array([[[1.5, 1.5, 1.5], [2.5, 1.5, 1.5], [1.5, 2.5, 1.5]]]))
    stats = grid.stats()
    assert stats["records"] == len(grid.tri_index)
    assert stats["max_tris_per_voxel"] >= 1


def test_rejects_bad_shapes():
    with pytest.raises(ValueError):
        voxelize(np.zeros((3, 2)), np.zeros((1, 3), np.int32))
    with pytest.raises(ValueError):
        voxelize(np.zeros((3, 3)), np.zeros((0, 3), np.int32))


def _overlaps(tri, h=0.5 * (1.0 + 1e-6)):
    """Per voxel of the unit grid in the triangle's box: (the 13-axis SAT, the voxelizer's shortened test)."""
    from baker.voxelize import _cell_range, _inside_flags, _touches, _tri_box_overlap

    origin = np.zeros(3)
    ranges = [_cell_range(tri[:, k].min(), tri[:, k].max(), 0.0, 1.0, 8) for k in range(3)]
    flags = _inside_flags(tri, origin, 1.0, h, *ranges[0], *ranges[1], *ranges[2])
    for x in range(ranges[0][0], ranges[0][1] + 1):
        for y in range(ranges[1][0], ranges[1][1] + 1):
            for z in range(ranges[2][0], ranges[2][1] + 1):
                yield (_tri_box_overlap(tri, x + 0.5, y + 0.5, z + 0.5, h),
                       _touches(tri, x + 0.5, y + 0.5, z + 0.5, h, *flags))


def test_the_shortened_overlap_test_decides_as_the_full_sat():
    """Small triangles whose boxes span one voxel on one, two or three axes skip the axes that cannot separate;
    every decision must still be the full SAT's."""
    rng = np.random.default_rng(4)
    decided = 0
    kinds = set()
    for _ in range(3000):
        tri = rng.uniform(1, 7, (1, 3)) + rng.normal(0, rng.choice([0.05, 0.2, 0.5]), (3, 3))
        spans = tuple(int(np.floor(tri[:, k].max()) - np.floor(tri[:, k].min())) + 1 for k in range(3))
        kinds.add(sum(s == 1 for s in spans))
        for full, short in _overlaps(tri):
            assert full == short, tri
            decided += 1
    assert kinds == {0, 1, 2, 3} and decided > 5000


def test_the_shortened_overlap_test_keeps_boundary_triangles():
    """On voxel boundaries (faces in a boundary plane, corners on edges) it keeps at least what the SAT keeps."""
    rng = np.random.default_rng(5)
    for _ in range(500):
        tri = rng.integers(2, 14, (3, 3)) / 2.0
        tri[:, rng.integers(3)] = rng.integers(1, 8) + rng.choice([0.0, 0.25])
        for full, short in _overlaps(tri):
            assert short or not full, tri
