"""The cast by footprint (baker.footprint) against brute force and against the voxel walk it replaces."""
import math

import numpy as np
import pytest

from baker import footprint
from baker.footprint import NOT_CAST, cast_footprint, pair_triangles
from baker.fragment import fragment, texel_coordinates
from baker.mesh import Mesh, smooth_normals
from baker.pipeline import bake
from baker.raycast import cast_samples, mesh_records, tally_hits
from baker.settings import BakeSettings
from baker.voxelize import voxelize
from tests.baker.test_rays import icosphere, uv_sphere
from tests.reference.brute import first_hit


def bumpy(subdivisions_mesh, amplitude, seed):
    """An icosphere with its vertices moved radially by random amounts: folds, slopes, no closed form needed."""
    rng = np.random.default_rng(seed)
    v = subdivisions_mesh.positions * (1.0 + amplitude * rng.uniform(-1, 1, (len(subdivisions_mesh.positions), 1)))
    return Mesh(v, subdivisions_mesh.triangles, smooth_normals(v, subdivisions_mesh.triangles))


def grid_triangles(n):
    """The two triangles of each cell of an n × n grid of (n + 1)² vertices, row by row."""
    faces = []
    for j in range(n):
        for i in range(n):
            a = j * (n + 1) + i
            faces += [[a, a + 1, a + n + 2], [a, a + n + 2, a + n + 1]]
    return np.array(faces, np.int32)


def low_arrays(low):
    return (np.ascontiguousarray(low.corner_positions(), np.float64),
            np.ascontiguousarray(low.corner_normals, np.float32))


def both(low, high, size, sub, front, back, rows=None, ignore_backfaces=False):
    rows = rows or (0, size)
    frags = fragment(low.corner_uvs, size, size, sub, rows)
    lc, ln = low_arrays(low)
    pairs = pair_triangles(lc, ln, high.positions, high.triangles, front, back)
    records = mesh_records(high.positions, high.triangles)  # the walk's grid gathers the corners first
    by_footprint = cast_footprint(pairs, records, high.positions, high.triangles, frags, lc, ln, low.corner_uvs,
                                  size, size, sub, rows, front, back, ignore_backfaces)
    grid = voxelize(high.positions, high.triangles)
    walked = cast_samples(grid, "outside-in", frags, lc, ln, None, front, back, ignore_backfaces)
    return frags, pairs, by_footprint, walked


@pytest.fixture(scope="module")
def sphere_pair():
    # a lat/long low sphere (sliver triangles at the poles) and a rough high sphere
    return uv_sphere(1.0, 24, 12), bumpy(icosphere(1.0), 0.03, 1)


@pytest.mark.parametrize("size,sub,rows", [(96, 1, None), (48, 2, None), (96, 1, (30, 61))])
def test_hits_match_a_brute_force_first_hit(sphere_pair, size, sub, rows):
    low, high = sphere_pair
    front = back = 0.08
    frags, pairs, (tri, bary, dist, kind), _ = both(low, high, size, sub, front, back, rows)
    assert pairs.suitable.all()
    lc, ln = low_arrays(low)
    corners = high.corner_positions()
    rng = np.random.default_rng(0)
    checked = 0
    for f in rng.choice(np.flatnonzero(frags.texel >= 0), 400, replace=False):
        t = frags.triangle[f]
        b1, b2 = float(frags.bary[f, 0]), float(frags.bary[f, 1])
        w = np.array([1 - b1 - b2, b1, b2])
        p = w @ lc[t]
        n = w @ ln[t].astype(np.float64)
        n /= np.linalg.norm(n)
        t_ref, tri_ref = first_hit(p + front * n, -n, corners, front + back)
        if tri_ref < 0:
            assert tri[f] == -1 and kind[f] == 0
            continue
        assert kind[f] == 1
        # the same surface point; on a shared edge either triangle may own it
        assert abs((front - dist[f]) - t_ref) < 1e-5, (f, t_ref, front - dist[f])
        if tri[f] != tri_ref:
            assert set(high.triangles[tri[f]]) & set(high.triangles[tri_ref])
        checked += 1
    assert checked > 300


