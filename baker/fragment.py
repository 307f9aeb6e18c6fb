"""Stage 5: exact texel fragments. Each low-poly triangle is clipped in UV space against texel rows, then columns.

A fragment is one (triangle, texel) piece: its exact area in texels, and the barycentrics of its centroid, from
which the bake interpolates position, normal and tangent frame. With `samples` S = s² the same clipping runs on a
grid s times finer: each sub-texel piece is one stratified sample, weighted by its exact area, and accumulates into
its parent texel.

Texel space: x = u·W, y = (1 − v)·H, so row 0 is the top of the image (v = 1).

Parallel without races: pass one counts each triangle's fragments exactly (a band clip per row gives the columns a
convex slice covers), a prefix sum places them, and pass two writes each triangle's fragments into its own range.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import get_num_threads, njit, prange

MAX_VERTS = 10  # a triangle clipped to a band, then to a column, has at most 7 vertices


@dataclass
class Fragments:
    texel: np.ndarray  # (F,) int64, y·W + x of the parent texel; -1 for a zero-area piece (skipped)
    area: np.ndarray  # (F,) float32, in texels (a sub-texel piece's area is divided by s²)
    triangle: np.ndarray | None  # (F,) int32, low-poly triangle; None where fragment() was asked not to write it
    bary: np.ndarray  # (F, 2) float32, centroid weights of the triangle's vertices 1 and 2
    # (T + 1,) int64 where fragment() made them: triangle t's pieces are [starts[t], starts[t + 1])
    starts: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.texel)


def texel_coordinates(corner_uvs: np.ndarray, width: int, height: int, sub: int = 1) -> np.ndarray:
    """(T, 3, 2) UVs to (T, 3, 2) float64 positions in a texel grid `sub` times finer than width × height."""
    xy = np.empty(corner_uvs.shape, np.float64)
    xy[..., 0] = corner_uvs[..., 0] * (width * sub)
    xy[..., 1] = (1.0 - corner_uvs[..., 1]) * (height * sub)
    return xy


def fragment(corner_uvs: np.ndarray, width: int, height: int, sub: int = 1,
             rows: tuple[int, int] | None = None, triangles: bool = True) -> Fragments:
    """Fragments of every triangle over the texel rows [rows[0], rows[1]) of the image (default: all).

    Triangles with zero or non-finite UV area produce nothing. triangles=False leaves out each fragment's
    triangle (`starts` gives it: a supersampled bake by footprint never reads it, and writing it was 15% of
    this stage's time at 16 samples).
    """
    if not (width >= 1 and height >= 1 and sub >= 1):
        raise ValueError("width, height and sub must be positive")
    corner_uvs = np.ascontiguousarray(corner_uvs, np.float64)
    if corner_uvs.ndim != 3 or corner_uvs.shape[1:] != (3, 2):
        raise ValueError("corner_uvs must be (T, 3, 2)")
    r0, r1 = rows if rows is not None else (0, height)
    if not (0 <= r0 <= r1 <= height):
        raise ValueError(f"rows {rows} out of range for height {height}")
    xy = texel_coordinates(corner_uvs, width, height, sub)
    gw, y0, y1 = width * sub, r0 * sub, r1 * sub
    counts = _count(xy, gw, y0, y1)
    starts = np.zeros(len(xy) + 1, np.int64)
    np.cumsum(counts, out=starts[1:])
    n = int(starts[-1])
    out = Fragments(np.empty(n, np.int64), np.empty(n, np.float32), np.empty(n if triangles else 0, np.int32),
                    np.empty((n, 2), np.float32), starts)
    # Runs of triangles with about equal numbers of fragments, a few per thread: a band's triangles can be one
    # run of indices (a UV sphere's rows), which an even split by index would give to one thread.
    parts = max(1, min(len(xy), 4 * get_num_threads()))
    runs = np.searchsorted(starts[:-1], n * np.arange(parts + 1, dtype=np.int64) // parts).astype(np.int64)
    runs[-1] = len(xy)
    _write(xy, gw, y0, y1, sub, width, starts, runs, out.texel, out.area, out.triangle, out.bary)
    if not triangles:
        out.triangle = None
    return out


def uv_area_texels(corner_uvs: np.ndarray, width: int, height: int) -> np.ndarray:
    """Each triangle's unsigned UV area in texels."""
    xy = texel_coordinates(np.asarray(corner_uvs, np.float64), width, height)
    e1 = xy[:, 1] - xy[:, 0]
    e2 = xy[:, 2] - xy[:, 0]
    return 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


@njit(cache=True, inline="always")
def _clip(src, n, dst, axis, value, keep_above):
    """Sutherland-Hodgman clip of the convex polygon src[:n] against axis >= value (or <= value). Returns count."""
    m = 0
    for i in range(n):
        j = (i + 1) % n
        a = src[i, axis] - value
        b = src[j, axis] - value
        if not keep_above:
            a = -a
            b = -b
        if a >= 0.0:
            dst[m, 0] = src[i, 0]
            dst[m, 1] = src[i, 1]
            m += 1
        if (a >= 0.0) != (b >= 0.0):
            f = a / (a - b)
            dst[m, 0] = src[i, 0] + f * (src[j, 0] - src[i, 0])
            dst[m, 1] = src[i, 1] + f * (src[j, 1] - src[i, 1])
            dst[m, axis] = value  # exactly on the boundary
            m += 1
    return m


@njit(cache=True, inline="always")
def _area_centroid(p, n):
    """Signed area and centroid of polygon p[:n] (shoelace, about its first vertex).

    Measured from the first vertex, so that coordinates in the thousands of texels cancel nothing; a sliver
    whose area is lost in rounding takes the mean of its vertices, which stays inside it (its area-weighted
    centroid came out cells away, and its sample with it)."""
    x0 = p[0, 0]
    y0 = p[0, 1]
    a = 0.0
    cx = 0.0
    cy = 0.0
    mx = 0.0
    my = 0.0
    for i in range(n):
        j = (i + 1) % n
        xi, yi = p[i, 0] - x0, p[i, 1] - y0
        xj, yj = p[j, 0] - x0, p[j, 1] - y0
        c = xi * yj - xj * yi
        a += c
        cx += (xi + xj) * c
        cy += (yi + yj) * c
        mx += xi
        my += yi
    a *= 0.5
    if abs(a) > 1e-9:
        return a, x0 + cx / (6.0 * a), y0 + cy / (6.0 * a)
    return a, x0 + mx / n, y0 + my / n


@njit(cache=True, inline="always")
def _valid(tri):
    e1x = tri[1, 0] - tri[0, 0]
    e1y = tri[1, 1] - tri[0, 1]
    e2x = tri[2, 0] - tri[0, 0]
    e2y = tri[2, 1] - tri[0, 1]
    det = e1x * e2y - e1y * e2x
    return abs(det) > 0.0 and abs(det) < math.inf


@njit(cache=True, inline="always")
def _band(tri, poly, band, j):
    """The triangle clipped to the row band [j, j+1]: vertex count in band[:m]."""
    for k in range(3):
        poly[k, 0] = tri[k, 0]
        poly[k, 1] = tri[k, 1]
    m = _clip(poly, 3, band, 1, float(j), True)
    return _clip(band, m, poly, 1, float(j + 1), False)


@njit(cache=True, inline="always")
def _row_range(tri, y0, y1):
    lo = min(tri[0, 1], tri[1, 1], tri[2, 1])
    hi = max(tri[0, 1], tri[1, 1], tri[2, 1])
    return max(int(math.floor(lo)), y0), min(int(math.ceil(hi)), y1)


@njit(cache=True, inline="always")
def _col_range(poly, m, gw):
    lo = math.inf
    hi = -math.inf
    for k in range(m):
        lo = min(lo, poly[k, 0])
        hi = max(hi, poly[k, 0])
    return max(int(math.floor(lo)), 0), min(int(math.ceil(hi)), gw)


@njit(cache=True, inline="always")
def _full_columns(poly, m, j):
    """Columns [a, b) whose whole texel lies inside the band polygon (convex, clipped to rows [j, j+1]).

    A texel is inside when its top corners lie on the polygon's top edge span and its bottom corners on the
    bottom one; clipping puts those vertices exactly on y = j and y = j + 1.
    """
    top_lo = math.inf
    top_hi = -math.inf
    bot_lo = math.inf
    bot_hi = -math.inf
    for k in range(m):
        if poly[k, 1] == j:
            top_lo = min(top_lo, poly[k, 0])
            top_hi = max(top_hi, poly[k, 0])
        elif poly[k, 1] == j + 1.0:
            bot_lo = min(bot_lo, poly[k, 0])
            bot_hi = max(bot_hi, poly[k, 0])
    lo = max(top_lo, bot_lo)
    hi = min(top_hi, bot_hi)
    if not (lo <= hi):
        return 0, 0
    return int(math.ceil(lo)), int(math.floor(hi))


@njit(cache=True, nogil=True, parallel=True)
def _count(xy, gw, y0, y1):
    n = xy.shape[0]
    counts = np.zeros(n, np.int64)
    for t in prange(n):
        tri = xy[t]
        if not _valid(tri):
            continue
        poly = np.empty((MAX_VERTS, 2))
        band = np.empty((MAX_VERTS, 2))
        ja, jb = _row_range(tri, y0, y1)
        c = 0
        for j in range(ja, jb):
            m = _band(tri, poly, band, j)
            if m >= 3:
                ia, ib = _col_range(poly, m, gw)
                c += max(ib - ia, 0)
        counts[t] = c
    return counts


@njit(cache=True, nogil=True, parallel=True)
def _write(xy, gw, y0, y1, sub, width, starts, runs, texel, area, triangle, bary):
    """Each triangle's fragments into its own range starts[t]:starts[t + 1]; triangles [runs[p], runs[p + 1])
    are one parallel task."""
    inv_sub2 = 1.0 / (sub * sub)
    inv_sub = 1.0 / sub  # floor((i + 0.5) · inv_sub) is i // sub: the fraction lies 1 / (2 sub) or more from 0 and 1
    keep_triangle = triangle.shape[0] == texel.shape[0]
    for p in prange(runs.shape[0] - 1):
        _write_run(xy, gw, y0, y1, sub, width, starts, runs[p], runs[p + 1], inv_sub, inv_sub2, texel, area,
                   triangle, bary, keep_triangle)


@njit(cache=True, nogil=True, inline="always")
def _write_run(xy, gw, y0, y1, sub, width, starts, first, last, inv_sub, inv_sub2, texel, area, triangle, bary,
               keep_triangle):
    flat = bary.reshape(-1)  # indexed [k, 0], the runtime row length of 2 kept the loop from vectorising
    a32 = np.float32(inv_sub2)
    for t in range(first, last):
        tri = xy[t]
        if not _valid(tri):
            continue
        poly = np.empty((MAX_VERTS, 2))
        band = np.empty((MAX_VERTS, 2))
        piece = np.empty((MAX_VERTS, 2))
        x0 = tri[0, 0]
        yv0 = tri[0, 1]
        e1x = tri[1, 0] - x0
        e1y = tri[1, 1] - yv0
        e2x = tri[2, 0] - x0
        e2y = tri[2, 1] - yv0
        inv_det = 1.0 / (e1x * e2y - e1y * e2x)
        k = starts[t]
        ja, jb = _row_range(tri, y0, y1)
        for j in range(ja, jb):
            m = _band(tri, poly, band, j)
            if m < 3:
                continue
            ia, ib = _col_range(poly, m, gw)
            fa, fb = _full_columns(poly, m, float(j))
            row_texel = (j // sub) * width
            # The whole cells [lo, hi) in one loop without branches, which vectorises, and the pieces at either end
            # clipped in _write_pieces (16 samples, Spot 2048²: 0.25 -> 0.14 s CPU time, the same fragments)
            lo = min(max(fa, ia), ib)
            hi = max(min(fb, ib), lo)
            k = _write_pieces(poly, m, band, piece, t, ia, lo, k, x0, yv0, e1x, e1y, e2x, e2y, inv_det,
                              inv_sub, inv_sub2, row_texel, texel, area, triangle, bary, keep_triangle)
            cy = j + 0.5
            py = cy - yv0
            base = np.uint64(k - lo)  # (wraps when k < lo; base + i does not)
            for i0 in range(lo, hi):
                i = np.uint64(i0)
                cx = i0 + 0.5
                px = cx - x0
                texel[base + i] = row_texel + np.int64(cx * inv_sub)
                area[base + i] = a32
                flat[np.uint64(2) * (base + i)] = (px * e2y - py * e2x) * inv_det
                flat[np.uint64(2) * (base + i) + np.uint64(1)] = (e1x * py - e1y * px) * inv_det
            if keep_triangle:
                for kk in range(k, k + hi - lo):
                    triangle[kk] = t
            k += hi - lo
            k = _write_pieces(poly, m, band, piece, t, hi, ib, k, x0, yv0, e1x, e1y, e2x, e2y, inv_det,
                              inv_sub, inv_sub2, row_texel, texel, area, triangle, bary, keep_triangle)


@njit(cache=True, nogil=True, inline="always")
def _write_pieces(poly, m, band, piece, t, ia, ib, k, x0, yv0, e1x, e1y, e2x, e2y, inv_det, inv_sub, inv_sub2,
                  row_texel, texel, area, triangle, bary, keep_triangle):
    """Cells [ia, ib) of the band polygon poly[:m]'s row, each clipped to it; returns the next fragment index."""
    for i in range(ia, ib):
        q = _clip(poly, m, band, 0, float(i), True)
        q = _clip(band, q, piece, 0, float(i + 1), False)
        a, cx, cy = (0.0, 0.0, 0.0)
        if q >= 3:
            a, cx, cy = _area_centroid(piece, q)
        a = abs(a)
        if keep_triangle:
            triangle[k] = t
        if a > 0.0:
            texel[k] = row_texel + np.int64((i + 0.5) * inv_sub)
            area[k] = a * inv_sub2
            px = cx - x0
            py = cy - yv0
            bary[k, 0] = (px * e2y - py * e2x) * inv_det
            bary[k, 1] = (e1x * py - e1y * px) * inv_det
        else:
            texel[k] = -1
            area[k] = 0.0
            bary[k, 0] = 0.0
            bary[k, 1] = 0.0
        k += 1
    return k


def debug_image(corner_uvs: np.ndarray, width: int, height: int, max_side: int = 4096) -> np.ndarray:
    """The seed's debug buffer: every fragment in its own colour, drawn k times larger than the map.

    A fragment is one (triangle, texel) piece, so its boundaries are the triangle's edges and the texel grid: the
    picture shows both lining up. Each display pixel blends the colours of the fragments inside it by area.
    Returns (H·k, W·k, 3) float32, k = max(1, min(8, max_side // max(W, H))).
    """
    k = max(1, min(8, max_side // max(width, height)))
    fine = fragment(corner_uvs, width * k, height * k)
    keep = fine.texel >= 0
    pixel = fine.texel[keep]
    fine_w = width * k
    parent = (pixel // fine_w // k) * width + (pixel % fine_w) // k
    key = fine.triangle[keep].astype(np.uint64) * np.uint64(2654435761) + parent.astype(np.uint64)
    key = (key ^ (key >> np.uint64(13))) * np.uint64(0x5BD1E995)
    rgb = np.stack([((key >> np.uint64(s)) & np.uint64(255)).astype(np.float32) / 255.0 for s in (8, 16, 24)], 1)
    rgb = 0.25 + 0.75 * rgb  # no fragment is drawn as black, the background
    area = fine.area[keep].astype(np.float64)
    out = np.zeros((height * k * fine_w, 3), np.float32)
    for c in range(3):
        out[:, c] = np.bincount(pixel, area * rgb[:, c], minlength=len(out))
    return np.clip(out, 0, 1).reshape(height * k, fine_w, 3)
