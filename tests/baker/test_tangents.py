"""Tangent frames: MikkTSpace against Blender's own tangents, closed forms, quads, degenerate triangles, a slow
reference, and the tangent-space encode's round trip."""
from __future__ import annotations

import numpy as np
import pytest
from numba import njit

from baker.errors import MeshError, SettingsError
from baker.mesh import Mesh, smooth_normals
from baker.tangents import (
    _bitangent_one,
    _encode_one,
    compute_tangents,
    encode_tangent_space,
    mikktspace,
    per_triangle,
)
from tests.reference.mikk_reference import faces_of, mikktspace_reference, per_triangle_reference


# -- helpers --------------------------------------------------------------------------------------------------


def load_obj(path) -> Mesh:
    """Positions, UVs and faces of an OBJ; polygons fan-split (0,1,2),(0,2,3),... sharing one face id;
    smooth corner-angle-weighted normals."""
    verts, texcoords, tris, tri_uv, face_ids = [], [], [], [], []
    face = 0
    with open(path) as fh:
        for line in fh:
            parts = line.split()
            if not parts:
                continue
            if parts[0] == "v":
                verts.append([float(x) for x in parts[1:4]])
            elif parts[0] == "vt":
                texcoords.append([float(x) for x in parts[1:3]])
            elif parts[0] == "f":
                refs = [p.split("/") for p in parts[1:]]
                vi = [int(r[0]) - 1 for r in refs]
                ti = [int(r[1]) - 1 for r in refs]
                for k in range(1, len(refs) - 1):
                    tris.append([vi[0], vi[k], vi[k + 1]])
                    tri_uv.append([ti[0], ti[k], ti[k + 1]])
                    face_ids.append(face)
                face += 1
    positions = np.array(verts, np.float64)
    triangles = np.array(tris, np.int32)
    return Mesh(
        positions=positions,
        triangles=triangles,
        corner_normals=smooth_normals(positions, triangles),
        corner_uvs=np.array(texcoords, np.float64)[np.array(tri_uv)],
        face_ids=np.array(face_ids, np.int32),
    )


