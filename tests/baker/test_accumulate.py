"""baker.accumulate against np.add.at, which adds in index order exactly as a serial loop would."""
import numba
import numpy as np
import pytest

from baker.accumulate import WEIGHT, accumulate, new_buffer
from baker.fragment import Fragments


def random_fragments(rng, n, texels, first):
    texel = rng.integers(first - 3, first + texels, n).astype(np.int64)
    texel[texel < first] = -1  # empty sub-pieces
    texel[: n // 3] = np.sort(texel[: n // 3])  # runs of one texel, as a triangle's raster gives
    area = rng.random(n).astype(np.float32)
    return Fragments(texel, area, np.zeros(n, np.int32), np.zeros((n, 2), np.float32))


@pytest.mark.parametrize("n, texels, maps, first", [(10, 7, 0, 0), (200_000, 5000, 2, 300), (150_000, 64, 1, 0),
                                                   (2_500_000, 40_000, 0, 0)])  # the last: bounds from a sample
def test_accumulate_equals_ordered_add_at_bit_for_bit(n, texels, maps, first):
    rng = np.random.default_rng(n)
    frags = random_fragments(rng, n, texels, first)
    values = rng.normal(size=(n, 4 + 3 * maps)).astype(np.float32)
    values[:, WEIGHT] = rng.choice(np.array([0.0, 1.0], np.float32), n)
    buffer, coverage = new_buffer(texels, maps)
    accumulate(frags, values, buffer, coverage, first_texel=first)

    ok = frags.texel >= 0
    want_cov = np.zeros(texels, np.float32)
    np.add.at(want_cov, frags.texel[ok] - first, frags.area[ok])
    hit = ok & (values[:, WEIGHT] > 0)
    want = np.zeros_like(buffer)
    np.add.at(want, frags.texel[hit] - first, frags.area[hit, None] * values[hit])
    np.testing.assert_array_equal(coverage, want_cov)
    np.testing.assert_array_equal(buffer, want)


def test_accumulate_is_the_same_on_one_thread():
    rng = np.random.default_rng(3)
    frags = random_fragments(rng, 300_000, 20_000, 0)
    values = rng.normal(size=(300_000, 7)).astype(np.float32)
    values[:, WEIGHT] = 1.0
    results = []
    for threads in (1, numba.config.NUMBA_NUM_THREADS):
        numba.set_num_threads(threads)
        buffer, coverage = new_buffer(20_000, 1)
        accumulate(frags, values, buffer, coverage)
        results.append((buffer, coverage))
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    np.testing.assert_array_equal(results[0][0], results[1][0])
    np.testing.assert_array_equal(results[0][1], results[1][1])


def test_missed_texels_equal_numpys_expression():
    """Covered by a fragment (coverage > 0) but hit by no ray (weight <= 0), NaN and zero included, from an offset."""
    from baker.accumulate import missed_texels

    rng = np.random.default_rng(11)
    buffer, coverage = new_buffer(50_000)
    buffer[:, WEIGHT] = rng.choice(np.array([0.0, 0.0, 0.5, -0.0, np.nan], np.float32), len(buffer))
    coverage[:] = rng.choice(np.array([0.0, 0.25, 1.0, np.nan], np.float32), len(coverage))
    first = 1234
    out = np.ones(40_000, np.bool_)
    missed_texels(buffer, coverage, first, out)
    want = (coverage > 0) & (buffer[:, WEIGHT] <= 0)
    np.testing.assert_array_equal(out, want[first:first + len(out)])
    assert out.any() and not out.all()
    with pytest.raises(ValueError):
        missed_texels(buffer, coverage, 20_000, out)
