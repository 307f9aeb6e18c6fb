"""Slow, obvious references for baker.fill: the ring-by-ring padding rule and brute-force nearest texels.

Pure Python loops over small arrays: nothing here is shared with the kernels they check.
"""
import math


def pad_reference(values, covered, padding):
    """Ring by ring: each ring reads the previous state and writes a new one.

    values: nested lists or an array [H][W][C]; covered: [H][W] of bool. Returns (values, filled)
    as nested lists of floats and bools.
    """
    h, w = len(covered), len(covered[0])
    vals = [[[float(c) for c in values[y][x]] for x in range(w)] for y in range(h)]
    filled = [[bool(covered[y][x]) for x in range(w)] for y in range(h)]
    for _ in range(padding):
        new_vals = [[list(px) for px in row] for row in vals]
        new_filled = [list(row) for row in filled]
        grew = False
        for y in range(h):
            for x in range(w):
                if filled[y][x]:
                    continue
                total, n = None, 0
                for dy in (-1, 0, 1):
                    for dx in (-1, 0, 1):
                        yy, xx = y + dy, x + dx
                        if (dy or dx) and 0 <= yy < h and 0 <= xx < w and filled[yy][xx]:
                            px = vals[yy][xx]
                            total = list(px) if total is None else [a + b for a, b in zip(total, px)]
                            n += 1
                if n:
                    new_vals[y][x] = [t / n for t in total]
                    new_filled[y][x] = True
                    grew = True
        vals, filled = new_vals, new_filled
        if not grew:
            break
    return vals, filled


def nearest_distance_sq(covered, y, x):
    """Squared Euclidean distance from texel (y, x) to the nearest covered texel; inf if none."""
    best = math.inf
    for yy, row in enumerate(covered):
        for xx, c in enumerate(row):
            if c:
                best = min(best, (yy - y) ** 2 + (xx - x) ** 2)
    return best


def texels_at_distance_sq(covered, y, x, d2):
    """Every covered texel at squared distance d2 from (y, x)."""
    return [
        (yy, xx)
        for yy, row in enumerate(covered)
        for xx, c in enumerate(row)
        if c and (yy - y) ** 2 + (xx - x) ** 2 == d2
    ]
