"""Exact texel fragments: areas against exact rational clipping, every fragment inside its texel."""
import numpy as np
import pytest

from baker.fragment import fragment, texel_coordinates
from tests.reference.brute import texel_areas


def _random_uv_triangles(rng, n):
    centres = rng.uniform(0.1, 0.9, (n, 1, 2))
    return np.clip(centres + rng.normal(0, 0.08, (n, 3, 2)), 0, 1)


@pytest.mark.parametrize("sub", [1, 2, 4])
def test_areas_sum_to_uv_area(sub):
    rng = np.random.default_rng(11)
    uvs = _random_uv_triangles(rng, 300)
    w, h = 37, 23
    frags = fragment(uvs, w, h, sub)
    xy = texel_coordinates(uvs, w, h)
    e1, e2 = xy[:, 1] - xy[:, 0], xy[:, 2] - xy[:, 0]
    expected = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    got = np.bincount(frags.triangle, frags.area.astype(np.float64), minlength=len(uvs))
    np.testing.assert_allclose(got, expected, rtol=1e-6)


def test_each_fragment_matches_exact_clipping_and_lies_in_its_texel():
    rng = np.random.default_rng(12)
    uvs = _random_uv_triangles(rng, 60)
    w, h = 16, 16
    frags = fragment(uvs, w, h)
    xy = texel_coordinates(uvs, w, h)
    for t in range(len(uvs)):
        exact = texel_areas(xy[t])
        mine = frags.texel[frags.triangle == t]
        areas = frags.area[frags.triangle == t]
        bary = frags.bary[frags.triangle == t]
        got = {}
        for texel, area, b in zip(mine, areas, bary):
            if texel < 0:
                continue
            x, y = texel % w, texel // w
            got[(x, y)] = got.get((x, y), 0) + float(area)
            centroid = (1 - b.sum()) * xy[t, 0] + b[0] * xy[t, 1] + b[1] * xy[t, 2]
            assert x - 1e-4 <= centroid[0] <= x + 1 + 1e-4 and y - 1e-4 <= centroid[1] <= y + 1 + 1e-4
        assert set(got) <= set(exact)
        for key, area in exact.items():
            assert got.get(key, 0.0) == pytest.approx(float(area), rel=1e-5, abs=1e-6), (t, key)


def test_row_bands_partition_the_fragments():
    rng = np.random.default_rng(13)
    uvs = _random_uv_triangles(rng, 100)
    whole = fragment(uvs, 64, 64)
    parts = [fragment(uvs, 64, 64, 1, (a, b)) for a, b in ((0, 20), (20, 21), (21, 64))]
    total = np.bincount(whole.texel[whole.texel >= 0], whole.area[whole.texel >= 0], minlength=64 * 64)
    pieces = sum(np.bincount(p.texel[p.texel >= 0], p.area[p.texel >= 0], minlength=64 * 64) for p in parts)
    np.testing.assert_allclose(pieces, total, rtol=1e-5, atol=1e-6)


def test_zero_area_and_nan_uv_triangles_make_no_fragments():
    uvs = np.array([[[0.1, 0.1], [0.1, 0.1], [0.5, 0.5]], [[np.nan, 0.1], [0.2, 0.2], [0.5, 0.1]]])
    assert len(fragment(uvs, 8, 8)) == 0


def test_uvs_outside_the_image_are_clipped():
    uvs = np.array([[[-0.5, -0.5], [1.5, -0.5], [-0.5, 1.5]]])
    frags = fragment(uvs, 4, 4)
    assert frags.texel.min() >= 0 and frags.texel.max() < 16
    assert frags.area.sum() == pytest.approx(16 * 0.5 + 16 * 0.0 + 4 * 1.0 - 2, abs=8)  # clipped, not wrapped


def test_without_triangles_the_same_fragments_and_starts_give_each_ones_triangle():
    rng = np.random.default_rng(14)
    uvs = _random_uv_triangles(rng, 80)
    whole = fragment(uvs, 40, 30, 4, (5, 25))
    lean = fragment(uvs, 40, 30, 4, (5, 25), triangles=False)
    assert lean.triangle is None and len(lean) == len(whole) > 1000
    for name in ("texel", "area", "bary", "starts"):
        np.testing.assert_array_equal(getattr(lean, name), getattr(whole, name))
    np.testing.assert_array_equal(np.repeat(np.arange(80), np.diff(lean.starts)), whole.triangle)
