"""Slow, obvious references for the auxiliary maps: brute-force rays against every triangle, and closed forms.

Nothing here shares code with `baker`: each is written from its textbook definition.
"""
from __future__ import annotations

import math

import numpy as np


def ray_hits(corners: np.ndarray, origin, directions: np.ndarray, tmax: float = math.inf):
    """Möller–Trumbore of every ray against every triangle (numpy over triangles, a loop over rays).

    corners (T, 3, 3); origin (3,); directions (R, 3). Returns (hit (R,) bool, nearest t (R,), inf on a miss)
    over hits with 0 < t <= tmax. Edges count as inside.
    """
    corners = np.asarray(corners, np.float64)
    o = np.asarray(origin, np.float64)
    v0 = corners[:, 0]
    e1 = corners[:, 1] - v0
    e2 = corners[:, 2] - v0
    s = o - v0
    nearest = np.full(len(directions), np.inf)
    for k, d in enumerate(np.asarray(directions, np.float64)):
        p = np.cross(d, e2)
        det = (e1 * p).sum(1)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            u = (s * p).sum(1) * inv
            q = np.cross(s, e1)
            v = (q @ d) * inv
            t = (e2 * q).sum(1) * inv
        ok = (det != 0) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0) & (t <= tmax)
        if ok.any():
            nearest[k] = t[ok].min()
    return np.isfinite(nearest), nearest


def polygon_form_factor(point, normal, polygon) -> float:
    """Lambert's contour formula: the cosine-weighted fraction of the hemisphere over `normal` at `point` that a
    planar polygon (V, 3) covers, F = 1/(2π) Σ θ_i n·(r_i × r_i+1)/|r_i × r_i+1|; the polygon must lie in the
    closed upper half-space. Its orientation does not matter (the absolute value is taken)."""
    n = np.asarray(normal, np.float64)
    r = np.asarray(polygon, np.float64) - np.asarray(point, np.float64)
    r /= np.linalg.norm(r, axis=1, keepdims=True)
    total = 0.0
    for i in range(len(r)):
        a, b = r[i], r[(i + 1) % len(r)]
        c = np.cross(a, b)
        length = np.linalg.norm(c)
        if length == 0:
            continue
        theta = math.atan2(length, float(a @ b))
        total += theta * float(n @ c) / length
    return abs(total) / (2 * math.pi)
