"""baker.fill against the slow references in tests/reference/fill_reference.py and closed forms."""
import numba
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from baker import fill
from baker.fill import fill_all, pad
from tests.reference.fill_reference import nearest_distance_sq, pad_reference, texels_at_distance_sq


def random_case(rng, h, w, c, density):
    covered = rng.random((h, w)) < density
    values = rng.uniform(-1, 1, (h, w, c)).astype(np.float32)
    values[~covered] = np.nan  # an empty texel must never leak into a filled one
    return values, covered


def blob_mask(rng, h, w, blobs):
    yy, xx = np.mgrid[0:h, 0:w]
    mask = np.zeros((h, w), bool)
    for _ in range(blobs):
        cy, cx = rng.uniform(0, h), rng.uniform(0, w)
        ry, rx = rng.uniform(1, h / 5), rng.uniform(1, w / 5)
        mask |= ((yy - cy) / ry) ** 2 + ((xx - cx) / rx) ** 2 < 1
    return mask


def assert_matches_reference(values, covered, padding):
    out, filled = pad(values, covered, padding)
    ref_vals, ref_filled = pad_reference(values, covered, padding)
    ref_vals = np.array(ref_vals, dtype=np.float64)
    np.testing.assert_array_equal(filled, np.array(ref_filled))
    np.testing.assert_allclose(out[filled], ref_vals[filled], rtol=1e-6, atol=1e-6)
    # Texels beyond the band keep their input exactly (NaN here), covered ones are never touched.
    np.testing.assert_array_equal(out[~filled], values[~filled])
    np.testing.assert_array_equal(out[covered], values[covered])
    return out, filled


# ------------------------------------------------------------------------------------------ pad


@pytest.mark.parametrize("seed", range(12))
def test_pad_matches_the_ring_by_ring_reference(seed):
    rng = np.random.default_rng(seed)
    h, w = rng.integers(1, 30, 2)
    c = [1, 3, 4, 2, 6][seed % 5]  # up to 4 channels sum in scalars, more in an array: both paths
    values, covered = random_case(rng, h, w, c, rng.choice([0.02, 0.1, 0.4]))
    assert_matches_reference(values, covered, int(rng.integers(1, 8)))


@pytest.mark.parametrize("seed", range(3))
def test_pad_matches_the_reference_on_chart_like_masks(seed):
    rng = np.random.default_rng(100 + seed)
    h, w = 70, 90
    covered = blob_mask(rng, h, w, 8)
    values = rng.uniform(0, 1, (h, w, 3)).astype(np.float32)
    values[~covered] = np.nan
    assert_matches_reference(values, covered, 6)


@settings(max_examples=40, deadline=None)
@given(
    h=st.integers(1, 18),
    w=st.integers(1, 18),
    c=st.sampled_from([1, 2, 3, 4, 5]),
    padding=st.integers(0, 20),
    density=st.floats(0.0, 0.6),
    seed=st.integers(0, 2**32 - 1),
)
def test_property_pad_equals_reference(h, w, c, padding, density, seed):
    values, covered = random_case(np.random.default_rng(seed), h, w, c, density)
    assert_matches_reference(values, covered, padding)


def test_one_covered_texel_grows_a_chessboard_square_of_its_value():
    values = np.zeros((21, 25, 3), np.float32)
    covered = np.zeros((21, 25), bool)
    covered[10, 12] = True
    values[10, 12] = (0.25, 0.5, 1.0)
    out, filled = pad(values, covered, 4)
    yy, xx = np.mgrid[0:21, 0:25]
    square = np.maximum(abs(yy - 10), abs(xx - 12)) <= 4
    np.testing.assert_array_equal(filled, square)
    assert (out[square] == np.float32([0.25, 0.5, 1.0])).all()
    assert (out[~square] == 0).all()


def test_ring_values_are_means_of_the_previous_ring_by_hand():
    # Two covered texels side by side, values 0 and 1, on a 1 x 4 strip, then a 3 x 3 corner case.
    values = np.array([[[0.0], [1.0], [9.0], [9.0]]], np.float32)
    covered = np.array([[True, True, False, False]])
    out, filled = pad(values, covered, 2)
    assert out[0, :, 0].tolist() == [0.0, 1.0, 1.0, 1.0] and filled.all()
    values = np.zeros((3, 3, 1), np.float32)
    covered = np.zeros((3, 3), bool)
    covered[0, 0], covered[0, 2] = True, True
    values[0, 0], values[0, 2] = 0.0, 1.0
    out, _ = pad(values, covered, 1)
    assert out[0, 1, 0] == 0.5  # both covered texels are its neighbours
    assert out[1, 1, 0] == 0.5  # diagonals count as much as sides
    assert out[1, 0, 0] == 0.0 and out[1, 2, 0] == 1.0
    assert out[2, 1, 0] == 0.0  # not reached in one ring: kept as given