def angle_deg(a, b):
    """Angle between vectors, in float64 and by atan2 (arccos of a float32 dot cannot resolve 0.01 degrees)."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), (a * b).sum(-1)))


def make_mesh(positions, triangles, corner_uvs, face_ids=None, normals=None) -> Mesh:
    positions = np.asarray(positions, np.float64)
    triangles = np.asarray(triangles, np.int32)
    if normals is None:
        normals = smooth_normals(positions, triangles)
    return Mesh(
        positions=positions,
        triangles=triangles,
        corner_normals=np.asarray(normals, np.float32),
        corner_uvs=np.asarray(corner_uvs, np.float64),
        face_ids=None if face_ids is None else np.asarray(face_ids, np.int32),
    )


def grid(n=6, quads=False, uv_of=lambda xy: xy):
    """An n x n cell grid on [0,1]^2 in the XY plane, normal +Z; cells as fan-split quads or as triangle pairs."""
    xs, ys = np.meshgrid(np.linspace(0.0, 1.0, n + 1), np.linspace(0.0, 1.0, n + 1))
    positions = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], 1)
    tris, fids = [], []
    for j in range(n):
        for i in range(n):
            a, b, c, d = j * (n + 1) + i, j * (n + 1) + i + 1, (j + 1) * (n + 1) + i + 1, (j + 1) * (n + 1) + i
            tris += [[a, b, c], [a, c, d]]
            fids += [len(fids) // 2] * 2 if quads else [len(fids), len(fids) + 1]
    tris = np.array(tris)
    uvs = uv_of(positions[:, :2])[tris]
    return make_mesh(positions, tris, uvs, fids)


def random_mesh(seed: int, n: int = 7) -> Mesh:
    """A small bumpy grid that exercises every branch: quads (both diagonals, UV ties) and triangle pairs, UV
    seams, mirrored cells, cells with no UV area, jittered UVs, hard normals, duplicated vertices (welded by
    value), collapsed vertices (degenerate triangles, quads with one degenerate triangle) and a non-manifold fin."""
    rng = np.random.default_rng(seed)
    xs, ys = np.meshgrid(np.linspace(0.0, 1.0, n + 1), np.linspace(0.0, 1.0, n + 1))
    positions = np.stack([xs.ravel(), ys.ravel(), 0.15 * rng.standard_normal(xs.size)], 1)
    vid = lambda i, j: j * (n + 1) + i  # noqa: E731
    # collapse a few vertices exactly onto a neighbour
    for _ in range(3):
        i, j = rng.integers(1, n, 2)
        positions[vid(i, j)] = positions[vid(i + 1, j)]
    # duplicate a few vertices: a second index with the same value
    dup = {}
    for _ in range(4):
        v = int(rng.integers(0, len(positions)))
        dup[v] = len(positions)
        positions = np.vstack([positions, positions[v]])

    tris, uvs, fids, hard = [], [], [], []
    for j in range(n):
        for i in range(n):
            q = [vid(i, j), vid(i + 1, j), vid(i + 1, j + 1), vid(i, j + 1)]
            if rng.random() < 0.3:
                q = [dup.get(v, v) for v in q]
            mode = rng.choice(["plain"] * 6 + ["mirror", "seam", "zero", "jitter"])
            quv = positions[q, :2].copy()
            if mode == "mirror":
                quv[:, 0] = 2.0 - quv[:, 0]
            elif mode == "seam":
                quv += 3.0
            elif mode == "zero":
                quv[:] = 0.25
            elif mode == "jitter":
                quv += 0.05 * rng.standard_normal(quv.shape)
            cell_normals = rng.random() < 0.15
            kind = rng.choice(["quad", "quad", "tri02", "tri13"])
            if kind == "tri13":
                split = [(0, 1, 3), (1, 2, 3)]
            else:
                split = [(0, 1, 2), (0, 2, 3)]
            face = len(fids)
            for k, s in enumerate(split):
                tris.append([q[c] for c in s])
                uvs.append(quv[list(s)])
                fids.append(face if kind == "quad" else face + k)
                hard.append(cell_normals)
    # a non-manifold fin on an interior edge, twice, and a loose degenerate triangle
    a, b = vid(2, 2), vid(3, 2)
    for h in (0.3, -0.2):
        positions = np.vstack([positions, (positions[a] + positions[b]) / 2 + [0, 0, h]])
        tris.append([a, b, len(positions) - 1])
        uvs.append(np.array([[0.2, 0.2], [0.3, 0.2], [0.25, 0.3]]))
        fids.append(max(fids) + 1)
        hard.append(False)
    tris.append([a, a, b])
    uvs.append(np.array([[0.0, 0.0], [0.1, 0.0], [0.0, 0.1]]))
    fids.append(max(fids) + 1)
    hard.append(False)

    tris = np.array(tris, np.int32)
    normals = smooth_normals(positions, tris)
    hard = np.array(hard)
    fn = np.cross(positions[tris[:, 1]] - positions[tris[:, 0]], positions[tris[:, 2]] - positions[tris[:, 0]])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-30)
    # hard cells: per-vertex normals that differ from the smooth ones but agree between a quad's two triangles
    normals[hard] = np.repeat(fn[hard][:, None, :], 3, 1).astype(np.float32)
    for t in np.flatnonzero(hard[:-1] & (np.array(fids[:-1]) == np.array(fids[1:]))):
        normals[t + 1, 0] = normals[t, 0]
        normals[t + 1, 1] = normals[t, 2]
    return make_mesh(positions, tris, np.array(uvs), fids, normals)


# -- Blender's tangents ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module", params=["low", "high"])
def spot(request, meshes, reference):
    mesh = load_obj(meshes / "spot" / f"spot_{request.param}.obj")
    data = np.load(reference / "spot" / f"spot_{request.param}_mikktspace.npz")
    rows = data["triangle_corners"]  # (T,3) rows of the npz for each of our corners (file face order)
    assert rows.shape == mesh.triangles.shape
    np.testing.assert_array_equal(data["corner_position"][rows], mesh.positions.astype(np.float32)[mesh.triangles])
    return request.param, mesh, data, rows


def test_spot_matches_blender(spot):
    name, mesh, data, rows = spot
    tangents, signs = mikktspace(mesh)
    assert tangents.shape == (len(mesh.triangles), 3, 3) and tangents.dtype == np.float32
    assert signs.shape == (len(mesh.triangles), 3) and signs.dtype == np.float32
    ang = angle_deg(tangents, data["corner_tangent"][rows])
    within = (ang < 0.01).mean()
    assert within >= 0.999, f"{name}: {within:.4%} within 0.01 deg, max {ang.max():.4f} deg"
    np.testing.assert_array_equal(signs, data["corner_sign"][rows])
    if name == "high":
        assert (signs < 0).sum() == 531


def test_spot_with_blenders_normals_is_bit_exact(spot):
    """Given Blender's normals the algorithm reproduces Blender's float32 tangents to the bit: every weld,
    group, weight and sum is the same."""
    _, mesh, data, rows = spot
    mesh = Mesh(
        positions=mesh.positions,
        triangles=mesh.triangles,
        corner_normals=data["corner_normal"][rows],
        corner_uvs=mesh.corner_uvs,
        face_ids=mesh.face_ids,
    )
    tangents, signs = mikktspace(mesh)
    expected = data["corner_tangent"][rows]
    assert (tangents == expected).all(), f"max {angle_deg(tangents, expected).max()} deg"
    np.testing.assert_array_equal(signs, data["corner_sign"][rows])


# -- closed forms ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("algorithm", ["mikktspace", "per-triangle"])
@pytest.mark.parametrize("quads", [False, True])
def test_flat_grid(algorithm, quads):
    mesh = grid(quads=quads)
    tangents, signs = compute_tangents(mesh, algorithm)
    assert angle_deg(tangents, [1.0, 0.0, 0.0]).max() < 1e-4
    assert (signs == 1.0).all()


@pytest.mark.parametrize("algorithm", ["mikktspace", "per-triangle"])
def test_mirrored_u_flips_the_sign(algorithm):
    mesh = grid(uv_of=lambda xy: np.stack([-xy[:, 0], xy[:, 1]], 1))
    tangents, signs = compute_tangents(mesh, algorithm)
    assert angle_deg(tangents, [-1.0, 0.0, 0.0]).max() < 1e-4  # dP/du points along -X
    assert (signs == -1.0).all()
    # the decoded bitangent sign * cross(N, T) is still dP/dv = +Y
    b = signs[..., None] * np.cross(mesh.corner_normals, tangents)
    assert angle_deg(b, [0.0, 1.0, 0.0]).max() < 1e-4


@pytest.mark.parametrize("algorithm", ["mikktspace", "per-triangle"])
def test_cylinder_tangent_is_circumferential(algorithm):
    k, h = 24, 5
    theta = 2 * np.pi * np.arange(k + 1) / k
    theta[-1] = 0.0  # the seam column repeats column 0's position exactly, with u = 1
    zs = np.linspace(0.0, 1.0, h + 1)
    positions = np.array([[np.cos(t), np.sin(t), z] for z in zs for t in theta])
    uv = np.array([[i / k, z] for z in zs for i in range(k + 1)])
    tris = []
    for j in range(h):
        for i in range(k):
            a, b, c, d = j * (k + 1) + i, j * (k + 1) + i + 1, (j + 1) * (k + 1) + i + 1, (j + 1) * (k + 1) + i
            tris += [[a, b, c], [a, c, d]]
    tris = np.array(tris)
    radial = positions[tris] * [1.0, 1.0, 0.0]
    mesh = make_mesh(positions, tris, uv[tris], normals=radial)
    tangents, signs = compute_tangents(mesh, algorithm)
    circumferential = np.stack([-radial[..., 1], radial[..., 0], np.zeros(radial.shape[:2])], -1)
    assert angle_deg(tangents, circumferential).max() < 1e-3
    assert (signs == 1.0).all()


# -- quads ----------------------------------------------------------------------------------------------------


def _one_quad(uv, lift=0.3):
    """A non-planar quad (vertex 2 lifted) as given: fan (0,1,2),(0,2,3) with one face id."""
    positions = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, lift], [0.0, 1.0, 0.0]])
    return positions, np.asarray(uv, np.float64)


def _as_faces(positions, uv, splits, quad):
    """The quad's vertices as the given two triangles, with per-vertex normals that do not depend on the split."""
    tris = np.array(splits)
    vertex_normals = np.zeros((len(positions), 3), np.float32)
    fan = np.array([[0, 1, 2], [0, 2, 3]])
    vertex_normals[fan] = smooth_normals(positions, fan)
    return make_mesh(positions, tris, uv[tris], [0, 0] if quad else [0, 1], vertex_normals[tris])


