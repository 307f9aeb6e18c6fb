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


# Every element with its own text: its colour against the first opaque background behind it (WCAG 2 contrast).
# Disabled controls are exempt, as WCAG allows.
LOW_CONTRAST_JS = """(minimum) => {
  const parse = (c) => (c.match(/[\\d.]+/g) || []).map(Number);
  const lum = ([r, g, b]) => [r, g, b].map((v) => { v /= 255; return v <= 0.03928 ? v / 12.92
    : ((v + 0.055) / 1.055) ** 2.4; }).reduce((a, v, i) => a + v * [0.2126, 0.7152, 0.0722][i], 0);
  const background = (el) => {
    for (let e = el; e; e = e.parentElement) {
      const c = parse(getComputedStyle(e).backgroundColor);
      if (c.length === 3 || (c.length === 4 && c[3] > 0.9)) return c.slice(0, 3);
    }
    return [255, 255, 255];
  };
  const bad = [];
  for (const el of document.querySelectorAll('body *')) {
    if (!el.checkVisibility?.() || el.closest('[disabled], .disabled, canvas')) continue;
    const own = [...el.childNodes].some((n) => n.nodeType === 3 && n.textContent.trim());
    if (!own) continue;
    const fg = parse(getComputedStyle(el).color).slice(0, 3);
    const [a, b] = [lum(fg), lum(background(el))].sort((x, y) => y - x);
    const ratio = (a + 0.05) / (b + 0.05);
    if (ratio < minimum) bad.push(`${ratio.toFixed(2)} ${el.tagName}.${el.className}: ${el.textContent.trim().slice(0, 40)}`);
  }
  return bad;
}"""