@pytest.mark.parametrize("size,sub,front,back", [(128, 1, 0.08, 0.08), (64, 2, 0.05, 0.12), (64, 4, 0.12, 0.02)])
def test_same_hits_as_the_walk(sphere_pair, size, sub, front, back):
    frags, pairs, by_footprint, walked = both(*sphere_pair, size, sub, front, back)
    for a, b in zip(by_footprint, walked):
        np.testing.assert_array_equal(a, b)
    assert (by_footprint[3] == 1).mean() > 0.9
    if sub == 4:  # boxes tested by their rows' spans, whole by rows, and whole as one gathered vector (narrow)
        b = pairs.boxes.astype(np.int64)
        width = np.maximum(b[:, 1] - b[:, 0] + 1, 0)
        cells = width * np.maximum(b[:, 3] - b[:, 2] + 1, 0)
        small = cells <= footprint._SMALL_BOX
        assert (small & (cells > 0) & (width <= footprint._NARROW)).sum() > 1000
        assert (small & (width > footprint._NARROW)).sum() > 100
        assert (~small).sum() > 100


def test_ignore_backfaces_as_the_walk():
    """A shell whose inner layer faces inward: with backfaces ignored, rays skip it as the walk does."""
    outer = icosphere(1.0)
    inner = icosphere(1.04, inward=True)  # outside the outer one and facing in: a backface to every ray
    high = Mesh(np.vstack([outer.positions, inner.positions]),
                np.vstack([outer.triangles, inner.triangles + len(outer.positions)]),
                np.concatenate([outer.corner_normals, inner.corner_normals]))
    low = uv_sphere(0.99, 16, 8)
    for ignore in (False, True):
        _, _, by_footprint, walked = both(low, high, 64, 1, 0.08, 0.05, ignore_backfaces=ignore)
        for a, b in zip(by_footprint, walked):
            np.testing.assert_array_equal(a, b)
        hit = by_footprint[3] == 1
        inner_hits = (by_footprint[0][hit] >= len(outer.triangles)).mean()
        assert hit.mean() > 0.9
        # the coarse low sphere's chords start some rays inside the outer layer
        assert (inner_hits == 0) if ignore else (inner_hits > 0.8)


@pytest.mark.parametrize("samples", [1, 4])
def test_low_triangles_whose_normals_turn_away_are_left_to_the_walk(sphere_pair, samples):
    low, high = sphere_pair
    normals = low.corner_normals.copy()
    normals[5, 0] *= -1  # one corner normal flipped: that triangle's rays cross
    odd = Mesh(low.positions, low.triangles, normals, low.corner_uvs)
    frags, pairs, (tri, _, _, kind), _ = both(odd, high, 64, 1, 0.08, 0.08)
    assert not pairs.suitable[5] and pairs.suitable.sum() == len(low.triangles) - 1
    mine = frags.triangle == 5
    assert mine.any() and (kind[mine] == NOT_CAST).all() and (tri[mine] == -1).all()
    assert (kind[~mine] != NOT_CAST).all()
    # the bake casts those by the walk: the whole result is the walk's
    settings = BakeSettings(size=64, space="object", front=0.08, back=0.08, padding=0, samples=samples)
    by_default = bake(odd, high, settings)
    walked = bake(odd, high, settings.model_copy(update={"fallback": "nearest"}))  # fallback: the walk's path
    assert by_default.report["cast"] == {"method": "footprint", "pairs": len(pairs), "low_triangles_walked": 1}
    assert walked.report["cast"] == {"method": "walk"}
    assert by_default.report["rays"]["misses"] == 0 == walked.report["rays"]["misses"]
    # counts and distances as the walk's bake tallies them, though the footprint tallies while it casts
    assert by_default.report["rays"] == walked.report["rays"]
    np.testing.assert_array_equal(by_default.images["normal"], walked.images["normal"])