def test_quad_is_split_along_the_shorter_uv_diagonal():
    # UV diagonal 1-3 is shorter than 0-2, so MikkTSpace splits (0,1,3),(1,2,3), not the fan we hand it.
    positions, uv = _one_quad([[0.0, 0.0], [1.0, 0.0], [1.2, 1.1], [0.0, 1.0]])
    quad_t, quad_s = mikktspace(_as_faces(positions, uv, [(0, 1, 2), (0, 2, 3)], quad=True))
    split_t, split_s = mikktspace(_as_faces(positions, uv, [(0, 1, 3), (1, 2, 3)], quad=False))
    fan_t, _ = mikktspace(_as_faces(positions, uv, [(0, 1, 2), (0, 2, 3)], quad=False))
    # corner (t, c) of the fan -> quad vertex; the same vertices in the 1-3 split
    fan_vertex = [[0, 1, 2], [0, 2, 3]]
    split_corner = {0: (0, 0), 1: (0, 1), 3: (0, 2), 2: (1, 1)}
    for t in range(2):
        for c in range(3):
            st, sc = split_corner[fan_vertex[t][c]]
            assert (quad_t[t, c] == split_t[st, sc]).all()
            assert quad_s[t, c] == split_s[st, sc]
    assert angle_deg(quad_t, fan_t).max() > 0.5  # the fan would have been a different answer


