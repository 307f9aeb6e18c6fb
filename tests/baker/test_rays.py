"""Ray rules, cages and fallback against closed forms and brute force."""
import numpy as np
import pytest
import trimesh

from baker.errors import MeshError
from baker.fragment import fragment
from baker.io import load_mesh
from baker.mesh import Mesh, smooth_normals
from baker.pipeline import bake
from baker.raycast import cast_samples
from baker.settings import BakeSettings
from baker.voxelize import voxelize
from tests.baker.test_bake import angles, texel_centre_points
from tests.reference.brute import closest_point_on_triangles, first_hit


def uv_sphere(radius, nu=32, nv=16):
    """Lat/long sphere with exact UVs and exactly radial corner normals."""
    verts, uvs, faces = [], [], []
    for j in range(nv + 1):
        th = np.pi * j / nv
        for i in range(nu + 1):
            ph = 2 * np.pi * i / nu
            verts.append([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
            uvs.append([i / nu, 1 - j / nv])
    for j in range(nv):
        for i in range(nu):
            a, b, c, d = j * (nu + 1) + i, j * (nu + 1) + i + 1, (j + 1) * (nu + 1) + i + 1, (j + 1) * (nu + 1) + i
            if j > 0:
                faces.append([a, d, b])
            if j < nv - 1:
                faces.append([b, d, c])
    verts, uvs, faces = np.array(verts), np.array(uvs), np.array(faces, np.int32)
    return Mesh(verts * radius, faces, verts[faces].astype(np.float32), uvs[faces])


def icosphere(radius, inward=False):
    ico = trimesh.creation.icosphere(subdivisions=5)
    v = ico.vertices / np.linalg.norm(ico.vertices, axis=1, keepdims=True) * radius
    f = np.asarray(ico.faces, np.int32)
    if inward:
        f = f[:, ::-1].copy()
    return Mesh(v, f, smooth_normals(v, f))


def merge(a, b):
    return Mesh(np.vstack([a.positions, b.positions]), np.vstack([a.triangles, b.triangles + len(a.positions)]),
                np.concatenate([a.corner_normals, b.corner_normals]))


@pytest.fixture(scope="module")
def shell():
    """A shell: the outer sphere r = 1 facing out, the inner r = 0.97 facing in; the low sphere r = 0.99."""
    return uv_sphere(0.99), merge(icosphere(1.0), icosphere(0.97, inward=True))


def _roots(p, n, radius):
    b = (p * n).sum(1)
    disc = b * b - (p * p).sum(1) + radius * radius
    r = np.sqrt(np.maximum(disc, 0))
    return -b + r, -b - r  # larger root first


def test_outside_in_bakes_the_outer_layer_and_nearest_the_nearer(shell):
    low, high = shell
    size = 256
    rows, cols, p = texel_centre_points(low, size, size)
    n = p / np.linalg.norm(p, axis=1, keepdims=True)  # the low normals are exactly radial
    s_outer = _roots(p, n, 1.0)[0]
    s_inner = _roots(p, n, 0.97)[0]  # inside the low surface: both roots negative, the larger is nearer
    outer_normal = p + s_outer[:, None] * n
    inner_normal = -(p + s_inner[:, None] * n)
    settings = dict(size=size, space="object", front=0.05, back=0.05, padding=0)

    outside = bake(low, high, BakeSettings(rays="outside-in", **settings)).images["normal"] * 2 - 1
    err = angles(outside[rows, cols], outer_normal)
    assert np.percentile(err, 99) < 1.0, np.percentile(err, 99)

    nearest = bake(low, high, BakeSettings(rays="nearest", **settings)).images["normal"] * 2 - 1
    clear = np.abs(np.abs(s_outer) - np.abs(s_inner)) > 0.002
    expect = np.where((np.abs(s_outer) < np.abs(s_inner))[:, None], outer_normal, inner_normal)
    err = angles(nearest[rows, cols][clear], expect[clear])
    assert (err < 2.0).mean() > 0.995, (err < 2.0).mean()
    inner_share = (np.abs(s_inner) < np.abs(s_outer))[clear].mean()
    assert 0.05 < inner_share < 0.95  # both layers really are nearest somewhere


@pytest.fixture(scope="module")
def control(meshes):
    low = load_mesh(meshes / "spot" / "spot_control_mesh.obj", require_uvs=True)
    high = load_mesh(meshes / "spot" / "spot_high.obj")
    # The test's own cage: vertices pushed out 0.25 along area-weighted vertex normals.
    corners = low.positions[low.triangles]
    fn = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    vn = np.zeros_like(low.positions)
    for c in range(3):
        np.add.at(vn, low.triangles[:, c], fn)
    vn /= np.linalg.norm(vn, axis=1, keepdims=True)
    cage = Mesh(low.positions + 0.25 * vn, low.triangles.copy(), low.corner_normals, low.corner_uvs)
    return low, high, cage


def test_cage_rays_match_a_brute_force_first_hit(control):
    low, high, cage = control
    back = 0.2
    frags = fragment(low.corner_uvs, 48, 48)
    grid = voxelize(high.positions, high.triangles)
    low_c = low.positions[low.triangles]
    cage_c = cage.positions[cage.triangles]
    tri, bary, dist, kind = cast_samples(grid, "outside-in", frags, low_c, low.corner_normals, cage_c, 0.0, back)
    high_c = high.positions[high.triangles]
    checked = bad = 0
    for f in np.flatnonzero(frags.texel >= 0):
        w = np.array([1 - frags.bary[f].sum(), *frags.bary[f]], np.float64)
        p = w @ low_c[frags.triangle[f]]
        c = w @ cage_c[frags.triangle[f]]
        length = np.linalg.norm(p - c)
        ref_t, ref_tri = first_hit(c, (p - c) / length, high_c, length + back)
        checked += 1
        if ref_tri != tri[f] and not (ref_tri >= 0 and tri[f] >= 0 and abs((length - dist[f]) - ref_t) < 1e-5):
            bad += 1
    assert checked > 1000 and bad == 0, f"{bad} of {checked} cage rays disagree"
    assert (tri >= 0).mean() > 0.9


def test_cage_bake_and_cage_offset_cover_the_control_mesh(control):
    low, high, cage = control
    plain = bake(low, high, BakeSettings(size=128, space="object", front=0.01, back=0.2)).report
    caged = bake(low, high, BakeSettings(size=128, space="object", back=0.2), cage=cage).report
    offset = bake(low, high, BakeSettings(size=128, space="object", back=0.2, cage_offset=0.25)).report
    assert caged["rays"]["fractions"]["missed"] < plain["rays"]["fractions"]["missed"]
    assert offset["rays"]["fractions"]["missed"] < 0.02


def test_mismatched_cage_is_refused_with_counts(control):
    low, high, _ = control
    other = load_mesh(pytest.importorskip("pathlib").Path(low.source).parent / "spot_low.obj")
    with pytest.raises(MeshError, match=r"vertices.*triangles"):
        bake(low, high, BakeSettings(size=32), cage=other)


def test_fallback_takes_the_nearest_surface_point(meshes):
    low = load_mesh(meshes / "spot" / "spot_low.obj", require_uvs=True)
    high = load_mesh(meshes / "spot" / "spot_high.obj")
    frags = fragment(low.corner_uvs, 32, 32)
    grid = voxelize(high.positions, high.triangles)
    low_c, high_c = low.positions[low.triangles], high.positions[high.triangles]
    tri, bary, dist, kind = cast_samples(grid, "outside-in", frags, low_c, low.corner_normals, None, 0.001, 0.001,
                                         False, high_c)
    fell_back = np.flatnonzero(kind == 2)
    assert len(fell_back) > 100
    for f in fell_back[:300]:
        w = np.array([1 - frags.bary[f].sum(), *frags.bary[f]], np.float64)
        p = w @ low_c[frags.triangle[f]]
        ref_d, _ = closest_point_on_triangles(p, high_c)
        hb = np.array([1 - bary[f].sum(), *bary[f]], np.float64)
        ours = np.linalg.norm(hb @ high_c[tri[f]] - p)
        assert ours == pytest.approx(ref_d, rel=1e-4, abs=1e-6)
    report = bake(low, high, BakeSettings(size=64, front=0.001, back=0.001, fallback="nearest")).report["rays"]
    assert report["fallback"] > 0 and report["misses"] == 0


def test_report_fractions_add_up(meshes):
    low = load_mesh(meshes / "spot" / "spot_low.obj", require_uvs=True)
    high = load_mesh(meshes / "spot" / "spot_high.obj")
    rays = bake(low, high, BakeSettings(size=64, front=0.06, back=0.06)).report["rays"]
    f = rays["fractions"]
    assert f["front"] + f["back"] + f["missed"] + f["fallback"] == pytest.approx(1.0, abs=1e-5)
    assert sum(rays["distance_histogram"]["counts"]) == rays["hits"]
    assert f["front"] > 0.1 and f["back"] > 0.1  # Spot's high surface lies on both sides of the low one


def test_tally_hits_counts_like_a_plain_loop():
    """The parallel tally kernel against an obvious per-sample loop, with a band window, misses and fallbacks."""
    from baker.raycast import tally_hits

    rng = np.random.default_rng(7)
    n, bins, front, back = 300_000, 24, 0.05, 0.07
    texel = rng.integers(-1, 5000, n).astype(np.int64)
    kind = rng.choice(np.array([0, 1, 1, 1, 2], np.int8), n)
    dist = rng.uniform(-back, front, n).astype(np.float32)
    dist[:50] = [-back, front, 0.0, -0.0] * 12 + [1e-9, -1e-9]  # the ends and zero
    lo, hi = 1000, 4000
    cast = fr = bk = fb = 0
    largest = 0.0
    hist = np.zeros(bins, np.int64)
    for t, k, d in zip(texel.tolist(), kind.tolist(), dist.tolist()):
        if not lo <= t < hi:
            continue
        cast += 1
        fb += k == 2
        if k == 1:
            fr += d > 0
            bk += d <= 0
            largest = max(largest, abs(d))
            x = np.float32(np.float32(d) + np.float32(back)) * np.float32(bins / (front + back))
            hist[min(max(int(x), 0), bins - 1)] += 1
    counts, got_largest, got_hist = tally_hits(texel, lo, hi, kind, dist, back, front + back, bins)
    assert counts == (cast, fr, bk, fb)
    assert got_largest == largest
    np.testing.assert_array_equal(got_hist, hist)