@pytest.mark.parametrize("front,back,flip", [(0.08, 0.08, False), (0.03, 0.12, False), (0.08, 0.08, True)])
def test_the_tally_while_casting_is_tally_hits_over_the_hits(sphere_pair, front, back, flip):
    """cast_footprint(tally=...) counts what raycast.tally_hits counts over its own hits, samples left to the
    walk (a low triangle with a flipped corner normal) and zero-area pieces excluded."""
    low, high = sphere_pair
    if flip:
        normals = low.corner_normals.copy()
        normals[5, 0] *= -1
        low = Mesh(low.positions, low.triangles, normals, low.corner_uvs)
    frags = fragment(low.corner_uvs, 64, 64, 2, (0, 64))
    lc, ln = low_arrays(low)
    pairs = pair_triangles(lc, ln, high.positions, high.triangles, front, back)
    tri, bary, dist, kind, (counts, largest, hist) = cast_footprint(
        pairs, mesh_records(high.positions, high.triangles), high.positions, high.triangles, frags, lc, ln,
        low.corner_uvs, 64, 64, 2, (0, 64), front, back, tally=(back, front + back, 24))
    assert (kind == NOT_CAST).any() == flip and (frags.texel < 0).any()
    cast = kind != NOT_CAST
    want_counts, want_largest, want_hist = tally_hits(frags.texel[cast], 0, 64 * 64, kind[cast], dist[cast], back,
                                                      front + back, 24)
    assert counts == want_counts and want_counts[1] > 0 and want_counts[2] > 0
    assert largest == want_largest
    np.testing.assert_array_equal(hist, want_hist)


def test_a_two_triangle_quad_in_several_blocks():
    """A quad's triangles each hold more samples than one block of rays: blocks must not lose any."""
    xy = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float64)
    tri = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    low = Mesh(xy, tri, np.tile(np.float32([0, 0, 1]), (2, 3, 1)), xy[tri][..., :2].copy())
    rng = np.random.default_rng(3)
    g = np.linspace(0, 1, 41)
    gx, gy = np.meshgrid(g, g)
    pos = np.column_stack([gx.ravel(), gy.ravel(), 0.02 * rng.uniform(-1, 1, gx.size)])
    faces = grid_triangles(40)
    high = Mesh(pos, faces, smooth_normals(pos, faces))
    frags, _, by_footprint, walked = both(low, high, 512, 1, 0.05, 0.05)
    assert np.bincount(frags.triangle).min() > (1 << 16)
    for a, b in zip(by_footprint, walked):
        np.testing.assert_array_equal(a, b)
    assert (by_footprint[3] == 1).all()


def test_bad_input_is_refused(sphere_pair):
    low, high = sphere_pair
    lc, ln = low_arrays(low)
    with pytest.raises(ValueError, match="index out of range"):
        pair_triangles(lc, ln, high.positions, high.triangles + len(high.positions), 0.1, 0.1)
    with pytest.raises(ValueError, match="non-negative"):
        pair_triangles(lc, ln, high.positions, high.triangles, -0.1, 0.1)
    pairs = pair_triangles(lc, ln, high.positions, high.triangles, 0.1, 0.1)
    frags = fragment(low.corner_uvs, 16, 16, 1, (0, 16))
    with pytest.raises(ValueError, match="index out of range"):
        mesh_records(high.positions, high.triangles + len(high.positions))
    with pytest.raises(ValueError, match="records"):
        cast_footprint(pairs, np.zeros((3, 12)), high.positions, high.triangles, frags, lc, ln, low.corner_uvs,
                       16, 16, 1, (0, 16), 0.1, 0.1)