def test_quad_uv_tie_is_broken_by_the_shorter_position_diagonal():
    # Square UVs tie; in position 1-3 is shorter than 0-2 (vertex 2 lifted), so the split is again (0,1,3),(1,2,3).
    positions, uv = _one_quad([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]], lift=0.5)
    quad_t, _ = mikktspace(_as_faces(positions, uv, [(0, 1, 2), (0, 2, 3)], quad=True))
    split_t, _ = mikktspace(_as_faces(positions, uv, [(0, 1, 3), (1, 2, 3)], quad=False))
    assert (quad_t[0, 1] == split_t[0, 1]).all() and (quad_t[1, 2] == split_t[1, 2]).all()
    # lifting vertex 1 instead makes 0-2 the shorter one: then the fan is the split
    positions[2, 2], positions[1, 2] = 0.0, 0.5
    quad_t, _ = mikktspace(_as_faces(positions, uv, [(0, 1, 2), (0, 2, 3)], quad=True))
    fan_t, _ = mikktspace(_as_faces(positions, uv, [(0, 1, 2), (0, 2, 3)], quad=False))
    assert (quad_t == fan_t).all()


def test_quad_takes_one_orientation_from_its_larger_uv_triangle():
    # UV of vertex 3 folded over the diagonal 0-2: triangle (0,2,3) is mirrored but smaller than (0,1,2).
    positions, uv = _one_quad([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.7, 0.3]], lift=0.0)
    _, split_s = mikktspace(_as_faces(positions, uv, [(0, 1, 2), (0, 2, 3)], quad=False))
    assert (split_s[0] == 1).all() and (split_s[1] == -1).all()
    _, quad_s = mikktspace(_as_faces(positions, uv, [(0, 1, 2), (0, 2, 3)], quad=True))
    assert (quad_s == 1).all()


