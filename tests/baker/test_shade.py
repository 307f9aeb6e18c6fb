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