def test_padding_zero_and_empty_mask_return_values_unchanged():
    rng = np.random.default_rng(1)
    values, covered = random_case(rng, 9, 11, 3, 0.3)
    out, filled = pad(values, covered, 0)
    np.testing.assert_array_equal(out, values)
    np.testing.assert_array_equal(filled, covered)
    empty = np.zeros((9, 11), bool)
    out, filled = pad(values, empty, 5)
    np.testing.assert_array_equal(out, values)
    assert not filled.any()


def test_huge_padding_fills_everything_reachable_and_matches_the_reference():
    rng = np.random.default_rng(2)
    values, covered = random_case(rng, 13, 7, 1, 0.05)
    covered[0, 0] = True
    values[0, 0] = 0.5
    out, filled = assert_matches_reference(values, covered, 4096)
    assert filled.all()


def test_more_than_254_rings_use_wider_labels_and_still_match():
    rng = np.random.default_rng(13)
    values, covered = random_case(rng, 3, 400, 2, 0.0)
    covered[1, 0] = True
    values[1, 0] = (0.25, 0.75)
    out, filled = assert_matches_reference(values, covered, 1000)
    assert filled.all() and (out == np.float32([0.25, 0.75])).all()
    out, filled = assert_matches_reference(values, covered, 300)
    assert filled[:, :301].all() and not filled[:, 301:].any()


def test_pad_is_the_same_on_one_thread_and_on_all():
    rng = np.random.default_rng(3)
    h, w = 257, 263
    covered = blob_mask(rng, h, w, 25)
    values = rng.uniform(0, 1, (h, w, 3)).astype(np.float32)
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one, one_mask = pad(values, covered, 16)
    finally:
        numba.set_num_threads(threads)
    many, many_mask = pad(values, covered, 16)
    np.testing.assert_array_equal(one_mask, many_mask)
    assert one.tobytes() == many.tobytes()


@pytest.mark.parametrize("seed", range(4))
def test_pad_parallel_ring_passes_match_the_reference(monkeypatch, seed):
    """Small rings run on one thread; force the parallel passes on small cases too."""
    monkeypatch.setattr(fill, "_PARALLEL_RING", 0)
    rng = np.random.default_rng(50 + seed)
    values, covered = random_case(rng, 23, 31, 3, [0.02, 0.2][seed % 2])
    assert_matches_reference(values, covered, 5)


def test_pad_parallel_and_serial_ring_passes_agree_bit_for_bit(monkeypatch):
    rng = np.random.default_rng(6)
    covered = blob_mask(rng, 301, 257, 30) | (rng.random((301, 257)) < 0.01)
    values = rng.uniform(0, 1, (301, 257, 4)).astype(np.float32)
    monkeypatch.setattr(fill, "_PARALLEL_RING", 0)
    par, par_mask = pad(values, covered, 12)
    monkeypatch.setattr(fill, "_PARALLEL_RING", 1 << 62)
    seq, seq_mask = pad(values, covered, 12)
    np.testing.assert_array_equal(par_mask, seq_mask)
    assert par.tobytes() == seq.tobytes()


def test_pad_inplace_writes_into_the_given_array():
    rng = np.random.default_rng(4)
    values, covered = random_case(rng, 20, 20, 3, 0.2)
    expected, _ = pad(values, covered, 3)
    buf = values.copy()
    out, _ = pad(buf, covered, 3, inplace=True)
    assert out is buf
    np.testing.assert_array_equal(out, expected)
    with pytest.raises(ValueError):
        pad(values.astype(np.float64), covered, 3, inplace=True)


def test_pad_leaves_its_input_alone_by_default():
    rng = np.random.default_rng(5)
    values, covered = random_case(rng, 10, 10, 3, 0.2)
    before = values.copy()
    pad(values, covered, 3)
    np.testing.assert_array_equal(values, before)


@pytest.mark.parametrize(
    "args,error",
    [
        ((np.zeros((4, 4), np.float32), np.zeros((4, 4), bool), 1), ValueError),
        ((np.zeros((4, 4, 3), np.float32), np.zeros((4, 5), bool), 1), ValueError),
        ((np.zeros((4, 4, 3), np.float32), np.zeros((4, 4), np.uint8), 1), TypeError),
        ((np.zeros((4, 4, 3), np.float32), np.zeros((4, 4), bool), -1), ValueError),
        ((np.zeros((4, 4, 3), np.float32), np.zeros((4, 4), bool), 1.5), ValueError),
    ],
)
def test_pad_refuses_bad_input(args, error):
    with pytest.raises(error):
        pad(*args)


# ------------------------------------------------------------------------------------------ fill_all


def assert_nearest_fill(values, covered, out):
    h, w = covered.shape
    assert not np.isnan(out).any()  # no empty texel left
    np.testing.assert_array_equal(out[covered], values[covered])
    for y in range(h):
        for x in range(w):
            if covered[y, x]:
                continue
            d2 = nearest_distance_sq(covered, y, x)
            candidates = texels_at_distance_sq(covered, y, x, d2)
            assert any(np.array_equal(out[y, x], values[cy, cx]) for cy, cx in candidates), (y, x)