def _split_like_mikktspace(mesh: Mesh) -> Mesh:
    """The same mesh with every quad replaced by two separate triangles along MikkTSpace's diagonal."""
    p32 = mesh.positions.astype(np.float32)
    uv32 = mesh.corner_uvs.astype(np.float32)
    tris, uvs, nrms, fids = [], [], [], []
    for face in faces_of(mesh):
        if len(face) == 3:
            splits = [(0, 1, 2)]
        else:
            u = [uv32[t, c] for t, c in face]
            p = [p32[mesh.triangles[t, c]] for t, c in face]
            d02, d13 = np.float32(((u[2] - u[0]) ** 2).sum()), np.float32(((u[3] - u[1]) ** 2).sum())
            if d02 == d13:
                d02, d13 = ((p[2] - p[0]) ** 2).sum(), ((p[3] - p[1]) ** 2).sum()
                splits = [(0, 1, 2), (0, 2, 3)] if not d13 < d02 else [(0, 1, 3), (1, 2, 3)]
            else:
                splits = [(0, 1, 2), (0, 2, 3)] if d02 < d13 else [(0, 1, 3), (1, 2, 3)]
        for s in splits:
            tris.append([mesh.triangles[face[k]] for k in s])
            uvs.append([mesh.corner_uvs[face[k]] for k in s])
            nrms.append([mesh.corner_normals[face[k]] for k in s])
            fids.append(len(fids))
    return make_mesh(mesh.positions, tris, uvs, fids, nrms)


def bumpy_quads(seed: int, n: int = 8) -> Mesh:
    """An n x n grid of non-planar quads (fan-split, one face id each) with UVs jittered at most vertices; where a
    cell's four vertices are unjittered its UV diagonals tie (the grid step is 1/8, exact in float32)."""
    rng = np.random.default_rng(seed)
    xs, ys = np.meshgrid(np.arange(n + 1) / n, np.arange(n + 1) / n)
    positions = np.stack([xs.ravel(), ys.ravel(), 0.2 * rng.standard_normal(xs.size)], 1)
    uv = positions[:, :2] + 0.02 * rng.standard_normal((xs.size, 2)) * (rng.random((xs.size, 1)) < 0.6)
    tris = []
    for j in range(n):
        for i in range(n):
            a, b, c, d = j * (n + 1) + i, j * (n + 1) + i + 1, (j + 1) * (n + 1) + i + 1, (j + 1) * (n + 1) + i
            tris += [[a, b, c], [a, c, d]]
    tris = np.array(tris)
    return make_mesh(positions, tris, uv[tris], np.arange(len(tris)) // 2)


def _compare_per_face_vertex(mesh, quad_t, quad_s, split, split_t, split_s):
    row = 0
    for face in faces_of(mesh):
        nsplit = 1 if len(face) == 3 else 2
        for t_s in range(row, row + nsplit):
            for c_s in range(3):
                for t, c in face:
                    if mesh.triangles[t, c] == split.triangles[t_s, c_s]:
                        assert (quad_t[t, c] == split_t[t_s, c_s]).all()
                        assert quad_s[t, c] == split_s[t_s, c_s]
        row += nsplit


@pytest.mark.parametrize("seed", range(3))
def test_quad_mesh_equals_its_triangulation_along_mikktspace_diagonals(seed):
    """Handing quads over as quads gives exactly what the mesh triangulated along the diagonals MikkTSpace picks
    gives (when no quad's halves disagree in UV orientation), and not what the fan split gives."""
    mesh = bumpy_quads(seed)
    quad_t, quad_s = mikktspace(mesh)
    split = _split_like_mikktspace(mesh)
    assert (split.triangles != mesh.triangles).any()  # some quads are re-split along 1-3
    split_t, split_s = mikktspace(split)
    _compare_per_face_vertex(mesh, quad_t, quad_s, split, split_t, split_s)
    fan = make_mesh(mesh.positions, mesh.triangles, mesh.corner_uvs, normals=mesh.corner_normals)
    fan_t, _ = mikktspace(fan)
    assert angle_deg(fan_t, quad_t).max() > 0.1


def test_control_cage_quads_match_the_slow_reference(meshes):
    """Spot's control cage: quads, pentagons (three triangles each, not a quad) and quads folded in UV, whose
    halves MikkTSpace forces to one orientation."""
    mesh = load_obj(meshes / "spot" / "spot_control_mesh.obj")
    faces = faces_of(mesh)
    assert sum(len(f) == 4 for f in faces) == 160
    tangents, signs = mikktspace(mesh)
    ref_t, ref_s = mikktspace_reference(mesh)
    np.testing.assert_array_equal(tangents, ref_t)
    np.testing.assert_array_equal(signs, ref_s)
    split = _split_like_mikktspace(mesh)
    split_t, split_s = mikktspace(split)
    with pytest.raises(AssertionError):  # folded quads (e.g. face 65) make the triangulation differ
        _compare_per_face_vertex(mesh, tangents, signs, split, split_t, split_s)


# -- degenerate triangles, welding ----------------------------------------------------------------------------


def test_degenerate_triangles_inherit_from_their_neighbours():
    mesh = grid(n=3)
    # a triangle with two equal positions on grid vertices 5 and 6, with the grid's UVs and normals there
    tris = np.vstack([mesh.triangles, [[5, 5, 6]]])
    uvs = np.vstack([mesh.corner_uvs, mesh.positions[[5, 5, 6], :2][None]])
    normals = np.vstack([mesh.corner_normals, np.tile(np.float32([0, 0, 1]), (1, 3, 1))])
    mesh = make_mesh(mesh.positions, tris, uvs, normals=normals)
    tangents, signs = mikktspace(mesh)
    assert angle_deg(tangents[-1], [1.0, 0.0, 0.0]).max() < 1e-4
    assert (signs[-1] == 1).all()


def test_quad_with_one_degenerate_triangle_fills_its_fourth_corner():
    # Vertex 3 sits exactly on vertex 2 and the UV diagonal 0-2 is the shorter: of the split (0,1,2),(0,2,3) the
    # second is degenerate, and quad corner 3 copies the good corner at its position, corner 2.
    positions = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [1.0, 1.0, 0.0]])
    uv = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [-0.5, 1.0]])
    mesh = _as_faces(positions, uv, [(0, 1, 2), (0, 2, 3)], quad=True)
    tangents, signs = mikktspace(mesh)
    assert (tangents[1, 2] == tangents[0, 2]).all() and signs[1, 2] == signs[0, 2] == 1
    assert angle_deg(tangents, [1.0, 0.0, 0.0]).max() < 1e-4
    assert (signs == 1).all()