def pairs_by_brute_force(lc, ln, positions, triangles, frames, suitable, reach):
    """Every (L, H) tested one by one by the rule pair_triangles documents: H's box (grown by 1e-6 of its size)
    meets L's prism box (its corners ± reach / c_min · |N_i|, grown by 1e-5), H's corner heights over L's plane
    reach into ±reach, and no edge line of L, moved out by reach · tan θ, has all of H's feet beyond it; H finite."""
    F = footprint
    hc = positions[triangles]
    h_lo, h_hi = hc.min(axis=1), hc.max(axis=1)
    slack = 1e-6 * (h_hi - h_lo).sum(axis=1, keepdims=True)
    tol = 1e-9 * reach + 1e-300
    found = []
    for t in np.flatnonzero(suitable):
        f = frames[t]
        span = reach / f[F.F_CMIN] * 1.0001 + 1e-12
        reach_n = span * np.abs(ln[t].astype(np.float64))
        b_lo, b_hi = (lc[t] - reach_n).min(axis=0), (lc[t] + reach_n).max(axis=0)
        grow = 1e-5 * (b_hi - b_lo) + 1e-300
        near = ((h_hi + slack >= b_lo - grow) & (h_lo - slack <= b_hi + grow)).all(axis=1)
        w = hc - lc[t, 0]
        heights = (w * f[F.F_N:F.F_N + 3]).sum(axis=2)
        low_h, high_h = heights.min(axis=1), heights.max(axis=1)
        in_slab = (low_h <= reach + tol) & (high_h >= -reach - tol)
        shift = np.minimum(reach, np.maximum(np.abs(low_h), np.abs(high_h))) * f[F.F_TAN] * 1.0001 + tol
        b1 = (w * f[F.F_G1:F.F_G1 + 3]).sum(axis=2)
        b2 = (w * f[F.F_G2:F.F_G2 + 3]).sum(axis=2)
        beyond = [((b < (-shift * f[g] - F._B_TOL)[:, None]).all(axis=1))
                  for b, g in ((1.0 - b1 - b2, F.F_GN0), (b1, F.F_GN1), (b2, F.F_GN2))]
        meet = near & in_slab & ~(beyond[0] | beyond[1] | beyond[2]) & np.isfinite(hc).all(axis=(1, 2))
        found += [(t, h) for h in np.flatnonzero(meet)]
    return found


@pytest.mark.parametrize("order", ["as made", "shuffled", "not finite"])
def test_pairs_are_the_rule_tested_pair_by_pair(sphere_pair, order):
    """pair_triangles' clusters of consecutive high triangles (each tested against the low triangles near the
    cluster in one vector loop), the one-by-one path for clusters whose triangles lie apart or are not finite,
    and the second pass for a high triangle that meets more than _CAP prisms, against the brute-force rule. A
    triangle at infinity or NaN pairs with nothing."""
    low, high = sphere_pair
    triangles = high.triangles
    positions = high.positions.copy()
    if order == "shuffled":  # no cluster is compact: every one is paired one by one
        triangles = triangles[np.random.default_rng(2).permutation(len(triangles))]
    if order == "not finite":  # a triangle with a corner at infinity, one at NaN: their cluster is paired one by one
        positions = np.vstack([positions, [[np.inf, 0.0, 0.0], [np.nan, 0.0, 0.0]]])
        triangles = np.vstack([triangles, [[0, 1, len(positions) - 2], [2, 3, len(positions) - 1]]])
    lc, ln = low_arrays(low)
    reach = 0.3  # long enough that some high triangles meet more than _CAP prisms
    pairs = pair_triangles(lc, ln, positions, triangles, reach, 0.1)
    got = [(t, h) for t in range(len(lc)) for h in pairs.tri[pairs.starts[t]:pairs.starts[t + 1]]]
    for t in range(len(lc)):  # each low triangle's list ascends
        assert (np.diff(pairs.tri[pairs.starts[t]:pairs.starts[t + 1]]) > 0).all()
    with np.errstate(invalid="ignore"):  # the triangles at infinity
        expected = pairs_by_brute_force(lc, ln, positions, triangles, pairs.frames, pairs.suitable, reach)
    assert sorted(got) == sorted(expected)
    per_high = np.bincount(pairs.tri, minlength=len(triangles))
    if order == "not finite":
        assert per_high[-2:].sum() == 0
    else:
        assert per_high.max() > footprint._CAP and per_high.min() >= 1


