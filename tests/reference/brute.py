"""Slow, obvious references for the baker's kernels: exact triangle/box overlap, brute-force ray casts, exact clipping.

Nothing here shares code with `baker`: each is written from its textbook definition.
"""
from __future__ import annotations

from fractions import Fraction

import numpy as np


def _sub(a, b):
    return [a[i] - b[i] for i in range(3)]


def _cross(a, b):
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def triangle_touches_box(tri, box_lo, box_hi) -> bool:
    """Exact closed-set overlap of a triangle and an axis-aligned box, by the 13 separating axes, in Fractions.

    Any triangle, degenerate ones included: a zero axis separates nothing.
    """
    v = [[Fraction(float(x)) for x in p] for p in tri]
    lo = [Fraction(float(x)) for x in box_lo]
    hi = [Fraction(float(x)) for x in box_hi]
    corners = [[lo[0] if i & 1 == 0 else hi[0], lo[1] if i & 2 == 0 else hi[1], lo[2] if i & 4 == 0 else hi[2]]
               for i in range(8)]
    edges = [_sub(v[1], v[0]), _sub(v[2], v[1]), _sub(v[0], v[2])]
    units = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
    axes = list(units) + [_cross(edges[0], edges[1])] + [_cross(u, e) for u in units for e in edges]
    for axis in axes:
        if all(a == 0 for a in axis):
            continue
        tp = [_dot(axis, p) for p in v]
        bp = [_dot(axis, c) for c in corners]
        if max(tp) < min(bp) or max(bp) < min(tp):
            return False
    return True


def ray_triangles(origin, direction, corners):
    """Möller-Trumbore of one ray against every triangle: (t, u, v) arrays, t = nan where the line misses."""
    v0, v1, v2 = corners[:, 0], corners[:, 1], corners[:, 2]
    e1 = v1 - v0
    e2 = v2 - v0
    p = np.cross(direction, e2)
    det = (e1 * p).sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        s = origin - v0
        u = (s * p).sum(axis=1) * inv
        q = np.cross(s, e1)
        v = (q @ direction) * inv
        t = (q * e2).sum(axis=1) * inv
    inside = (np.abs(det) > 1e-300) & (u >= 0) & (v >= 0) & (u + v <= 1)
    return np.where(inside, t, np.nan), u, v


def nearest_hit(origin, direction, corners, t_lo, t_hi):
    """The hit with the smallest |t| in [t_lo, t_hi]: (t, triangle) or (nan, -1)."""
    t, _, _ = ray_triangles(origin, direction, corners)
    ok = (t >= t_lo) & (t <= t_hi)
    if not ok.any():
        return np.nan, -1
    idx = np.flatnonzero(ok)
    best = idx[np.argmin(np.abs(t[idx]))]
    return float(t[best]), int(best)


def first_hit(origin, direction, corners, t_max):
    """The hit with the smallest t in [0, t_max]: (t, triangle) or (nan, -1)."""
    t, _, _ = ray_triangles(origin, direction, corners)
    ok = (t >= 0) & (t <= t_max)
    if not ok.any():
        return np.nan, -1
    idx = np.flatnonzero(ok)
    best = idx[np.argmin(t[idx])]
    return float(t[best]), int(best)


def _clip_exact(poly, axis, value, keep_above):
    out = []
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        da = a[axis] - value if keep_above else value - a[axis]
        db = b[axis] - value if keep_above else value - b[axis]
        if da >= 0:
            out.append(a)
        if (da >= 0) != (db >= 0):
            f = da / (da - db)
            out.append((a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])))
    return out


def _area_exact(poly):
    if len(poly) < 3:
        return Fraction(0)
    s = Fraction(0)
    for i in range(len(poly)):
        x0, y0 = poly[i]
        x1, y1 = poly[(i + 1) % len(poly)]
        s += x0 * y1 - x1 * y0
    return abs(s) / 2


def texel_areas(tri_xy) -> dict[tuple[int, int], Fraction]:
    """Exact area of one triangle (in texel coordinates) inside every texel it overlaps: {(x, y): area}."""
    pts = [(Fraction(float(x)), Fraction(float(y))) for x, y in tri_xy]
    xs = [p[0] for p in pts]
    ys = [p[1] for p in pts]
    out = {}
    for y in range(int(np.floor(float(min(ys)))), int(np.ceil(float(max(ys))))):
        for x in range(int(np.floor(float(min(xs)))), int(np.ceil(float(max(xs))))):
            poly = pts
            for axis, value, above in ((0, x, True), (0, x + 1, False), (1, y, True), (1, y + 1, False)):
                poly = _clip_exact(poly, axis, Fraction(value), above)
                if not poly:
                    break
            area = _area_exact(poly)
            if area > 0:
                out[(x, y)] = area
    return out


def closest_point_on_triangles(p, corners):
    """Distance from p to the nearest of many triangles: the plane projection when it falls inside, else the
    nearest point of the three edges. Returns (distance, triangle)."""
    v0, v1, v2 = corners[:, 0], corners[:, 1], corners[:, 2]
    n = np.cross(v1 - v0, v2 - v0)
    n_len = np.linalg.norm(n, axis=1, keepdims=True)
    nu = n / np.maximum(n_len, 1e-300)
    q = p - ((p - v0) * nu).sum(1, keepdims=True) * nu
    inside = np.ones(len(corners), bool)
    for a, b in ((v0, v1), (v1, v2), (v2, v0)):
        inside &= (np.cross(b - a, q - a) * n).sum(1) >= 0
    best = np.where(inside, np.linalg.norm(p - q, axis=1), np.inf)
    for a, b in ((v0, v1), (v1, v2), (v2, v0)):
        ab = b - a
        t = np.clip(((p - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-300), 0, 1)
        best = np.minimum(best, np.linalg.norm(p - (a + t[:, None] * ab), axis=1))
    i = int(np.argmin(best))
    return float(best[i]), i