def test_unreached_corners_get_mikktspace_default():
    # a lone triangle with no UV area: no group reaches it; MikkTSpace leaves +X with sign -1
    mesh = make_mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], [[[0.5, 0.5]] * 3])
    tangents, signs = mikktspace(mesh)
    assert (tangents == [1, 0, 0]).all() and (signs == -1).all()


def test_welding_is_by_value_not_by_index():
    mesh = grid(n=4)
    # every triangle gets its own copies of its vertices: same values, new indices
    positions = mesh.positions[mesh.triangles].reshape(-1, 3)
    split = make_mesh(positions, np.arange(positions.shape[0]).reshape(-1, 3), mesh.corner_uvs,
                      normals=mesh.corner_normals)
    bumpy = mesh.positions.copy()
    bumpy[:, 2] = np.sin(3 * bumpy[:, 0]) * np.cos(2 * bumpy[:, 1])
    a = make_mesh(bumpy, mesh.triangles, mesh.corner_uvs)
    b = make_mesh(bumpy[mesh.triangles].reshape(-1, 3), split.triangles, mesh.corner_uvs, normals=a.corner_normals)
    ta, sa = mikktspace(a)
    tb, sb = mikktspace(b)
    assert (ta == tb).all() and (sa == sb).all()


def fan(count: int, seed: int = 0) -> Mesh:
    """A cone of `count` triangles around one apex: a vertex with more corners than the weld compares pairwise.
    Groups of apex corners share a UV (they weld), some use -0.0 where others use +0.0 (they must not weld)."""
    rng = np.random.default_rng(seed)
    angles = np.linspace(0.0, 2 * np.pi, count, endpoint=False)
    positions = np.vstack([[0.0, 0.0, 0.5], np.stack([np.cos(angles), np.sin(angles), np.zeros(count)], 1)])
    tris = np.array([[0, 1 + k, 1 + (k + 1) % count] for k in range(count)])
    rim_uv = 0.5 + 0.4 * np.stack([np.cos(angles), np.sin(angles)], 1)
    uvs = np.zeros((count, 3, 2))
    uvs[:, 1] = rim_uv
    uvs[:, 2] = np.roll(rim_uv, -1, axis=0)
    apex = (np.arange(count) // 5 % 3).astype(float) * 0.5  # runs of five corners share an apex UV
    uvs[:, 0, 0] = apex
    uvs[:, 0, 1] = np.where(apex == 0.0, np.where(rng.random(count) < 0.5, -0.0, 0.0), 0.5)
    return make_mesh(positions, tris, uvs)


def test_high_valence_vertex_matches_the_slow_reference():
    mesh = fan(90)
    assert np.signbit(mesh.corner_uvs[:, 0, 1]).any()
    tangents, signs = mikktspace(mesh)
    ref_t, ref_s = mikktspace_reference(mesh)
    np.testing.assert_array_equal(tangents, ref_t)
    np.testing.assert_array_equal(signs, ref_s)


def test_non_finite_input_is_a_mesh_error():
    mesh = grid(n=2)
    mesh.corner_uvs[0, 0, 0] = np.nan
    with pytest.raises(MeshError):
        mikktspace(mesh)
    mesh = grid(n=2)
    mesh.positions[0, 0] = np.inf
    with pytest.raises(MeshError):
        compute_tangents(mesh, "per-triangle")


# -- against the slow reference -------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(6))
def test_mikktspace_matches_the_slow_reference(seed):
    mesh = random_mesh(seed)
    tangents, signs = mikktspace(mesh)
    ref_t, ref_s = mikktspace_reference(mesh)
    np.testing.assert_array_equal(signs, ref_s)
    np.testing.assert_array_equal(tangents, ref_t)
    assert (signs == -1).any() and (signs == 1).any()
    np.testing.assert_allclose(np.linalg.norm(tangents, axis=-1), 1.0, atol=1e-6)


@pytest.mark.parametrize("seed", range(3))
def test_per_triangle_matches_the_slow_reference(seed):
    mesh = random_mesh(seed)
    tangents, signs = per_triangle(mesh)
    ref_t, ref_s = per_triangle_reference(mesh)
    arbitrary = np.isnan(ref_t).any(-1)
    assert arbitrary.any() and not arbitrary.all()
    assert angle_deg(tangents[~arbitrary], ref_t[~arbitrary]).max() < 1e-4
    np.testing.assert_array_equal(signs, ref_s)
    # arbitrary frames are still unit and perpendicular to the normal
    np.testing.assert_allclose(np.linalg.norm(tangents, axis=-1), 1.0, atol=1e-6)
    n = mesh.corner_normals[arbitrary].astype(np.float64)
    assert np.abs((tangents[arbitrary] * n).sum(-1)).max() < 1e-6


# -- API ------------------------------------------------------------------------------------------------------


def test_compute_tangents_rejects_unknown_algorithms():
    with pytest.raises(SettingsError):
        compute_tangents(grid(n=1), "mikk")


def test_mesh_without_uvs_is_a_mesh_error():
    mesh = grid(n=1)
    mesh.corner_uvs = None
    with pytest.raises(MeshError):
        mikktspace(mesh)
    with pytest.raises(MeshError):
        per_triangle(mesh)


def test_empty_mesh():
    mesh = make_mesh(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3, 2)), normals=np.zeros((0, 3, 3)))
    for algorithm in ("mikktspace", "per-triangle"):
        tangents, signs = compute_tangents(mesh, algorithm)
        assert tangents.shape == (0, 3, 3) and signs.shape == (0, 3)


