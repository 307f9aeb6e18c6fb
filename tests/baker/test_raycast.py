"""Both ray rules against a brute-force cast over every triangle, on rays near a real surface."""
import numpy as np
import pytest

from baker.raycast import cast_lines
from baker.voxelize import voxelize
from tests.reference.brute import first_hit, nearest_hit


def _spot_high(meshes):
    verts, faces = [], []
    for line in (meshes / "spot" / "spot_high.obj").read_text().splitlines():
        if line.startswith("v "):
            verts.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("f "):
            faces.append([int(w.split("/")[0]) - 1 for w in line.split()[1:4]])
    return np.array(verts), np.array(faces, np.int32)


@pytest.fixture(scope="module")
def surface(meshes):
    positions, triangles = _spot_high(meshes)
    grid = voxelize(positions, triangles)
    corners = positions[triangles]
    rng = np.random.default_rng(7)
    n = 10_000
    # Points near the surface: random points on random triangles, pushed off by up to ±0.05.
    t = rng.integers(0, len(triangles), n)
    w = rng.dirichlet([1, 1, 1], n)
    points = np.einsum("nk,nkd->nd", w, corners[t]) + rng.normal(0, 0.025, (n, 3))
    dirs = rng.normal(size=(n, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    return grid, corners, points, dirs.astype(np.float32).astype(np.float64)  # as a low mesh's normals are held


def as_cast(dirs):
    """The unit directions the kernel casts along: the float32 normals normalised in float64, in the kernel's order
    of operations. Brute force casts along the same ones."""
    d = np.asarray(dirs, np.float32).astype(np.float64)
    return d / np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])[:, None]


def _agree(ours_t, ours_tri, ref_t, ref_tri):
    if ref_tri < 0:
        return ours_tri < 0
    if ours_tri == ref_tri:
        return True
    return ours_tri >= 0 and abs(abs(ours_t) - abs(ref_t)) <= 1e-6 * max(abs(ref_t), 1e-3)


def test_nearest_rule_matches_brute_force(surface):
    grid, corners, points, dirs = surface
    front, back = 0.08, 0.05
    dist, tri, _ = cast_lines(grid, points, dirs, front, back, rule="nearest")
    unit = as_cast(dirs)
    bad = 0
    for i in range(len(points)):
        ref_t, ref_tri = nearest_hit(points[i], unit[i], corners, -back, front)
        bad += not _agree(dist[i], tri[i], ref_t, ref_tri)
    assert bad == 0, f"{bad} of {len(points)} rays disagree with brute force"
    assert 0.2 < (tri >= 0).mean() < 1.0  # both hits and misses were exercised


def test_outside_in_rule_matches_brute_force(surface):
    grid, corners, points, dirs = surface
    front, back = 0.06, 0.04
    dist, tri, _ = cast_lines(grid, points, dirs, front, back, rule="outside-in")
    unit = as_cast(dirs)
    bad = 0
    for i in range(len(points)):
        start = points[i] + front * unit[i]
        ref_t, ref_tri = first_hit(start, -unit[i], corners, front + back)
        bad += not _agree(front - dist[i], tri[i], ref_t, ref_tri)
    assert bad == 0, f"{bad} of {len(points)} rays disagree with brute force"


def test_barycentrics_reproduce_the_hit_point(surface):
    grid, corners, points, dirs = surface
    dist, tri, bary = cast_lines(grid, points[:2000], dirs[:2000], 0.1, 0.1, rule="nearest")
    hit = tri >= 0
    c = corners[tri[hit]]
    w = np.column_stack([1 - bary[hit].sum(1), bary[hit]])
    on_triangle = np.einsum("nk,nkd->nd", w, c)
    on_line = points[:2000][hit] + dist[hit, None].astype(np.float64) * as_cast(dirs[:2000])[hit]
    assert np.abs(on_triangle - on_line).max() < 1e-6  # the kernel's hit arrays are float32


def test_hits_at_zero_distance_count():
    """The high surface often touches the low one: a ray starting on a triangle hits it at t = 0."""
    corners = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]]], float)
    grid = voxelize(corners.reshape(-1, 3), np.arange(3).reshape(1, 3))
    for rule in ("nearest", "outside-in"):
        dist, tri, _ = cast_lines(grid, [[0.25, 0.25, 0.0]], [[0, 0, 1.0]], 0.1, 0.1, rule=rule)
        assert tri[0] == 0 and abs(dist[0]) < 1e-12


def test_nan_rays_miss_without_hanging():
    corners = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]]], float)
    grid = voxelize(corners.reshape(-1, 3), np.arange(3).reshape(1, 3))
    for rule in ("nearest", "outside-in"):
        _, tri, _ = cast_lines(grid, [[np.nan, 0.2, 0.1], [0.2, 0.2, 1]], [[0, 0, -1.0], [np.nan, 0, 0]],
                               1, 1, rule=rule)
        assert (tri == -1).all()


def test_outside_in_takes_the_outer_layer_where_nearest_takes_the_closer_one():
    """Two parallel planes at z = +0.03 and z = -0.01: outside-in hits the top one, nearest the closer one."""
    quad = np.array([[[-1, -1, 0], [1, -1, 0], [1, 1, 0]], [[-1, -1, 0], [1, 1, 0], [-1, 1, 0]]], float)
    corners = np.concatenate([quad + [0, 0, 0.03], quad + [0, 0, -0.01]])
    grid = voxelize(corners.reshape(-1, 3), np.arange(12).reshape(4, 3))
    p, n = [[0.1, 0.2, 0.0]], [[0, 0, 1.0]]
    dist, tri, _ = cast_lines(grid, p, n, 0.05, 0.05, rule="outside-in")
    assert tri[0] in (0, 1) and dist[0] == pytest.approx(0.03)
    dist, tri, _ = cast_lines(grid, p, n, 0.05, 0.05, rule="nearest")
    assert tri[0] in (2, 3) and dist[0] == pytest.approx(-0.01)
