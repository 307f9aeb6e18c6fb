"""Smooth normals against Blender's, and against the closed form of a sphere."""
import numpy as np
import pytest

from baker.io import load_mesh
from baker.mesh import Mesh, smooth_normals


@pytest.mark.parametrize("name", ["spot_low", "spot_high"])
def test_smooth_normals_match_blenders(meshes, reference, name):
    mesh = load_mesh(meshes / "spot" / f"{name}.obj")
    ref = np.load(reference / "spot" / f"{name}_mikktspace.npz")
    ours = smooth_normals(mesh.positions, mesh.triangles).reshape(-1, 3).astype(np.float64)
    theirs = ref["corner_normal"][ref["triangle_corners"].ravel()].astype(np.float64)
    angle = np.degrees(np.arctan2(np.linalg.norm(np.cross(ours, theirs), axis=1), (ours * theirs).sum(1)))
    assert angle.max() < 0.01, angle.max()


def test_smooth_normals_of_an_icosphere_are_radial():
    import trimesh

    ico = trimesh.creation.icosphere(subdivisions=4)
    n = smooth_normals(ico.vertices, ico.faces)
    radial = ico.vertices[ico.faces] / np.linalg.norm(ico.vertices[ico.faces], axis=2, keepdims=True)
    # Angle weighting on a slightly irregular tessellation is radial to within a fraction of a degree.
    assert np.degrees(np.arccos(np.clip((n * radial).sum(2), -1, 1))).max() < 0.3
    assert np.allclose(np.linalg.norm(n, axis=2), 1, atol=1e-6)


def test_out_of_range_indices_are_refused():
    with pytest.raises(ValueError):
        smooth_normals(np.zeros((3, 3)), np.array([[0, 1, 3]]))


def test_given_face_normals_must_have_one_row_per_face():
    from baker.mesh import smooth_normals_cancelled

    with pytest.raises(ValueError, match="face_normals"):
        smooth_normals_cancelled(np.eye(3), np.array([[0, 1, 2]]), np.zeros((2, 3)))


def test_bounds_cover_only_the_vertices_that_triangles_use():
    rng = np.random.default_rng(5)
    positions = rng.normal(size=(50, 3))
    positions[7] = [100.0, -100.0, 100.0]  # an unused vertex far away must not count
    triangles = np.array([t for t in rng.integers(0, 50, (40, 3)).tolist() if 7 not in t], np.int32)
    lo, hi = Mesh(positions, triangles, np.zeros((len(triangles), 3, 3), np.float32)).bounds()
    used = sorted({i for t in triangles.tolist() for i in t})
    assert np.array_equal(lo, [min(positions[i][k] for i in used) for k in range(3)])
    assert np.array_equal(hi, [max(positions[i][k] for i in used) for k in range(3)])
    everything = Mesh(positions, np.arange(48, dtype=np.int32).reshape(16, 3), np.zeros((16, 3, 3), np.float32))
    assert np.array_equal(everything.bounds()[1], positions[:48].max(axis=0))
