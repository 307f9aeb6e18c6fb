"""Shading (baker.shade) against the array version of the same solve, sample by sample, in numpy."""
import numpy as np
import pytest

from baker.fragment import Fragments
from baker.shade import shade_normals
from baker.tangents import encode_tangent_space


def _case(rng, n, n_high=7, n_low=5):
    hit_tri = rng.integers(-1, n_high, n).astype(np.int32)  # some misses
    hit_bary = (rng.random((n, 2)) * 0.5).astype(np.float32)
    frags = Fragments(texel=np.arange(n), area=np.ones(n, np.float32),
                      triangle=np.sort(rng.integers(0, n_low, n)).astype(np.int32),
                      bary=(rng.random((n, 2)) * 0.5).astype(np.float32))
    high_n = rng.normal(size=(n_high, 3, 3)).astype(np.float32)
    low_n = rng.normal(size=(n_low, 3, 3)).astype(np.float32)
    low_t = rng.normal(size=(n_low, 3, 3)).astype(np.float32)
    signs = rng.choice([-1.0, 1.0], (n_low, 3)).astype(np.float32)
    return hit_tri, hit_bary, frags, high_n, low_n, low_t, signs


def _blend(corners, bary):
    b = bary.astype(np.float64)
    w = np.column_stack([1 - b[:, 0] - b[:, 1], b[:, 0], b[:, 1]])
    return np.einsum("nk,nkc->nc", w, corners.astype(np.float64))


@pytest.mark.parametrize("space,green_up", [("object", True), ("object", False), ("tangent", True),
                                            ("tangent", False)])
def test_each_sample_as_numpy_solves_it(space, green_up):
    rng = np.random.default_rng(11)
    n = 1000  # several blocks and a partial one
    hit_tri, hit_bary, frags, high_n, low_n, low_t, signs = _case(rng, n)
    high_n[3] = 0.0  # a high triangle without normals: weight 0, like a miss
    high_n[5, 1] = np.nan  # and one with a NaN corner: nothing of it may reach the values
    values = np.full((n, 4), 7.0, np.float32)
    shade_normals(hit_tri, hit_bary, frags, high_n, low_n, low_t, signs, space, False, green_up, values)
    hit = hit_tri >= 0
    v = np.zeros((n, 3))
    v[hit] = _blend(high_n[hit_tri[hit]], hit_bary[hit])
    good = hit & (np.einsum("nc,nc->n", v, v) > 0)
    assert good.sum() > 500 and (hit & ~good).any() and (~hit).any()
    np.testing.assert_array_equal(values[~good], 0.0)
    np.testing.assert_array_equal(values[good, 3], 1.0)
    if space == "object":
        want = v[good] / np.linalg.norm(v[good], axis=1, keepdims=True)
    else:
        t = frags.triangle[good]
        want = encode_tangent_space(v[good], _blend(low_t[t], frags.bary[good]), _blend(low_n[t], frags.bary[good]),
                                    signs[t, 0])
        if not green_up:  # DirectX: the decoder flips green
            want[:, 1] *= -1.0
    np.testing.assert_allclose(values[good, :3], want, atol=2e-6)


def _groups_by_hand(hit_tri, hit_bary, frags, aux, high_n, low_n, low_t, signs, space, green_up):
    """shade_groups as its docstring says it, one (low triangle, texel) group at a time in Python."""
    rows = []
    keys = sorted({(int(t), int(x)) for t, x in zip(frags.triangle, frags.texel) if x >= 0})
    for t, x in keys:
        mine = np.flatnonzero((frags.triangle == t) & (frags.texel == x))
        a = frags.area[mine].astype(np.float64)
        centroid = (a[:, None] * frags.bary[mine].astype(np.float64)).sum(0) / a.sum()
        s = np.zeros(3)
        hit_area = 0.0
        extra = np.zeros(aux.shape[1])
        for k, f in enumerate(mine):
            if hit_tri[f] < 0:
                continue
            n = _blend(high_n[hit_tri[f]][None], hit_bary[f][None])[0]
            if not np.dot(n, n) > 0:
                continue
            s += a[k] * n / np.linalg.norm(n)
            hit_area += a[k]
            extra += a[k] * aux[f]
        value = np.zeros(4 + aux.shape[1])
        if hit_area > 0:
            v = s
            if space == "tangent" and np.linalg.norm(s) > 0:
                v = encode_tangent_space(s[None], _blend(low_t[t][None], centroid[None]),
                                         _blend(low_n[t][None], centroid[None]), signs[t, 0])[0] * np.linalg.norm(s)
                if not green_up:
                    v[1] *= -1.0
            value[:3] = v / a.sum()
            value[3] = hit_area / a.sum()
            value[4:] = extra / a.sum()
        rows.append((x, a.sum(), value))
    return rows


@pytest.mark.parametrize("space,green_up,channels", [("object", True, 0), ("tangent", True, 3),
                                                     ("tangent", False, 0)])
def test_each_texel_group_as_python_sums_it(space, green_up, channels):
    from baker.fragment import fragment
    from baker.shade import shade_groups

    rng = np.random.default_rng(12)
    uvs = np.clip(rng.uniform(0.1, 0.9, (40, 1, 2)) + rng.normal(0, 0.06, (40, 3, 2)), 0, 1)
    width, height, rows = 23, 19, (3, 17)
    frags = fragment(uvs, width, height, 3, rows)
    n = len(frags)
    hit_tri = rng.integers(-1, 9, n).astype(np.int32)
    hit_bary = (rng.random((n, 2)) * 0.5).astype(np.float32)
    high_n = rng.normal(size=(9, 3, 3)).astype(np.float32)
    high_n[4] = 0.0  # without a normal: a miss
    high_n[6, 2] = np.nan  # a NaN corner: nothing of it may reach the sums
    low_n = rng.normal(size=(40, 3, 3)).astype(np.float32)
    low_t = rng.normal(size=(40, 3, 3)).astype(np.float32)
    signs = rng.choice([-1.0, 1.0], (40, 3)).astype(np.float32)
    aux = rng.random((n, channels)).astype(np.float32)
    groups, values = shade_groups(hit_tri, hit_bary, frags, aux, uvs, width, height, rows, high_n, low_n, low_t,
                                  signs, space, False, green_up)
    used = groups.texel >= 0
    want = _groups_by_hand(hit_tri, hit_bary, frags, aux, high_n, low_n, low_t, signs, space, green_up)
    assert len(want) > 200 and used.sum() == len(want)
    np.testing.assert_array_equal(groups.texel[used], [x for x, _, _ in want])
    np.testing.assert_allclose(groups.area[used], [a for _, a, _ in want], rtol=1e-6)
    np.testing.assert_allclose(values[used], np.array([v for _, _, v in want]), atol=2e-6)
    assert np.isfinite(values).all() and (values[used, 3] > 0).any() and (values[used, 3] == 0).any()