def test_high_triangles_that_span_many_low_ones():
    """Two large high triangles over a grid of small low ones: each meets hundreds of prisms (the pairing
    table holds eight per high triangle and finds the rest again)."""
    n = 16
    g = np.linspace(0, 1, n + 1)
    gx, gy = np.meshgrid(g, g)
    pos = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    faces = grid_triangles(n)
    low = Mesh(pos, faces, np.tile(np.float32([0, 0, 1]), (len(faces), 3, 1)), pos[faces][..., :2].copy())
    big = np.array([[-0.1, -0.1, 0.01], [1.1, -0.1, 0.03], [1.1, 1.1, 0.02], [-0.1, 1.1, 0.0]])
    high = Mesh(big, np.array([[0, 1, 2], [0, 2, 3]], np.int32), smooth_normals(big, np.array([[0, 1, 2], [0, 2, 3]])))
    frags, pairs, by_footprint, walked = both(low, high, 128, 1, 0.05, 0.05)
    assert len(pairs) > 2 * 100
    for a, b in zip(by_footprint, walked):
        np.testing.assert_array_equal(a, b)
    assert (by_footprint[3] == 1).all()


def test_spot_with_layers_within_reach(meshes):
    """Spot's rays (0.06 each way) reach its legs, ears and udder from neighbouring low triangles, whose smooth
    normals turn fast: most pairs' margins from the projection fail there, and the feet region bounds them."""
    from baker.io import load_mesh

    low = load_mesh(meshes / "spot" / "spot_low.obj", require_uvs=True)
    high = load_mesh(meshes / "spot" / "spot_high.obj")
    frags, pairs, by_footprint, walked = both(low, high, 192, 2, 0.06, 0.06)
    for a, b in zip(by_footprint, walked):
        np.testing.assert_array_equal(a, b)
    assert (by_footprint[3] == 1).mean() > 0.99
    # and the regions are tight: at 2048² with 16 samples (the boxes are made for every pair whatever the rows
    # cast), the pairs' boxes cover a small part of their low triangles' cells
    size, sub = 2048, 4
    lc, ln = low_arrays(low)
    frags = fragment(low.corner_uvs, size, size, sub, (0, 1))
    cast_footprint(pairs, mesh_records(high.positions, high.triangles), high.positions, high.triangles, frags, lc, ln,
                   low.corner_uvs, size, size, sub, (0, 1), 0.06, 0.06)
    xy = texel_coordinates(np.ascontiguousarray(low.corner_uvs, np.float64), size, size, sub)
    owner = np.repeat(np.arange(len(low.triangles)), np.diff(pairs.starts))
    lo, hi = np.floor(xy.min(axis=1)), np.floor(xy.max(axis=1))  # each low triangle's cells
    low_area = (hi[:, 0] - lo[:, 0] + 1) * (hi[:, 1] - lo[:, 1] + 1)
    box = pairs.boxes.astype(np.float64)
    width = np.minimum(box[:, 1], hi[owner, 0]) - np.maximum(box[:, 0], lo[owner, 0]) + 1
    height = np.minimum(box[:, 3], hi[owner, 1]) - np.maximum(box[:, 2], lo[owner, 1]) + 1
    share = (np.clip(width, 0, None) * np.clip(height, 0, None)).sum() / low_area[owner].sum()
    assert share < 0.3  # measured 0.13; the projection's boxes alone covered the whole triangle in 58% of pairs