# -- tangent-space encode -------------------------------------------------------------------------------------


def _random_frames(rng, count):
    t = rng.normal(size=(count, 3)) * rng.uniform(0.5, 1.5, (count, 1))
    nrm = rng.normal(size=(count, 3)) * rng.uniform(0.5, 1.5, (count, 1))
    sign = rng.choice([-1.0, 1.0], count)
    n_obj = rng.normal(size=(count, 3))
    return t, nrm, sign, n_obj


def _decode(x, t, b, nrm):
    d = x[:, :1] * t + x[:, 1:2] * b + x[:, 2:] * nrm
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def test_encode_round_trips_through_the_decoder():
    rng = np.random.default_rng(7)
    t, nrm, sign, n_obj = _random_frames(rng, 5000)
    x = encode_tangent_space(n_obj, t, nrm, sign)
    np.testing.assert_allclose(np.linalg.norm(x, axis=1), 1.0, atol=1e-12)
    b = sign[:, None] * np.cross(nrm, t)
    back = _decode(x, t, b, nrm)
    assert np.abs(back - n_obj / np.linalg.norm(n_obj, axis=1, keepdims=True)).max() < 1e-5
    # the transpose would not be an inverse of these non-orthonormal frames
    xt = np.stack([(t * n_obj).sum(1), (b * n_obj).sum(1), (nrm * n_obj).sum(1)], 1)
    assert np.abs(_decode(xt, t, b, nrm) - back).max() > 0.1