@pytest.mark.parametrize("seed", range(10))
def test_fill_all_copies_a_nearest_covered_texel(seed):
    rng = np.random.default_rng(seed)
    h, w = rng.integers(1, 25, 2)
    values, covered = random_case(rng, h, w, [1, 3, 4][seed % 3], rng.choice([0.01, 0.05, 0.3]))
    if not covered.any():
        covered[rng.integers(h), rng.integers(w)] = True
        values[covered] = 0.5
    assert_nearest_fill(values, covered, fill_all(values, covered))


@settings(max_examples=40, deadline=None)
@given(h=st.integers(1, 16), w=st.integers(1, 16), density=st.floats(0.0, 0.5), seed=st.integers(0, 2**32 - 1))
def test_property_fill_all_is_nearest(h, w, density, seed):
    rng = np.random.default_rng(seed)
    values, covered = random_case(rng, h, w, 2, density)
    out = fill_all(values, covered)
    if covered.any():
        assert_nearest_fill(values, covered, out)
    else:
        np.testing.assert_array_equal(out, values)


def test_fill_all_voronoi_by_hand():
    values = np.zeros((1, 7, 1), np.float32)
    covered = np.zeros((1, 7), bool)
    covered[0, 1], covered[0, 5] = True, True
    values[0, 1], values[0, 5] = 1.0, 2.0
    out = fill_all(values, covered)
    assert out[0, :, 0].tolist()[:3] == [1.0, 1.0, 1.0]
    assert out[0, 4:, 0].tolist() == [2.0, 2.0, 2.0]
    assert out[0, 3, 0] in (1.0, 2.0)  # equidistant
    # Euclidean, not chessboard: (3, 3) is sqrt(18) from (0, 0) and 4 from (3, 7), while in the
    # chessboard metric (0, 0) would be nearer (3 against 4).
    values = np.zeros((8, 8, 1), np.float32)
    covered = np.zeros((8, 8), bool)
    covered[0, 0], covered[3, 7] = True, True
    values[0, 0], values[3, 7] = 1.0, 2.0
    out = fill_all(values, covered)
    assert out[3, 3, 0] == 2.0 and out[2, 2, 0] == 1.0


def test_fill_all_on_a_larger_chart_map_matches_brute_force_nearest_distance():
    rng = np.random.default_rng(8)
    h, w = 60, 75
    covered = blob_mask(rng, h, w, 5)
    values = np.stack(np.mgrid[0:h, 0:w], -1).astype(np.float32)  # each texel's value is its address
    values[~covered] = np.nan
    out = fill_all(values, covered)
    ys, xs = np.nonzero(covered)
    for y in range(h):
        for x in range(w):
            sy, sx = out[y, x].astype(int)
            assert covered[sy, sx]
            d2 = ((ys - y) ** 2 + (xs - x) ** 2).min()
            assert (sy - y) ** 2 + (sx - x) ** 2 == d2


def test_fill_all_on_a_wide_map_spanning_several_column_strips():
    rng = np.random.default_rng(12)
    h, w = 37, 1300  # the column pass works in strips of 512 columns
    covered = rng.random((h, w)) < 0.002
    covered[5, 600] = True
    values = np.stack(np.mgrid[0:h, 0:w], -1).astype(np.float32)
    values[~covered] = np.nan
    out = fill_all(values, covered)
    ys, xs = np.nonzero(covered)
    yy, xx = np.mgrid[0:h, 0:w]
    d2 = ((yy[..., None] - ys) ** 2 + (xx[..., None] - xs) ** 2).min(-1)
    sy, sx = out[..., 0].astype(int), out[..., 1].astype(int)
    assert covered[sy, sx].all()
    np.testing.assert_array_equal((sy - yy) ** 2 + (sx - xx) ** 2, d2)


def test_fill_all_empty_and_full_masks_are_unchanged():
    rng = np.random.default_rng(9)
    values = rng.uniform(0, 1, (6, 5, 3)).astype(np.float32)
    np.testing.assert_array_equal(fill_all(values, np.zeros((6, 5), bool)), values)
    np.testing.assert_array_equal(fill_all(values, np.ones((6, 5), bool)), values)


def test_fill_all_is_the_same_on_one_thread_and_on_all():
    rng = np.random.default_rng(10)
    covered = blob_mask(rng, 301, 199, 12)
    values = rng.uniform(0, 1, (301, 199, 3)).astype(np.float32)
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = fill_all(values, covered)
    finally:
        numba.set_num_threads(threads)
    assert one.tobytes() == fill_all(values, covered).tobytes()


def test_fill_all_after_pad_fills_the_rest():
    rng = np.random.default_rng(11)
    covered = blob_mask(rng, 40, 40, 3)
    values = rng.uniform(0, 1, (40, 40, 3)).astype(np.float32)
    values[~covered] = np.nan
    padded, filled = pad(values, covered, 2)
    out = fill_all(padded, filled)
    assert not np.isnan(out).any()
    np.testing.assert_array_equal(out[filled], padded[filled])