def test_layers_above_and_below_with_tilted_normals():
    """A small flat low quad (0.1 across) whose corner normals lean up to 30° apart, over three high layers at
    −0.04, 0 and +0.03, each a rumpled grid: the normals turn fast against the rays' length, and the layers
    off the plane are found as the walk finds them."""
    xy = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float64)
    tri = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    tilt = np.float32([[0.6, 0.0, 1.0], [-0.6, 0.1, 1.0], [0.0, -0.6, 1.0], [0.3, 0.5, 1.0]])
    low = Mesh(0.1 * xy, tri, tilt[tri], xy[tri][..., :2].copy())
    rng = np.random.default_rng(5)
    g = np.linspace(-0.01, 0.11, 25)
    gx, gy = np.meshgrid(g, g)
    quads = grid_triangles(24)
    positions, faces = [], []
    for k, z in enumerate((-0.04, 0.0, 0.03)):
        positions.append(np.column_stack([gx.ravel(), gy.ravel(), z + 0.004 * rng.uniform(-1, 1, gx.size)]))
        faces.append(quads + k * gx.size)
    pos, faces = np.vstack(positions), np.vstack(faces)
    high = Mesh(pos, faces, smooth_normals(pos, faces))
    for front, back in ((0.05, 0.05), (0.02, 0.06)):
        frags, pairs, by_footprint, walked = both(low, high, 96, 2, front, back)
        assert pairs.suitable.all()
        for a, b in zip(by_footprint, walked):
            np.testing.assert_array_equal(a, b)
        assert (by_footprint[3] == 1).mean() > 0.9
        top = by_footprint[0] >= 2 * len(quads)  # the layer above, where the rays reach it
        assert top.mean() > 0.9 if front > 0.04 else not top.any()


def test_too_many_pairs_leave_the_cast_to_the_walk(sphere_pair, monkeypatch):
    from baker import pipeline

    low, high = sphere_pair
    lc, ln = low_arrays(low)
    assert pair_triangles(lc, ln, high.positions, high.triangles, 0.08, 0.08, max_pairs=10) is None
    settings = BakeSettings(size=48, space="object", front=0.08, back=0.08, padding=0)
    by_footprint = bake(low, high, settings)
    monkeypatch.setattr(pipeline, "FOOTPRINT_PAIRS_PER_TRIANGLE", 0)
    monkeypatch.setattr(pipeline, "FOOTPRINT_PAIRS_MIN", 10)
    walked = bake(low, high, settings)
    assert by_footprint.report["cast"]["method"] == "footprint" and walked.report["cast"] == {"method": "walk"}
    assert walked.report["grid"] is not None
    np.testing.assert_array_equal(by_footprint.images["normal"], walked.images["normal"])


def span_by_rule(shape, y):
    """A box's span in row y as its docstring states it, branch by branch: the extent of the triangle
    shape[:6] over the rows [y - gv, y + 1 + gv] (its corners within them, its edges where they cross their
    bounds), grown by gu; (0, -1) for none, every column for an infinite gu."""
    gu, gv = float(shape[6]), float(shape[7])
    if not gu < math.inf:
        return -(1 << 30), 1 << 30
    ya, yb = y - gv, y + 1.0 + gv
    xs = []
    corners = [(float(shape[2 * j]), float(shape[2 * j + 1])) for j in range(3)]
    for j, (px, py) in enumerate(corners):
        if ya <= py <= yb:
            xs.append(px)
        qx, qy = corners[(j + 1) % 3]
        if py != qy:
            for yy in (ya, yb):
                if min(py, qy) <= yy <= max(py, qy):
                    xs.append(px + (yy - py) * (qx - px) / (qy - py))
    if not xs:
        return 0, -1
    return math.floor(min(xs) - gu), math.floor(max(xs) + gu)


def test_spans_are_the_rule_row_by_row():
    rng = np.random.default_rng(9)
    shapes = rng.uniform(-20, 40, (300, 9)).astype(np.float32)
    shapes[:, 6:8] = rng.uniform(0, 3, (300, 2))
    shapes[10:20, 1] = shapes[10:20, 3]  # a flat edge
    shapes[20:30, 1] = shapes[20:30, 3] = shapes[20:30, 5]  # a flat triangle
    shapes[30:35, 6] = np.inf  # whole rows
    shapes[35:40, 7] = 0.0
    first, last = np.empty(80, np.int64), np.empty(80, np.int64)
    empty = 0
    for shape in shapes:
        y0 = int(rng.integers(-30, 10))
        footprint._spans(shape, y0, 80, first, last)
        want = [span_by_rule(shape, y) for y in range(y0, y0 + 80)]
        assert list(zip(first.tolist(), last.tolist())) == want
        empty += sum(b < a for a, b in want)
    assert empty > 1000  # rows above and below the triangles too
