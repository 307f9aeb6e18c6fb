"""Per-sample values at the hit: the high-poly normal, in object space or in the low mesh's tangent frame.

Tangent space follows what glTF and Blender decode with: interpolate the corner tangent and normal without
renormalising, B = sign · cross(N, T) per sample (or the interpolated per-vertex bitangent), and solve with the
exact inverse of [T B N], then normalise.

With one sample per texel fragment each sample is shaded (`shade_normals`). With several, each (low triangle,
texel) group of samples is summed and shaded once (`shade_groups`): the unit high normals summed in object
space, encoded at the group's centroid.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import get_num_threads, njit, prange

from .tangents import _bitangent_one, _encode_one, _encode_one32

SPACES = {"object": 0, "tangent": 1}


_BLOCK = 256  # samples per block: gathered without branches, then solved in loops that vectorise (measured 1.4x)


@njit(cache=True, nogil=True, inline="always")
def _blend(a, i, b0, b1, b2):
    """Barycentric blend of a[i]'s three corner rows (indexed in place: a view here measured slower)."""
    return (b0 * a[i, 0, 0] + b1 * a[i, 1, 0] + b2 * a[i, 2, 0],
            b0 * a[i, 0, 1] + b1 * a[i, 1, 1] + b2 * a[i, 2, 1],
            b0 * a[i, 0, 2] + b1 * a[i, 1, 2] + b2 * a[i, 2, 2])


@njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def _shade_normals(hit_tri, hit_bary, frag_tri, frag_bary, high_nrm, low_nrm, low_tan, low_sign, space,
                   per_vertex_bitangent, green_down, values):
    n = hit_tri.shape[0]
    if high_nrm.shape[0] == 0:  # nothing can have been hit (the gathers below read triangle 0 for misses)
        values[:n] = 0.0
        return
    flip = -1.0 if green_down and space == 1 else 1.0
    one = np.float32(1.0)
    flat_fb = frag_bary.reshape(-1)  # indexed [f, 0], the runtime row length kept the loop from vectorising
    for k in prange((n + _BLOCK - 1) // _BLOCK):
        a = k * _BLOCK
        m = min(_BLOCK, n - a)
        # rows of hn: the high normal (0-2) and the weight (3): 0 for a miss or a high normal without length;
        # of g, the low frame: tangent (0-2), bitangent sign (3), normal (4-6). The frame and the solve are in
        # float32, twice the lanes (8.4 against 10.3 ns a sample); the high normal is blended in float64, as
        # object space stores it.
        hn = np.empty((4, _BLOCK))
        g = np.empty((7, _BLOCK), np.float32)
        for r in range(m):
            f = a + r
            h = max(hit_tri[f], 0)
            c1 = np.float64(hit_bary[f, 0])
            c2 = np.float64(hit_bary[f, 1])
            vx, vy, vz = _blend(high_nrm, h, 1.0 - c1 - c2, c1, c2)
            hn[0, r], hn[1, r], hn[2, r] = vx, vy, vz
            hn[3, r] = 1.0 if (hit_tri[f] >= 0) & (vx * vx + vy * vy + vz * vz > 0.0) else 0.0
        if space == 1:  # the low frame, run by run of samples of one low triangle, its corners then scalars: that
            # loop vectorises (gathered sample by sample: 17.1 against 10.5 ms CPU time per 1M samples, the same frames)
            r = 0
            while r < m:
                t = frag_tri[a + r]
                e = r + 1
                while e < m and frag_tri[a + e] == t:
                    e += 1
                t0x, t0y, t0z = low_tan[t, 0, 0], low_tan[t, 0, 1], low_tan[t, 0, 2]
                t1x, t1y, t1z = low_tan[t, 1, 0], low_tan[t, 1, 1], low_tan[t, 1, 2]
                t2x, t2y, t2z = low_tan[t, 2, 0], low_tan[t, 2, 1], low_tan[t, 2, 2]
                m0x, m0y, m0z = low_nrm[t, 0, 0], low_nrm[t, 0, 1], low_nrm[t, 0, 2]
                m1x, m1y, m1z = low_nrm[t, 1, 0], low_nrm[t, 1, 1], low_nrm[t, 1, 2]
                m2x, m2y, m2z = low_nrm[t, 2, 0], low_nrm[t, 2, 1], low_nrm[t, 2, 2]
                sg = low_sign[t, 0]
                base = np.uint64(a)
                for q0 in range(r, e):
                    q = np.uint64(q0)
                    b1 = flat_fb[np.uint64(2) * (base + q)]
                    b2 = flat_fb[np.uint64(2) * (base + q) + np.uint64(1)]
                    b0 = one - b1 - b2
                    g[0, q] = b0 * t0x + b1 * t1x + b2 * t2x
                    g[1, q] = b0 * t0y + b1 * t1y + b2 * t2y
                    g[2, q] = b0 * t0z + b1 * t1z + b2 * t2z
                    g[4, q] = b0 * m0x + b1 * m1x + b2 * m2x
                    g[5, q] = b0 * m0y + b1 * m1y + b2 * m2y
                    g[6, q] = b0 * m0z + b1 * m1z + b2 * m2z
                    g[3, q] = sg
                r = e
        if space == 0:
            for r in range(m):
                l2 = hn[0, r] * hn[0, r] + hn[1, r] * hn[1, r] + hn[2, r] * hn[2, r]
                inv = 1.0 / math.sqrt(l2) if hn[3, r] > 0.0 else 0.0
                hn[0, r] *= inv
                hn[1, r] *= inv
                hn[2, r] *= inv
        elif per_vertex_bitangent:
            for r in range(m):
                t = frag_tri[a + r]
                b1 = frag_bary[a + r, 0]
                b2 = frag_bary[a + r, 1]
                bx = by = bz = np.float32(0.0)
                for j, w in ((0, one - b1 - b2), (1, b1), (2, b2)):
                    cx, cy, cz = _bitangent_one(low_sign[t, j], low_tan[t, j, 0], low_tan[t, j, 1], low_tan[t, j, 2],
                                                low_nrm[t, j, 0], low_nrm[t, j, 1], low_nrm[t, j, 2])
                    bx += w * cx
                    by += w * cy
                    bz += w * cz
                # _encode_one normalises its result whatever the length of v: 8% off, Spot bit for bit the same
                hn[0, r], hn[1, r], hn[2, r] = _encode_one32(hn[0, r], hn[1, r], hn[2, r], g[0, r], g[1, r], g[2, r],
                                                             bx, by, bz, g[4, r], g[5, r], g[6, r])
        else:
            for r in range(m):
                tx, ty, tz, nx, ny, nz = g[0, r], g[1, r], g[2, r], g[4, r], g[5, r], g[6, r]
                bx, by, bz = _bitangent_one(g[3, r], tx, ty, tz, nx, ny, nz)
                hn[0, r], hn[1, r], hn[2, r] = _encode_one32(hn[0, r], hn[1, r], hn[2, r], tx, ty, tz, bx, by, bz,
                                                             nx, ny, nz)
        for r in range(m):
            w = hn[3, r] > 0.0  # a select, not a product: a NaN normal of weight 0 must not reach the buffer
            values[a + r, 0] = hn[0, r] if w else 0.0
            values[a + r, 1] = hn[1, r] * flip if w else 0.0
            values[a + r, 2] = hn[2, r] if w else 0.0
            values[a + r, 3] = 1.0 if w else 0.0


def shade_normals(hit_tri, hit_bary, frags, high_normals, low_normals, low_tangents, low_signs, space: str,
                  per_vertex_bitangent: bool, green_up: bool, values: np.ndarray) -> None:
    """Write each sample's normal into values[:, 0:3] and its hit weight (1 or 0) into values[:, 3]."""
    _shade_normals(hit_tri, hit_bary, frags.triangle, np.ascontiguousarray(frags.bary), high_normals, low_normals,
                   low_tangents, low_signs, SPACES[space], bool(per_vertex_bitangent), not green_up, values)


# Supersampled bakes: each (low triangle, texel) group of samples is summed first and shaded once, at the
# centroid of its samples. The high normals are averaged in object space, which needs no frame (the tangent
# frame turns across one texel by far less than a 16-bit step), and accumulate then adds one row per group,
# not per sample: a 16-sample Spot 2048² bake (39.1M samples, 2.6M groups) measured shading 0.35 -> 0.32 s and
# accumulation 0.15 -> 0.02 s.
_G_NORMAL, _G_HIT, _G_AREA, _G_BARY, _G_AUX = 0, 3, 4, 5, 7  # columns of a group's running sums


@dataclass
class TexelGroups:
    """What `accumulate` adds for a supersampled bake: one row per (low triangle, texel), -1 for an unused slot."""
    texel: np.ndarray  # (G,) int64
    area: np.ndarray  # (G,) float32, the summed area of the group's samples

    def __len__(self) -> int:
        return len(self.texel)


def shade_groups(hit_tri, hit_bary, frags, aux, corner_uvs, width: int, height: int, rows: tuple[int, int],
                 high_normals, low_normals, low_tangents, low_signs, space: str, per_vertex_bitangent: bool,
                 green_up: bool) -> tuple[TexelGroups, np.ndarray]:
    """Sum each (low triangle, texel) group of the band's samples and shade it once.

    frags: the band's samples as `fragment` made them (`starts` set: each triangle's samples in rows top to
    bottom); aux: (F, 3n) float32 values of the other maps per sample. Returns the groups and their values
    (G, 4 + 3n), in the layout `accumulate` takes: area · value is the group's sum. The normal's three
    channels hold normalise(encode(S)) · |S| for the sum S of the unit high normals of the samples that hit
    (in object space S itself: the same sum as sample by sample), channel 3 the area that hit.
    """
    starts = frags.starts
    if starts is None or len(starts) != len(corner_uvs) + 1 or starts[-1] != len(frags):
        raise ValueError("frags must be one band of fragment()'s output, with starts")
    aux = np.ascontiguousarray(aux, np.float32)
    hit_bary = np.ascontiguousarray(hit_bary, np.float32)  # read flat (_weighted_normals)
    if aux.ndim != 2 or aux.shape[0] not in (0, len(frags)):
        raise ValueError("aux must be (fragments, channels)")
    if aux.shape[0] == 0:
        aux = np.empty((len(frags), 0), np.float32)
    slots, row_lo, row_hi, col_lo, ncols = group_slots(corner_uvs, width, height, rows, np.diff(starts))
    g = int(slots[-1])
    groups = TexelGroups(np.empty(g, np.int64), np.empty(g, np.float32))
    values = np.empty((g, 4 + aux.shape[1]), np.float32)
    parts = max(1, min(len(starts) - 1, 4 * get_num_threads()))
    runs = np.searchsorted(starts[:-1], starts[-1] * np.arange(parts + 1, dtype=np.int64) // parts)
    runs = runs.astype(np.int64)
    runs[-1] = len(starts) - 1
    bad = np.zeros(parts, np.int64)
    _shade_groups(frags.texel, frags.area, frags.bary, starts, slots, runs, row_lo, row_hi, col_lo, ncols, width,
                  hit_tri, hit_bary, aux, high_normals, low_normals, low_tangents, low_signs, SPACES[space],
                  bool(per_vertex_bitangent), not green_up, groups.texel, groups.area, values, bad)
    if bad.sum():
        raise RuntimeError(f"{int(bad.sum())} samples lie outside their triangle's texels")
    return groups, values


def group_slots(corner_uvs, width: int, height: int, rows: tuple[int, int], samples: np.ndarray):
    """Where each low triangle's groups go: (slots (T + 1,), and the bounding boxes' first and end rows and
    first columns, and column counts, (T,) each). A triangle has at most one group per texel of its bounding
    box (grown by one texel for the finer grid's rounding, clipped to the rows) and one per sample."""
    corner_uvs = np.asarray(corner_uvs, np.float64)
    xy = np.empty(corner_uvs.shape, np.float64)
    xy[..., 0] = corner_uvs[..., 0] * width
    xy[..., 1] = (1.0 - corner_uvs[..., 1]) * height
    with np.errstate(invalid="ignore"):
        lo = np.nan_to_num(np.floor(xy.min(axis=1)) - 1, nan=0.0, posinf=0.0, neginf=0.0)
        hi = np.nan_to_num(np.ceil(xy.max(axis=1)) + 1, nan=0.0, posinf=0.0, neginf=0.0)
    col_lo = np.clip(lo[:, 0], 0, width).astype(np.int64)
    ncols = np.maximum(np.clip(hi[:, 0], 0, width).astype(np.int64) - col_lo, 0)
    row_lo = np.clip(lo[:, 1], rows[0], rows[1]).astype(np.int64)
    row_hi = np.clip(hi[:, 1], rows[0], rows[1]).astype(np.int64)
    slots = np.zeros(len(xy) + 1, np.int64)
    np.cumsum(np.minimum(samples, ncols * np.maximum(row_hi - row_lo, 0)), out=slots[1:])
    return slots, row_lo, row_hi, col_lo, ncols


_RUN_CHUNK = 2048  # samples whose weighted normals are computed at once, then summed


@njit(cache=True, nogil=True, inline="always")
def _weighted_normals(hit_tri, hit_bary, area, high_nrm, lo, hi, wv):
    """Samples lo .. hi - 1: area times the unit high normal in wv[0:3], the area that hit in wv[3] and 1 for a
    hit in wv[4] (0 for a miss, or a high normal without length or NaN). Run by run of samples that hit one high
    triangle, whose corners are then scalars: each run's loop vectorises."""
    flat_bary = hit_bary.reshape(-1)  # indexed [f, 0], the runtime row length kept the loop from vectorising
    f = lo
    while f < hi:
        h = hit_tri[f]
        g = f + 1
        while g < hi and hit_tri[g] == h:
            g += 1
        if h >= 0:
            n0x, n0y, n0z = high_nrm[h, 0, 0], high_nrm[h, 0, 1], high_nrm[h, 0, 2]
            n1x, n1y, n1z = high_nrm[h, 1, 0], high_nrm[h, 1, 1], high_nrm[h, 1, 2]
            n2x, n2y, n2z = high_nrm[h, 2, 0], high_nrm[h, 2, 1], high_nrm[h, 2, 2]
            base = np.uint64(lo)
            for q0 in range(f - lo, g - lo):
                q = np.uint64(q0)
                c1 = np.float64(flat_bary[np.uint64(2) * (base + q)])
                c2 = np.float64(flat_bary[np.uint64(2) * (base + q) + np.uint64(1)])
                c0 = 1.0 - c1 - c2  # as _blend: the same sums
                vx = c0 * n0x + c1 * n1x + c2 * n2x
                vy = c0 * n0y + c1 * n1y + c2 * n2y
                vz = c0 * n0z + c1 * n1z + c2 * n2z
                l2 = vx * vx + vy * vy + vz * vz
                ok = (l2 > 0.0) & (l2 < math.inf)
                a = np.float64(area[base + q])
                w = a / math.sqrt(l2 if ok else 1.0)
                wv[0, q] = w * vx if ok else 0.0
                wv[1, q] = w * vy if ok else 0.0
                wv[2, q] = w * vz if ok else 0.0
                wv[3, q] = a if ok else 0.0
                wv[4, q] = 1.0 if ok else 0.0
        else:
            for q in range(f - lo, g - lo):
                for c in range(5):
                    wv[c, q] = 0.0
        f = g


@njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def _shade_groups(texel, area, frag_bary, starts, slots, runs, row_lo, row_hi, col_lo, ncols, width, hit_tri, hit_bary,
                  aux, high_nrm, low_nrm, low_tan, low_sign, space, per_vertex_bitangent, green_down, out_texel,
                  out_area, out_values, bad):
    """Low triangles [runs[p], runs[p + 1]) are one parallel task. A triangle's samples come row by row, so one
    row of sums across its bounding box holds every group of the current texel row; the row is written out (in
    column order, into the triangle's own slots) when the samples pass below it. The current group's sums are
    held in registers until the texel changes (a row's samples come in runs of `sub`).

    Each chunk of samples gets its weighted unit normals first (`_weighted_normals`, vectorised), then is summed:
    a 16-sample Spot 2048² bake's shading took 27% less CPU time (object space 33%), the same sums bit for bit."""
    shading = (low_nrm, low_tan, low_sign, space, per_vertex_bitangent, green_down)
    out = (out_texel, out_area, out_values)
    naux = aux.shape[1]
    for p in prange(runs.shape[0] - 1):
        wv = np.empty((5, _RUN_CHUNK))
        for t in range(runs[p], runs[p + 1]):
            for q in range(slots[t], slots[t + 1]):
                out_texel[q] = -1
                out_area[q] = 0.0
                for c in range(out_values.shape[1]):
                    out_values[q, c] = 0.0
            if starts[t + 1] == starts[t]:
                continue
            n = ncols[t]
            acc = np.zeros((max(n, 1), _G_AUX + naux))
            row = row_lo[t]
            first = row * width + col_lo[t]  # the texel of the row's first column
            row_end = first - col_lo[t] + width
            s = slots[t]
            i = -1  # the current group's column in the row
            sa = sb1 = sb2 = sx = sy = sz = sh = 0.0
            for lo in range(starts[t], starts[t + 1], _RUN_CHUNK):
                hi = min(lo + _RUN_CHUNK, starts[t + 1])
                _weighted_normals(hit_tri, hit_bary, area, high_nrm, lo, hi, wv)
                for f in range(lo, hi):
                    x = texel[f]
                    if x < 0:  # a piece without area
                        continue
                    if x != first + i:
                        if i >= 0:
                            _add(acc, i, sa, sb1, sb2, sx, sy, sz, sh)
                            sa = sb1 = sb2 = sx = sy = sz = sh = 0.0
                        while x >= row_end:  # the samples moved down a row
                            s = _flush(acc, n, first, t, s, shading, out)
                            first += width
                            row_end += width
                            row += 1
                        i = x - first
                        if not (i >= 0 and i < n and row < row_hi[t]):  # cannot happen: the slots would not do
                            bad[p] += 1
                            i = -1
                            continue
                    a = np.float64(area[f])
                    sa += a
                    sb1 += a * np.float64(frag_bary[f, 0])
                    sb2 += a * np.float64(frag_bary[f, 1])
                    q = f - lo
                    sx += wv[0, q]  # +0.0 for a miss: the same sums
                    sy += wv[1, q]
                    sz += wv[2, q]
                    sh += wv[3, q]
                    if naux > 0 and wv[4, q] > 0.0:
                        for k in range(naux):
                            acc[i, _G_AUX + k] += a * aux[f, k]
            if i >= 0:
                _add(acc, i, sa, sb1, sb2, sx, sy, sz, sh)
            _flush(acc, n, first, t, s, shading, out)


@njit(cache=True, nogil=True, inline="always")
def _add(acc, i, sa, sb1, sb2, sx, sy, sz, sh):
    acc[i, _G_AREA] += sa
    acc[i, _G_BARY] += sb1
    acc[i, _G_BARY + 1] += sb2
    acc[i, _G_NORMAL] += sx
    acc[i, _G_NORMAL + 1] += sy
    acc[i, _G_NORMAL + 2] += sz
    acc[i, _G_HIT] += sh


@njit(cache=True, nogil=True, error_model="numpy")
def _flush(acc, n, first, t, s, shading, out):
    """Write the groups of one row's sums to slots s, s + 1, ... and clear the sums; returns the next slot."""
    low_nrm, low_tan, low_sign, space, per_vertex_bitangent, green_down = shading
    out_texel, out_area, out_values = out
    naux = acc.shape[1] - _G_AUX
    flip = -1.0 if green_down and space == 1 else 1.0
    for i in range(n):
        a = acc[i, _G_AREA]
        if a > 0.0:
            out_texel[s] = first + i
            out_area[s] = a
            hit = acc[i, _G_HIT]
            if hit > 0.0:
                sx, sy, sz = acc[i, _G_NORMAL], acc[i, _G_NORMAL + 1], acc[i, _G_NORMAL + 2]
                length = math.sqrt(sx * sx + sy * sy + sz * sz)
                if space == 1 and length > 0.0:
                    b1 = acc[i, _G_BARY] / a
                    b2 = acc[i, _G_BARY + 1] / a
                    b0 = 1.0 - b1 - b2
                    tx, ty, tz = _blend(low_tan, t, b0, b1, b2)
                    nx, ny, nz = _blend(low_nrm, t, b0, b1, b2)
                    if per_vertex_bitangent:
                        bx = by = bz = 0.0
                        for j, wj in ((0, b0), (1, b1), (2, b2)):
                            cx, cy, cz = _bitangent_one(low_sign[t, j], low_tan[t, j, 0], low_tan[t, j, 1],
                                                        low_tan[t, j, 2], low_nrm[t, j, 0], low_nrm[t, j, 1],
                                                        low_nrm[t, j, 2])
                            bx += wj * cx
                            by += wj * cy
                            bz += wj * cz
                    else:
                        bx, by, bz = _bitangent_one(np.float64(low_sign[t, 0]), tx, ty, tz, nx, ny, nz)
                    ex, ey, ez = _encode_one(sx, sy, sz, tx, ty, tz, bx, by, bz, nx, ny, nz)
                    sx, sy, sz = ex * length, ey * length, ez * length
                inv = 1.0 / a
                out_values[s, 0] = sx * inv
                out_values[s, 1] = sy * flip * inv
                out_values[s, 2] = sz * inv
                out_values[s, 3] = hit * inv
                for k in range(naux):
                    out_values[s, 4 + k] = acc[i, _G_AUX + k] * inv
            s += 1
        for c in range(acc.shape[1]):
            acc[i, c] = 0.0
    return s
