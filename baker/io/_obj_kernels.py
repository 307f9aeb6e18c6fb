"""numba kernels behind baker.io.obj's fast path: one scan of the file's bytes, then a parallel parse.

Kept apart from baker.io.obj (imported only when an OBJ is read), as baker._mesh_kernels is kept apart from
baker.mesh. The file is cut into chunks of whole lines; `count_lines` counts each chunk's lines of every kind
(and face corners), the exclusive prefix sums of those counts say where each chunk writes, and `parse_lines`
parses every chunk into its own ranges of the output arrays: no two chunks write the same element, so the
result does not depend on the number of threads or on their timing.

The kernels read a strict subset of OBJ: anything else (a token that is not a plain decimal number, a face
corner that is not `v`, `v/vt`, `v//vn` or `v/vt/vn`, an index out of range, too few or too many numbers on a
line, ...) makes `parse_lines` report failure, and baker.io.obj reads the file with its Python reader, which
either reads it or names the problem with the file and line. The kernels never explain errors themselves.

Numbers: a token `[+-]digits[.digits][(e|E)[+-]digits]` (digits on at least one side of the dot) whose value
m * 10**e has an integer m <= 2**53 and -22 <= e <= 22 (or e up to 37 where m * 10**(e - 22) stays <= 2**53) is
computed as one IEEE multiplication or division of two exactly representable doubles, which rounds the exact
decimal value correctly, as Python's float() does. Every other number (more than 15 or 16 significant digits,
large exponents, subnormals) is a "slow" token: the kernel leaves NaN in its place, and `collect_slow` copies
those tokens out so that numpy's parser (the same correctly rounded conversion as float()) reads them.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

# line kinds, as baker.io.obj classifies them
SKIP, V, VT, VN, F, CTRL = 0, 1, 2, 3, 4, 5

# columns of count_lines' per-chunk table
C_LINES, C_V, C_VT, C_VN, C_F, C_CORNERS, C_CTRL, C_SLASHES, C_FLAG = range(9)
N_COUNTS = 9
# columns of parse_lines' per-chunk result
R_STATUS, R_SLOW, R_SLOW_BYTES, R_WITH_VT, R_WITH_VN, R_MAX_V = range(6)
N_RESULTS = 6
# parse_lines' status codes (0: the chunk was read)
OK, BAD_NUMBER, BAD_COUNT, BAD_CORNER, BAD_INDEX, BAD_LAYOUT = range(6)
# destination arrays of slow tokens
D_POS, D_EXT, D_UV, D_NRM = range(4)

_POW10 = np.array([float(10**k) for k in range(23)])  # 1e0 .. 1e22: exact doubles (10**22 < 2**53 * 2**22)
_POW10_INT = np.array([10**k for k in range(16)], np.int64)
_MAX_EXACT = 2**53
_MAX_DIGITS = 18  # significant digits that surely fit in an int64 mantissa (10**18 - 1 < 2**63)

# what _parse_float returns as its first value: an exact value, a valid number left to numpy, not a number
NUM, SLOW, BAD = 0, 1, 2
_NUM, _SLOW, _BAD = NUM, SLOW, BAD


@njit(cache=True, nogil=True)
def _line_kind(buf, q):
    """Kind of the line whose first non-space byte is at q (buf ends with a newline, so q + 2 is read only
    where bytes q and q + 1 are not the newline)."""
    c0 = buf[q]
    if c0 == 10 or c0 == 35:  # blank line, comment
        return SKIP
    c1 = buf[q + 1]
    if c0 == 118:  # v
        if c1 == 32:
            return V
        if c1 == 116 or c1 == 110:
            if buf[q + 2] == 32:
                return VT if c1 == 116 else VN
        return CTRL
    if c0 == 102 and c1 == 32:  # f
        return F
    if (c0 == 115 or c0 == 108 or c0 == 112) and (c1 == 32 or c1 == 10):  # s, l, p
        return SKIP
    return CTRL


@njit(cache=True, nogil=True)
def _count_chunk(buf, start, end, out):
    lines = nv = nvt = nvn = nf = corners = nctrl = slashes = flag = 0
    p = start
    while p < end:
        q = p
        while buf[q] == 32:
            q += 1
        kind = _line_kind(buf, q)
        if kind == F:
            q += 1
            gap = True
            while True:
                b = buf[q]
                if b == 10 or b == 35:
                    break
                if b == 32:
                    gap = True
                else:
                    if gap:
                        corners += 1
                        gap = False
                    if b == 47:
                        slashes += 1
                q += 1
            nf += 1
        elif kind == V:
            nv += 1
        elif kind == VT:
            nvt += 1
        elif kind == VN:
            nvn += 1
        elif kind == CTRL:
            nctrl += 1
        # the rest of the line; bytes that baker.io.obj's _normalise would change raise the flag
        while True:
            b = buf[q]
            if b < 14:
                if b == 10:
                    break
                if b == 9 or b == 11 or b == 12 or b == 13:
                    flag = 1
            elif b == 92 and buf[q + 1] == 10:
                flag = 1
            q += 1
        lines += 1
        p = q + 1
    out[C_LINES] = lines
    out[C_V] = nv
    out[C_VT] = nvt
    out[C_VN] = nvn
    out[C_F] = nf
    out[C_CORNERS] = corners
    out[C_CTRL] = nctrl
    out[C_SLASHES] = slashes
    out[C_FLAG] = flag


@njit(cache=True, nogil=True, parallel=True)
def _count_lines(buf, bounds, counts):
    for c in prange(len(bounds) - 1):
        _count_chunk(buf, bounds[c], bounds[c + 1], counts[c])


@njit(cache=True, nogil=True)
def _parse_float(buf, q):
    """(kind, value, end) of the number token at q: kind _NUM (value exact), _SLOW (a valid number that this
    parser does not convert; value NaN) or _BAD (not a plain decimal number). end: the first byte after it.

    The common token (at most 18 digits, no exponent beyond what the tables cover) in one loop; every other
    token goes to _parse_float_digits, which also reads long runs of zeros."""
    t0 = q
    neg = False
    b = buf[q]
    if b == 45:
        neg = True
        q += 1
    elif b == 43:
        q += 1
    m = 0
    nd = 0
    while True:
        d = np.int64(buf[q]) - 48
        if d < 0 or d > 9:
            break
        m = m * 10 + d
        nd += 1
        q += 1
    fd = 0
    if buf[q] == 46:
        q += 1
        while True:
            d = np.int64(buf[q]) - 48
            if d < 0 or d > 9:
                break
            m = m * 10 + d
            fd += 1
            q += 1
    b = buf[q]
    if nd + fd == 0 or nd + fd > _MAX_DIGITS or b == 101 or b == 69:
        return _parse_float_digits(buf, t0)
    if m == 0:
        return _NUM, (-0.0 if neg else 0.0), q
    if m > _MAX_EXACT or fd > 22:
        return _parse_float_digits(buf, t0)
    x = np.float64(m)
    if fd > 0:
        x = x / _POW10[fd]
    return _NUM, (-x if neg else x), q


@njit(cache=True, nogil=True, inline="always")
def _digit_run(buf, q, m, nd, pz, digits, many):
    """Read the run of decimal digits at buf[q] into the significand state of _parse_float_digits: m and its
    digit count nd, the trailing zeros pz not yet multiplied in, all digits seen, and `many` once m would pass
    _MAX_DIGITS. Returns the state and the position after the run."""
    while True:
        d = np.int64(buf[q]) - 48
        if d < 0 or d > 9:
            break
        digits += 1
        if d == 0:
            if nd > 0:
                pz += 1
        elif nd + pz + 1 > _MAX_DIGITS:
            many = True
        else:
            while pz > 0:
                m *= 10
                pz -= 1
                nd += 1
            m = m * 10 + d
            nd += 1
        q += 1
    return q, m, nd, pz, digits, many


@njit(cache=True, nogil=True)
def _parse_float_digits(buf, q):
    """_parse_float for every token: significant digits counted without leading and trailing zeros, exponents."""
    neg = False
    b = buf[q]
    if b == 45:
        neg = True
        q += 1
    elif b == 43:
        q += 1
    m = 0  # significant digits so far, without the trailing zeros counted in pz
    nd = 0  # digits in m
    pz = 0  # zeros after the last nonzero digit, not yet multiplied into m
    fd = 0  # digits after the dot
    digits = 0
    many = False
    q, m, nd, pz, digits, many = _digit_run(buf, q, m, nd, pz, digits, many)
    if buf[q] == 46:
        q += 1
        before = digits
        q, m, nd, pz, digits, many = _digit_run(buf, q, m, nd, pz, digits, many)
        fd = digits - before
    if digits == 0:
        return _BAD, np.nan, q
    e = 0
    b = buf[q]
    if b == 101 or b == 69:
        q += 1
        eneg = False
        b = buf[q]
        if b == 45:
            eneg = True
            q += 1
        elif b == 43:
            q += 1
        ed = 0
        while True:
            d = np.int64(buf[q]) - 48
            if d < 0 or d > 9:
                break
            if e < 100000:
                e = e * 10 + d
            ed += 1
            q += 1
        if ed == 0:
            return _BAD, np.nan, q
        if eneg:
            e = -e
    if m == 0 and not many:
        return _NUM, (-0.0 if neg else 0.0), q
    if many or m > _MAX_EXACT:
        return _SLOW, np.nan, q
    e10 = e - fd + pz
    if 0 <= e10 and e10 <= 22:
        x = np.float64(m) * _POW10[e10]
    elif -22 <= e10 and e10 < 0:
        x = np.float64(m) / _POW10[-e10]
    elif 22 < e10 and e10 <= 22 + 15 and m <= _MAX_EXACT // _POW10_INT[e10 - 22]:
        x = np.float64(m * _POW10_INT[e10 - 22]) * _POW10[22]
    else:
        return _SLOW, np.nan, q
    return _NUM, (-x if neg else x), q


@njit(cache=True, nogil=True)
def _parse_index(buf, q):
    """(ok, value, end) of an OBJ index token `[-]digits` (at most 18 digits) at q."""
    neg = False
    if buf[q] == 45:
        neg = True
        q += 1
    val = 0
    nd = 0
    while True:
        d = np.int64(buf[q]) - 48
        if d < 0 or d > 9:
            break
        if nd == 18:
            return False, 0, q
        val = val * 10 + d
        nd += 1
        q += 1
    if nd == 0:
        return False, 0, q
    return True, (-val if neg else val), q


@njit(cache=True, nogil=True)
def _resolve(raw, before, total):
    """0-based index of an OBJ index (1-based; negative: relative to the `before` entries above the line),
    or -1 where it is 0 or out of range."""
    if raw > 0:
        return raw - 1 if raw <= total else -1
    if raw < 0:
        i = before + raw
        return i if i >= 0 else -1
    return -1


@njit(cache=True, nogil=True)
def _end_of_token(b):
    return b == 32 or b == 10 or b == 35


@njit(cache=True, nogil=True)
def _numbers(buf, q, tmp, most, keep):
    """The numbers of a data line from q into tmp: (status, count, slow tokens among the first `keep`, their bytes
    with a separator each, q at the line's end or comment). More than `most` numbers: BAD_COUNT."""
    n = 0
    slow = 0
    slow_bytes = 0
    while True:
        while buf[q] == 32:
            q += 1
        b = buf[q]
        if b == 10 or b == 35:
            break
        if n == most:
            return BAD_COUNT, n, slow, slow_bytes, q
        t0 = q
        what, x, q = _parse_float(buf, q)
        if what == _BAD or not _end_of_token(buf[q]):
            return BAD_NUMBER, n, slow, slow_bytes, q
        if what == _SLOW and n < keep:
            slow += 1
            slow_bytes += q - t0 + 1
        tmp[n] = x
        n += 1
    return OK, n, slow, slow_bytes, q


@njit(cache=True, nogil=True)
def _parse_chunk(buf, start, end, base, count, totals, pos, ext, vcount, uv, nrm, cv, cvt, cvn, fcount, fline,
                 ctrl, out):
    """Parse the whole lines buf[start:end]; `base` holds the chunk's first line number and first output row of
    every kind, `count` what count_lines found in it (count_lines' columns). Writes out[R_STATUS] and the other
    R_ columns. Rows are written only inside the chunk's own ranges."""
    line = base[C_LINES]
    iv = base[C_V]
    ivt = base[C_VT]
    ivn = base[C_VN]
    i_f = base[C_F]
    k = base[C_CORNERS]
    ictrl = base[C_CTRL]
    v_end = min(iv + count[C_V], len(pos))
    vt_end = min(ivt + count[C_VT], len(uv))
    vn_end = min(ivn + count[C_VN], len(nrm))
    f_end = min(i_f + count[C_F], len(fcount))
    k_end = min(k + count[C_CORNERS], len(cv))
    ctrl_end = min(ictrl + count[C_CTRL], len(ctrl))
    total_v = totals[C_V]
    total_vt = totals[C_VT]
    total_vn = totals[C_VN]
    slashed = len(cvt) == len(cv)
    status = OK
    slow = 0
    slow_bytes = 0
    with_vt = 0
    with_vn = 0
    max_v = 0
    tmp = np.empty(8)
    p = start
    while p < end and status == OK:
        q = p
        while buf[q] == 32:
            q += 1
        kind = _line_kind(buf, q)
        if kind == V:
            if iv >= v_end:
                status = BAD_LAYOUT
                break
            st, n, ns, nb, q = _numbers(buf, q + 2, tmp, 7, 7)
            if st != OK or n < 3:
                status = BAD_COUNT if st == OK else st
                break
            pos[iv, 0] = tmp[0]
            pos[iv, 1] = tmp[1]
            pos[iv, 2] = tmp[2]
            for j in range(3, n):
                ext[iv, j - 3] = tmp[j]
            vcount[iv] = n
            if n > max_v:
                max_v = n
            slow += ns
            slow_bytes += nb
            iv += 1
        elif kind == VT:
            if ivt >= vt_end:
                status = BAD_LAYOUT
                break
            st, n, ns, nb, q = _numbers(buf, q + 3, tmp, 3, 2)  # w is checked, not kept
            if st != OK or n < 1:
                status = BAD_COUNT if st == OK else st
                break
            uv[ivt, 0] = tmp[0]
            uv[ivt, 1] = tmp[1] if n > 1 else 0.0
            slow += ns
            slow_bytes += nb
            ivt += 1
        elif kind == VN:
            if ivn >= vn_end:
                status = BAD_LAYOUT
                break
            st, n, ns, nb, q = _numbers(buf, q + 3, tmp, 3, 3)
            if st != OK or n != 3:
                status = BAD_COUNT if st == OK else st
                break
            nrm[ivn, 0] = tmp[0]
            nrm[ivn, 1] = tmp[1]
            nrm[ivn, 2] = tmp[2]
            slow += ns
            slow_bytes += nb
            ivn += 1
        elif kind == F:
            if i_f >= f_end:
                status = BAD_LAYOUT
                break
            q += 2
            n = 0
            while True:
                while buf[q] == 32:
                    q += 1
                b = buf[q]
                if b == 10 or b == 35:
                    break
                if k >= k_end:
                    status = BAD_LAYOUT
                    break
                ok, rv, q = _parse_index(buf, q)
                if not ok:
                    status = BAD_CORNER
                    break
                rt = 0
                rn = 0
                has_t = False
                has_n = False
                if buf[q] == 47:
                    q += 1
                    if buf[q] == 47:
                        has_n = True
                        ok, rn, q = _parse_index(buf, q + 1)
                    else:
                        has_t = True
                        ok, rt, q = _parse_index(buf, q)
                        if ok and buf[q] == 47:
                            has_n = True
                            ok, rn, q = _parse_index(buf, q + 1)
                    if not ok:
                        status = BAD_CORNER
                        break
                if not _end_of_token(buf[q]):
                    status = BAD_CORNER
                    break
                iv_k = _resolve(rv, iv, total_v)
                if iv_k < 0:
                    status = BAD_INDEX
                    break
                cv[k] = iv_k
                if (has_t or has_n) and not slashed:
                    status = BAD_LAYOUT
                    break
                if slashed:
                    cvt[k] = -1
                    cvn[k] = -1
                    if has_t:
                        it = _resolve(rt, ivt, total_vt)
                        if it < 0:
                            status = BAD_INDEX
                            break
                        cvt[k] = it
                        with_vt += 1
                    if has_n:
                        i_n = _resolve(rn, ivn, total_vn)
                        if i_n < 0:
                            status = BAD_INDEX
                            break
                        cvn[k] = i_n
                        with_vn += 1
                k += 1
                n += 1
            if status != OK:
                break
            if n < 3:
                status = BAD_COUNT
                break
            fcount[i_f] = n
            fline[i_f] = line
            i_f += 1
        elif kind == CTRL:
            if ictrl >= ctrl_end:
                status = BAD_LAYOUT
                break
            ctrl[ictrl, 0] = line
            ctrl[ictrl, 1] = q
        while buf[q] != 10:
            q += 1
        if kind == CTRL:
            ctrl[ictrl, 2] = q
            ictrl += 1
        line += 1
        p = q + 1
    if status == OK and not (iv == v_end and ivt == vt_end and ivn == vn_end and i_f == f_end and k == k_end
                             and ictrl == ctrl_end and line == base[C_LINES] + count[C_LINES]):
        status = BAD_LAYOUT
    out[R_STATUS] = status
    out[R_SLOW] = slow
    out[R_SLOW_BYTES] = slow_bytes
    out[R_WITH_VT] = with_vt
    out[R_WITH_VN] = with_vn
    out[R_MAX_V] = max_v


@njit(cache=True, nogil=True, parallel=True)
def _parse_lines(buf, bounds, base, counts, totals, pos, ext, vcount, uv, nrm, cv, cvt, cvn, fcount, fline, ctrl,
                 res):
    for c in prange(len(bounds) - 1):
        _parse_chunk(buf, bounds[c], bounds[c + 1], base[c], counts[c], totals, pos, ext, vcount, uv, nrm, cv, cvt, cvn,
                     fcount, fline, ctrl, res[c])


@njit(cache=True, nogil=True)
def _collect_chunk(buf, start, end, base, tok, t, dkind, didx, j):
    """Copy the slow tokens of buf[start:end] into tok from byte t (each followed by a space) and their
    destinations into dkind/didx from j. The chunk was parsed without error."""
    iv = base[C_V]
    ivt = base[C_VT]
    ivn = base[C_VN]
    p = start
    while p < end:
        q = p
        while buf[q] == 32:
            q += 1
        kind = _line_kind(buf, q)
        if kind == V or kind == VT or kind == VN:
            q += 2 if kind == V else 3
            n = 0
            while True:
                while buf[q] == 32:
                    q += 1
                b = buf[q]
                if b == 10 or b == 35:
                    break
                t0 = q
                what, x, q = _parse_float(buf, q)
                if what == _SLOW and (kind != VT or n < 2):
                    for i in range(t0, q):
                        tok[t] = buf[i]
                        t += 1
                    tok[t] = 32
                    t += 1
                    if kind == V:
                        if n < 3:
                            dkind[j] = D_POS
                            didx[j] = iv * 3 + n
                        else:
                            dkind[j] = D_EXT
                            didx[j] = iv * 4 + n - 3
                    elif kind == VT:
                        dkind[j] = D_UV
                        didx[j] = ivt * 2 + n
                    else:
                        dkind[j] = D_NRM
                        didx[j] = ivn * 3 + n
                    j += 1
                n += 1
            if kind == V:
                iv += 1
            elif kind == VT:
                ivt += 1
            else:
                ivn += 1
        while buf[q] != 10:
            q += 1
        p = q + 1


@njit(cache=True, nogil=True, parallel=True)
def _collect_slow(buf, bounds, base, todo, tok_at, dest_at, tok, dkind, didx):
    for i in prange(len(todo)):
        c = todo[i]
        _collect_chunk(buf, bounds[c], bounds[c + 1], base[c], tok, tok_at[i], dkind, didx, dest_at[i])


@njit(cache=True, nogil=True)
def _parse_tokens(buf, kinds, values):
    q = 0
    i = 0
    while i < len(kinds):
        what, x, q = _parse_float(buf, q)
        if buf[q] != 32 and buf[q] != 10:
            what = _BAD
        kinds[i] = what
        values[i] = x
        while buf[q] != 32 and buf[q] != 10:
            q += 1
        q += 1
        i += 1


# ----------------------------------------------------------------------------- checked entry points

def parse_numbers(tokens: list[bytes]) -> tuple[np.ndarray, np.ndarray]:
    """What the line parser makes of each token: (kind NUM / SLOW / BAD, value; NaN unless NUM). For tests."""
    for t in tokens:
        if not t or b" " in t or b"\n" in t:
            raise ValueError(f"not a token: {t!r}")
    buf = np.frombuffer(b" ".join(tokens) + b"\n", np.uint8)
    kinds = np.empty(len(tokens), np.int64)
    values = np.empty(len(tokens))
    _parse_tokens(buf, kinds, values)
    return kinds, values


def _check_buffer(buf, bounds):
    if not (isinstance(buf, np.ndarray) and buf.dtype == np.uint8 and buf.ndim == 1 and buf.flags.c_contiguous):
        raise ValueError("buf must be a contiguous uint8 array")
    if len(buf) == 0 or buf[-1] != 10:
        raise ValueError("buf must end with a newline")
    if not (isinstance(bounds, np.ndarray) and bounds.dtype == np.int64 and bounds.ndim == 1 and len(bounds) >= 2):
        raise ValueError("bounds must be an int64 array of at least 2 chunk boundaries")
    if bounds[0] != 0 or bounds[-1] != len(buf) or (np.diff(bounds) < 0).any():
        raise ValueError("bounds must rise from 0 to len(buf)")
    inner = bounds[1:-1]
    inner = inner[(inner > 0) & (inner < len(buf))]
    if (buf[inner - 1] != 10).any():
        raise ValueError("every chunk must start at the start of a line")


@njit(cache=True, nogil=True)
def _chunk_bounds(buf, out):
    n = len(buf)
    chunks = len(out) - 1
    out[0] = 0
    for c in range(1, chunks):
        p = c * n // chunks
        while p < n and buf[p] != 10:
            p += 1
        out[c] = n if p >= n else max(p + 1, out[c - 1])
    out[chunks] = n


def chunk_bounds(buf: np.ndarray, chunks: int) -> np.ndarray:
    """Boundaries of `chunks` runs of whole lines of about equal size (buf ends with a newline)."""
    if not (isinstance(buf, np.ndarray) and buf.dtype == np.uint8 and buf.ndim == 1):
        raise ValueError("buf must be a uint8 array")
    if chunks < 1:
        raise ValueError("at least one chunk")
    out = np.empty(chunks + 1, np.int64)
    _chunk_bounds(buf, out)
    return out


def count_lines(buf: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """Per chunk (buf[bounds[c]:bounds[c + 1]]): lines, v, vt, vn, f lines, face corners, other statements,
    slashes in faces, and whether a byte that _normalise changes is present (C_ columns)."""
    _check_buffer(buf, bounds)
    counts = np.zeros((len(bounds) - 1, N_COUNTS), np.int64)
    _count_lines(buf, bounds, counts)
    return counts


def parse_lines(buf: np.ndarray, bounds: np.ndarray, counts: np.ndarray):
    """Parse every chunk counted by count_lines. Returns (arrays, per-chunk results, exclusive prefix sums):
    arrays is a dict of pos (V, 3), ext (V, 4: the 4th to 7th numbers of `v` lines, written where present),
    vcount (V,), uv (VT, 2), nrm (VN, 3), cv / cvt / cvn (corners: 0-based indices, -1 = none; cvt and cvn
    are empty when no face has a slash), fcount (F,), fline (F,: 0-based line numbers), ctrl (S, 3: line
    number, first and end byte of each other statement)."""
    _check_buffer(buf, bounds)
    if not (isinstance(counts, np.ndarray) and counts.dtype == np.int64 and counts.shape == (len(bounds) - 1, N_COUNTS)):
        raise ValueError("counts must be count_lines' table for these bounds")
    if not (counts >= 0).all():
        raise ValueError("counts must not be negative")
    base = np.zeros_like(counts)
    np.cumsum(counts[:-1], axis=0, out=base[1:])
    totals = counts.sum(axis=0)
    nv, nvt, nvn, nf, nk, nctrl = (int(totals[c]) for c in (C_V, C_VT, C_VN, C_F, C_CORNERS, C_CTRL))
    nslot = nk if totals[C_SLASHES] > 0 else 0
    a = {
        "pos": np.empty((nv, 3)), "ext": np.empty((nv, 4)), "vcount": np.empty(nv, np.int8),
        "uv": np.empty((nvt, 2)), "nrm": np.empty((nvn, 3)),
        "cv": np.empty(nk, np.int64), "cvt": np.empty(nslot, np.int64), "cvn": np.empty(nslot, np.int64),
        "fcount": np.empty(nf, np.int64), "fline": np.empty(nf, np.int64), "ctrl": np.empty((nctrl, 3), np.int64),
    }
    res = np.zeros((len(counts), N_RESULTS), np.int64)
    _parse_lines(buf, bounds, base, counts, totals, a["pos"], a["ext"], a["vcount"], a["uv"], a["nrm"], a["cv"], a["cvt"],
                 a["cvn"], a["fcount"], a["fline"], a["ctrl"], res)
    return a, res, base


def collect_slow(buf: np.ndarray, bounds: np.ndarray, base: np.ndarray, res: np.ndarray):
    """The slow tokens of chunks that parse_lines read: (bytes of the tokens, each followed by a space;
    destination array (D_ codes); flat index into it), in file order."""
    _check_buffer(buf, bounds)
    if not (isinstance(res, np.ndarray) and res.dtype == np.int64 and res.shape == (len(bounds) - 1, N_RESULTS)):
        raise ValueError("res must be parse_lines' result for these bounds")
    if (res[:, R_STATUS] != OK).any() or (res[:, R_SLOW] < 0).any() or (res[:, R_SLOW_BYTES] < 0).any():
        raise ValueError("every chunk must have been read")
    if not (isinstance(base, np.ndarray) and base.dtype == np.int64 and base.shape == (len(bounds) - 1, N_COUNTS)):
        raise ValueError("base must be parse_lines' prefix sums")
    todo = np.flatnonzero(res[:, R_SLOW] > 0).astype(np.int64)
    nbytes = res[todo, R_SLOW_BYTES]
    ntok = res[todo, R_SLOW]
    tok_at = np.zeros(len(todo), np.int64)
    np.cumsum(nbytes[:-1], out=tok_at[1:])
    dest_at = np.zeros(len(todo), np.int64)
    np.cumsum(ntok[:-1], out=dest_at[1:])
    tok = np.empty(int(nbytes.sum()), np.uint8)
    dkind = np.empty(int(ntok.sum()), np.int8)
    didx = np.empty(int(ntok.sum()), np.int64)
    _collect_slow(buf, bounds, base, todo, tok_at, dest_at, tok, dkind, didx)
    return tok, dkind, didx
