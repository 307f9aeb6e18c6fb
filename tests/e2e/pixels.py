"""Pixel statistics of screenshots of the 3D view: where the mesh is, and how much two renders differ there."""
from __future__ import annotations

import io

import numpy as np
from PIL import Image

BACKGROUND = np.array([0x26, 0x28, 0x2D])  # the viewer's clear colour (api/dashboard/src/viewer.ts)


def load(png: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int16)


def mesh_mask(*images: np.ndarray, exclude: list[tuple[int, int, int, int]] = ()) -> np.ndarray:
    """Pixels that are not the background in any of the images (the mesh, lit or in shadow), without the
    rectangles in `exclude` (x, y, w, h: widgets drawn over the view)."""
    mask = np.zeros(images[0].shape[:2], bool)
    for img in images:
        mask |= np.abs(img - BACKGROUND).max(axis=2) > 10
    for x, y, w, h in exclude:
        mask[max(0, y):max(0, y + h), max(0, x):max(0, x + w)] = False
    return mask


def outside(mask: np.ndarray, exclude: list[tuple[int, int, int, int]]) -> np.ndarray:
    """The background: neither mesh nor a widget."""
    out = ~mask
    for x, y, w, h in exclude:
        out[max(0, y):max(0, y + h), max(0, x):max(0, x + w)] = False
    return out


def mean_diff(a: np.ndarray, b: np.ndarray, where: np.ndarray) -> float:
    return float(np.abs(a - b).max(axis=2)[where].mean()) if where.any() else 0.0


def percentile_diff(a: np.ndarray, b: np.ndarray, where: np.ndarray, q: float) -> float:
    return float(np.percentile(np.abs(a - b).max(axis=2)[where], q)) if where.any() else 0.0


def magenta(img: np.ndarray) -> np.ndarray:
    """The miss mask's colour on the model: strong red and blue, little green."""
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return (r > 120) & (g < 80) & (b > 40) & (r - g > 80)


def aspect(mask: np.ndarray) -> float:
    """Width over height of the box around the mask."""
    ys, xs = np.nonzero(mask)
    if not len(xs):
        return 0.0
    return (xs.max() - xs.min() + 1) / (ys.max() - ys.min() + 1)
