"""Filling the texels that no ray covered: padding bands around the UV charts, or the whole image.

``pad`` is the "extend" dilation of desktop bakers. Ring k (k = 1..padding) is the set of empty texels
whose 8-neighbourhood holds a texel filled by ring k-1 (ring 0 = the covered texels); each texel of
ring k gets the plain mean of its 8-neighbours filled before ring k, which are exactly its neighbours
in ring k-1 (or covered, for ring 1). Ring k is therefore the set of empty texels at chessboard
distance k from the charts.

How it stays fast and race-free:

* Only the band is touched. Ring 1 is found with one vectorised pass over the image; every later ring
  is built from the previous ring's texel lists, kept per row (sorted columns): row y's candidates
  are the empty texels within one column of a ring-k texel in rows y-1..y+1. Each ring costs time in
  proportion to its size, and its loops run only over the rows between the ring's first and last.
* Each ring is two passes over rows. Pass 1 writes the ring's labels, each row its own. Pass 2 reads
  labels and the values of texels filled before the ring (never written in this ring), writes the
  ring's values (row y writes only row y) and row y's list of next-ring texels. No texel is both read
  and written in one pass and no two threads write the same texel, so the result is the same, bit
  for bit, on any number of threads; the sums run in a fixed neighbour order in float64. A ring of
  at least ``_PARALLEL_RING`` texels runs its passes as prange over rows; a tiny one runs on the
  calling thread, where waking the other thread twice costs more than the work.
* Memory beyond the output: one label byte per texel (uint16 past 254 rings) and the ring lists.

``fill_all`` gives every empty texel the value of its nearest covered texel, nearest by Euclidean
distance between texel centres, found by an exact separable distance transform (Meijster, Roerdink
and Hesselink, 2000) that records which texel is nearest: one pass down and up the columns (in strips
of columns, vectorised across each strip) finds the nearest covered texel in each column, then one
lower-envelope pass along each row picks the best column. It is O(H * W) with two passes, exact, and
parallel; a jump flood is O(N log N) and only approximately nearest, and dilating ring by ring to the
end is O(N) too but needs as many passes as the farthest hole is far (thousands on a sparse map) and
smears values rather than copying a real one. Ties (several covered texels at the same distance) go
to the smaller column, then the upper row; the choice is deterministic.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

__all__ = ["pad", "fill_all"]

_STRIP = 512  # columns per task of fill_all's column pass (long enough runs of each row to vectorise)
_ROWS_PER_TASK = 8  # rows per task of fill_all's row pass (amortises the per-task scratch)
# Rings with fewer texels run on one thread. (At 1 << 15 a supersampled bake's bands, whose rings hold a few
# thousand texels each, ran every ring on one thread: Spot 2048², one band of 219 rows, 8.5 -> 3.3 ms a band; the
# whole image's padding the same, 27 ms. The serial kernel is also about twice as slow per thread as the
# parallel one run on one thread, for reasons not found.)
_PARALLEL_RING = 1 << 9


# --------------------------------------------------------------------------------------------
# validation


def _check(values, covered):
    v = np.asarray(values)
    c = np.asarray(covered)
    if v.ndim != 3 or v.shape[2] < 1:
        raise ValueError(f"values must be (H, W, C); got shape {v.shape}")
    if c.dtype != np.bool_:
        raise TypeError(f"covered must be a bool array; got dtype {c.dtype}")
    if c.shape != v.shape[:2]:
        raise ValueError(f"covered must be (H, W) = {v.shape[:2]}; got shape {c.shape}")
    if not np.issubdtype(v.dtype, np.floating):
        raise TypeError(f"values must be floats; got dtype {v.dtype}")
    return v, np.ascontiguousarray(c)


def _output(values: np.ndarray, inplace: bool) -> np.ndarray:
    if inplace:
        if values.dtype != np.float32 or not values.flags.c_contiguous or not values.flags.writeable:
            raise ValueError("inplace=True needs a writeable, C-contiguous float32 values array")
        return values
    return np.array(values, dtype=np.float32, order="C", copy=True)


# --------------------------------------------------------------------------------------------
# pad kernels


@njit(cache=True, nogil=True, parallel=True)
def _ring_one(covered, labels, unset):
    """labels <- 0 on covered texels, unset elsewhere; return ring 1 as per-row lists (start, count, cols).

    Ring 1: empty texels with a covered 8-neighbour. Rows get room for W columns each.
    """
    h, w = covered.shape
    start = np.empty(h, np.int64)
    count = np.zeros(h, np.int64)
    for y in range(h):
        start[y] = y * w
    cols = np.empty(h * w, np.int32)
    for y in prange(h):
        vert = np.zeros(w + 2, np.uint8)  # covered anywhere in rows y-1..y+1, with a 0 border
        lab = labels[y]
        here = covered[y]
        for x in range(w):
            lab[x] = 0 if here[x] else unset
            vert[x + 1] = here[x]
        if y > 0:
            above = covered[y - 1]
            for x in range(w):
                vert[x + 1] |= above[x]
        if y + 1 < h:
            below = covered[y + 1]
            for x in range(w):
                vert[x + 1] |= below[x]
        n = 0
        base = y * w
        for x in range(w):
            if (vert[x] | vert[x + 1] | vert[x + 2]) and not here[x]:
                cols[base + n] = x
                n += 1
        count[y] = n
    return start, count, cols


@njit(cache=True, nogil=True, inline="always")
def _label_row(labels, start, count, cols, k, y):
    lab = labels[y]
    s = start[y]
    for i in range(count[y]):
        lab[cols[s + i]] = k


@njit(cache=True, nogil=True, inline="always")
def _mean_of_filled(flat_out, flat_labels, h, w, c, y, x, k):
    """out[y, x] <- mean of the 8-neighbours with label < k (filled before ring k), fixed order; up to four channels.

    On the arrays' flat views with unsigned indices: no wraparound checks on each neighbour's index (Spot's
    2048² normal map, 16 rings: 28.1 -> 25.1 ms, median of 6, the same values bit for bit). The channels sum in
    float64 scalars: LLVM must keep an array's elements in memory, as `out` might alias them, and on that map
    summing into an array cost a third of the ring values' time (57 against 37 ms, the same sums in the same order).
    """
    y0 = y - 1 if y > 0 else y
    y1 = y + 1 if y + 1 < h else y
    x0 = x - 1 if x > 0 else x
    x1 = x + 1 if x + 1 < w else x
    uw = np.uint64(w)
    uc = np.uint64(c)
    a0 = a1 = a2 = a3 = 0.0
    n = 0
    for yy in range(y0, y1 + 1):
        row = np.uint64(yy) * uw
        for xx in range(x0, x1 + 1):
            p = row + np.uint64(xx)
            if flat_labels[p] < k:  # (y, x) itself is unset or k, never < k
                n += 1
                q = p * uc
                a0 += flat_out[q]
                if c > 1:
                    a1 += flat_out[q + np.uint64(1)]
                if c > 2:
                    a2 += flat_out[q + np.uint64(2)]
                if c > 3:
                    a3 += flat_out[q + np.uint64(3)]
    q = (np.uint64(y) * uw + np.uint64(x)) * uc
    flat_out[q] = a0 / n
    if c > 1:
        flat_out[q + np.uint64(1)] = a1 / n
    if c > 2:
        flat_out[q + np.uint64(2)] = a2 / n
    if c > 3:
        flat_out[q + np.uint64(3)] = a3 / n


@njit(cache=True, nogil=True, inline="always")
def _mean_of_filled_many(out, labels, y, x, k, acc):
    """_mean_of_filled for more than four channels, summed in `acc`. Plain 2-D indexing, no row views: a view
    costs reference counting per texel."""
    h, w, c = out.shape
    y0, y1 = max(y - 1, 0), min(y + 1, h - 1)
    x0, x1 = max(x - 1, 0), min(x + 1, w - 1)
    for ch in range(c):
        acc[ch] = 0.0
    n = 0
    for yy in range(y0, y1 + 1):
        for xx in range(x0, x1 + 1):
            if labels[yy, xx] < k:
                n += 1
                for ch in range(c):
                    acc[ch] += out[yy, xx, ch]
    for ch in range(c):
        out[y, x, ch] = acc[ch] / n


@njit(cache=True, nogil=True, inline="always")
def _fill_row(out, labels, start, count, cols, k, y, find_next, unset, nstart, ncount, ncols, acc):
    """Row y: values of its ring-k texels and, if find_next, its list of ring-(k+1) texels."""
    h, w, c = out.shape
    s = start[y]
    if c <= 4:
        flat_out = out.reshape(-1)  # C-contiguous: _output and pad make them so
        flat_labels = labels.reshape(-1)
        for i in range(count[y]):
            _mean_of_filled(flat_out, flat_labels, h, w, c, y, cols[s + i], k)
    else:
        for i in range(count[y]):
            _mean_of_filled_many(out, labels, y, cols[s + i], k, acc)
    if not find_next:
        return
    # Merge rows y-1, y, y+1 of ring k (each sorted): every ring-k column c makes c-1..c+1 a
    # candidate in row y. Starts arrive in order, so `done` (last column looked at) dedupes.
    lab = labels[y]
    i0 = start[y - 1] if y > 0 else 0
    e0 = i0 + count[y - 1] if y > 0 else 0
    i1 = start[y]
    e1 = i1 + count[y]
    i2 = start[y + 1] if y + 1 < h else 0
    e2 = i2 + count[y + 1] if y + 1 < h else 0
    big = w + 2
    done = -1
    base = nstart[y]
    n = 0
    while i0 < e0 or i1 < e1 or i2 < e2:
        c0 = cols[i0] if i0 < e0 else big
        c1 = cols[i1] if i1 < e1 else big
        c2 = cols[i2] if i2 < e2 else big
        if c0 <= c1 and c0 <= c2:
            col = c0
            i0 += 1
        elif c1 <= c2:
            col = c1
            i1 += 1
        else:
            col = c2
            i2 += 1
        x0 = max(col - 1, done + 1)
        x1 = min(col + 1, w - 1)
        for x in range(x0, x1 + 1):
            if lab[x] == unset:
                ncols[base + n] = x
                n += 1
        if x1 > done:
            done = x1
    ncount[y] = n


# One ring = a labelling pass, then a values-and-next-ring pass. Each pass has a parallel driver
# (prange over rows) and a serial one for rings too small to be worth waking the other thread.


@njit(cache=True, nogil=True, parallel=True)
def _label_ring_par(labels, start, count, cols, k, ylo, yhi):
    for y in prange(ylo, yhi):
        _label_row(labels, start, count, cols, k, y)


@njit(cache=True, nogil=True)
def _label_ring_seq(labels, start, count, cols, k, ylo, yhi):
    for y in range(ylo, yhi):
        _label_row(labels, start, count, cols, k, y)


@njit(cache=True, nogil=True, parallel=True)
def _fill_ring_par(out, labels, start, count, cols, k, ylo, yhi, find_next, unset, nstart, ncount, ncols):
    """Ring k's values (rows ylo..yhi-1) and, if find_next, ring k+1's lists (rows ylo-1..yhi)."""
    h = out.shape[0]
    rlo = max(0, ylo - 1) if find_next else ylo
    rhi = min(h, yhi + 1) if find_next else yhi
    for y in prange(rlo, rhi):
        acc = np.empty(out.shape[2], np.float64)
        _fill_row(out, labels, start, count, cols, k, y, find_next, unset, nstart, ncount, ncols, acc)


@njit(cache=True, nogil=True)
def _fill_ring_seq(out, labels, start, count, cols, k, ylo, yhi, find_next, unset, nstart, ncount, ncols):
    h = out.shape[0]
    rlo = max(0, ylo - 1) if find_next else ylo
    rhi = min(h, yhi + 1) if find_next else yhi
    acc = np.empty(out.shape[2], np.float64)
    for y in range(rlo, rhi):
        _fill_row(out, labels, start, count, cols, k, y, find_next, unset, nstart, ncount, ncols, acc)


@njit(cache=True, nogil=True)
def _next_room(count, ylo, yhi, w, h, nstart, ncount):
    """Room per row for ring k+1 (at most 3 candidates per ring-k texel in rows y-1..y+1, and w)."""
    total = 0
    for y in range(h):
        ncount[y] = 0
        nstart[y] = total
        if y < ylo - 1 or y > yhi:
            continue
        n = count[y]
        if y > 0:
            n += count[y - 1]
        if y + 1 < h:
            n += count[y + 1]
        total += min(w, 3 * n)
    return total


@njit(cache=True, nogil=True, parallel=True)
def _filled_mask(labels, unset):
    h, w = labels.shape
    out = np.empty((h, w), np.bool_)
    for y in prange(h):
        for x in range(w):
            out[y, x] = labels[y, x] != unset
    return out


def _row_span(count: np.ndarray):
    rows = np.flatnonzero(count)
    if rows.size == 0:
        return 0, 0
    return int(rows[0]), int(rows[-1]) + 1


def pad(values, covered, padding: int, *, inplace: bool = False):
    """Dilate the covered texels' values outward by `padding` rings (8-connected, "extend").

    values: float (H, W, C), the resolved per-texel values; covered: bool (H, W). Returns
    (values_out, filled): float32 (H, W, C) and bool (H, W), where filled = covered or reached by a
    ring. Texels farther than `padding` keep their input values. padding = 0 or an all-empty mask
    returns the values unchanged. inplace=True writes into `values` (which must then be C-contiguous
    float32) instead of a copy, which saves one pass over the map.
    """
    v, cov = _check(values, covered)
    if isinstance(padding, bool) or not isinstance(padding, (int, np.integer)) or padding < 0:
        raise ValueError(f"padding must be an integer >= 0, not {padding!r}")
    out = _output(v, inplace)
    h, w = cov.shape
    rings = min(int(padding), h + w)  # no empty texel is farther than max(H, W) - 1
    if rings == 0 or not cov.any():
        return out, cov.copy()
    label_type = np.uint8 if rings < 0xFF else np.uint16 if rings < 0xFFFF else np.uint32
    unset = label_type(np.iinfo(label_type).max)
    labels = np.empty((h, w), label_type)
    start, count, cols = _ring_one(cov, labels, unset)
    nstart = np.empty(h, np.int64)
    ncount = np.empty(h, np.int64)
    for k in range(1, rings + 1):
        ylo, yhi = _row_span(count)
        if ylo == yhi:
            break
        label_k = label_type(k)
        parallel = int(count.sum()) >= _PARALLEL_RING
        (_label_ring_par if parallel else _label_ring_seq)(labels, start, count, cols, label_k, ylo, yhi)
        find_next = k < rings
        if find_next:
            room = _next_room(count, ylo, yhi, w, h, nstart, ncount)
            ncols = np.empty(room, np.int32)
        else:
            ncols = cols  # unused
        fill_ring = _fill_ring_par if parallel else _fill_ring_seq
        fill_ring(out, labels, start, count, cols, label_k, ylo, yhi, find_next, unset, nstart, ncount, ncols)
        if not find_next:
            break
        start, nstart = nstart, start
        count, ncount = ncount, count
        cols = ncols
    return out, _filled_mask(labels, unset)


# --------------------------------------------------------------------------------------------
# fill_all kernels


@njit(cache=True, nogil=True, parallel=True)
def _nearest_in_column(covered, nearest):
    """nearest[y, x] <- row of the covered texel nearest to (y, x) in column x (upper on ties), -1 if none.

    Sweeps down then up the rows of strips of columns: each strip is a task, and the inner loop runs
    along the strip's part of a row with selects only, so it vectorises.
    """
    h, w = covered.shape
    far = np.int32(2 * h + 2)
    nstrips = (w + _STRIP - 1) // _STRIP
    for strip in prange(nstrips):
        x0 = strip * _STRIP
        x1 = min(w, x0 + _STRIP)
        m = x1 - x0
        last = np.full(m, -1, np.int32)
        for y in range(h):  # down: the nearest covered row at or above
            yy = np.int32(y)
            cov = covered[y, x0:x1]
            dst = nearest[y, x0:x1]
            for j in range(m):
                above = yy if cov[j] else last[j]
                last[j] = above
                dst[j] = above
        for j in range(m):
            last[j] = -1
        for y in range(h - 1, -1, -1):  # up: the nearest at or below, if strictly nearer
            yy = np.int32(y)
            cov = covered[y, x0:x1]
            dst = nearest[y, x0:x1]
            for j in range(m):
                below = yy if cov[j] else last[j]
                last[j] = below
                above = np.int32(dst[j])
                d_above = yy - above if above >= 0 else far
                d_below = below - yy if below >= 0 else far
                dst[j] = below if d_below < d_above else above


@njit(cache=True, nogil=True, parallel=True)
def _fill_from_nearest(out, covered, nearest):
    """Per row, the lower envelope of the columns' parabolas (x - s)^2 + g(s)^2 picks each texel's
    nearest covered texel (nearest[y, s], s); empty texels copy its value."""
    h, w, c = out.shape
    inf = np.int64(h + w)  # farther than any real texel: (h + w)^2 > (w - 1)^2 + (h - 1)^2
    ntasks = (h + _ROWS_PER_TASK - 1) // _ROWS_PER_TASK
    for task in prange(ntasks):
        g2 = np.empty(w, np.int64)
        site = np.empty(w, np.int64)
        begin = np.empty(w, np.int64)
        for y in range(task * _ROWS_PER_TASK, min(h, (task + 1) * _ROWS_PER_TASK)):
            near = nearest[y]
            for x in range(w):
                g = np.int64(y - near[x]) if near[x] >= 0 else inf
                g = g if g >= 0 else -g
                g2[x] = g * g
            # Build the envelope: site[q] owns columns begin[q] .. begin[q+1]-1.
            q = 0
            site[0] = 0
            begin[0] = 0
            for u in range(1, w):
                while q >= 0:
                    t = begin[q]
                    s = site[q]
                    if (t - s) * (t - s) + g2[s] > (t - u) * (t - u) + g2[u]:
                        q -= 1
                    else:
                        break
                if q < 0:
                    q = 0
                    site[0] = u
                else:
                    s = site[q]
                    # last column where s is at least as near as u (floor division; u > s)
                    sep = (u * u - s * s + g2[u] - g2[s]) // (2 * (u - s))
                    if sep + 1 < w:
                        q += 1
                        site[q] = u
                        begin[q] = sep + 1
            cov = covered[y]
            for x in range(w - 1, -1, -1):
                s = site[q]
                if not cov[x]:
                    sy = near[s]
                    for ch in range(c):
                        out[y, x, ch] = out[sy, s, ch]
                if x == begin[q]:
                    q -= 1


def fill_all(values, covered, *, inplace: bool = False):
    """Give every empty texel the value of its nearest covered texel (Euclidean; see the module doc).

    values: float (H, W, C); covered: bool (H, W). Returns float32 (H, W, C); covered texels are
    unchanged. An all-empty mask returns the values unchanged. inplace=True writes into `values`.
    """
    v, cov = _check(values, covered)
    out = _output(v, inplace)
    if not cov.any() or cov.all():
        return out
    h, w = cov.shape
    nearest = np.empty((h, w), np.int16 if h <= np.iinfo(np.int16).max else np.int32)
    _nearest_in_column(cov, nearest)
    _fill_from_nearest(out, cov, nearest)
    return out