def test_encode_with_a_per_vertex_bitangent():
    rng = np.random.default_rng(8)
    t, nrm, sign, n_obj = _random_frames(rng, 1000)
    b = rng.normal(size=(1000, 3))
    x = encode_tangent_space(n_obj, t, nrm, sign, per_vertex_bitangent=b)
    back = _decode(x, t, b, nrm)
    assert np.abs(back - n_obj / np.linalg.norm(n_obj, axis=1, keepdims=True)).max() < 1e-5


def test_encode_one_agrees_with_the_array_version():
    rng = np.random.default_rng(9)
    t, nrm, sign, n_obj = _random_frames(rng, 200)
    x = encode_tangent_space(n_obj, t, nrm, sign)
    for k in range(200):
        b = _bitangent_one(sign[k], *t[k], *nrm[k])
        np.testing.assert_allclose(b, sign[k] * np.cross(nrm[k], t[k]), rtol=1e-12, atol=1e-12)
        one = _encode_one(*n_obj[k], *t[k], *b, *nrm[k])
        np.testing.assert_allclose(one, x[k], rtol=1e-9, atol=1e-12)
    # a frame with no volume encodes as flat
    assert _encode_one(0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0) == (0.0, 0.0, 1.0)
    flat = encode_tangent_space(np.zeros((1, 3)), t[:1], nrm[:1], sign[:1])
    np.testing.assert_array_equal(flat, [[0.0, 0.0, 1.0]])


@njit(cache=False)
def _encode_in_a_kernel(n_obj, t, nrm, sign):
    out = np.empty_like(n_obj)
    for k in range(n_obj.shape[0]):
        bx, by, bz = _bitangent_one(sign[k], t[k, 0], t[k, 1], t[k, 2], nrm[k, 0], nrm[k, 1], nrm[k, 2])
        out[k, 0], out[k, 1], out[k, 2] = _encode_one(
            n_obj[k, 0], n_obj[k, 1], n_obj[k, 2],
            t[k, 0], t[k, 1], t[k, 2],
            bx, by, bz,
            nrm[k, 0], nrm[k, 1], nrm[k, 2],
        )
    return out


def test_encode_one_is_callable_from_kernels():
    rng = np.random.default_rng(10)
    t, nrm, sign, n_obj = _random_frames(rng, 300)
    expected = encode_tangent_space(n_obj, t, nrm, sign)
    np.testing.assert_allclose(_encode_in_a_kernel(n_obj, t, nrm, sign), expected, rtol=1e-9, atol=1e-12)
    # float32 inputs, as kernels hold them, compute in float64 all the same
    f32 = [a.astype(np.float32) for a in (n_obj, t, nrm, sign)]
    expected32 = encode_tangent_space(*f32)
    np.testing.assert_allclose(_encode_in_a_kernel(*f32), expected32, rtol=1e-6, atol=1e-6)
