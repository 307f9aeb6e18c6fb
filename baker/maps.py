"""The map registry: what each map is, how it is sampled at the hit, and how it is resolved and written.

The normal map owns accumulation channels 0-3 (normal and weight). Every other map gets three channels of the
seed's 4 + 3n buffer, filled per sample by its sampler, averaged by area weight, then finished by `resolve`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np


@dataclass
class SampleContext:
    """What a sampler may read. Arrays are the ones the cast used; nothing here is copied per chunk."""

    settings: object  # BakeSettings
    grid: object  # voxelize.Grid of the high mesh
    low: object  # Mesh
    high: object  # Mesh
    low_corners: np.ndarray  # (T, 3, 3) float64
    low_normals: np.ndarray  # (T, 3, 3) float32
    high_normals: np.ndarray  # (T, 3, 3) float32
    tangents: np.ndarray  # (T, 3, 3) float32 low corner tangents (object space: a dummy)
    signs: np.ndarray  # (T, 3) float32
    front: float
    back: float


@dataclass
class Hits:
    triangle: np.ndarray  # (F,) int32 high triangle, -1 on a miss
    bary: np.ndarray  # (F, 2) float32 weights of the hit triangle's vertices 1 and 2
    distance: np.ndarray  # (F,) float32 signed distance of the hit along the low normal (positive outside)


# sampler(ctx, frags, hits, out) writes (F, 3) float32 values for samples that hit; misses are not accumulated.
Sampler = Callable[[SampleContext, object, Hits, np.ndarray], None]
# resolve(ctx, mean (H, W, 3) float32, covered (H, W) bool, report dict) -> (H, W, C) float32 in [0, 1]
Resolver = Callable[[SampleContext, np.ndarray, np.ndarray, dict], np.ndarray]


@dataclass
class MapSpec:
    name: str
    colorspace: str  # "srgb" for colour maps in 8/16-bit files, "linear" for data
    default_format: str  # "png8" | "png16" | "exr"
    background: tuple[float, ...]  # value of texels no ray covered
    sampler: Sampler | None = None  # None: not accumulated (normal, miss, fragments are built by the pipeline)
    resolve: Resolver | None = None  # None: the weighted mean as it is


REGISTRY: dict[str, MapSpec] = {
    "normal": MapSpec("normal", "linear", "png16", (0.5, 0.5, 1.0)),
    "miss": MapSpec("miss", "linear", "png8", (0.0,)),
    "fragments": MapSpec("fragments", "linear", "png8", (0.0, 0.0, 0.0)),
}


def spec(name: str) -> MapSpec:
    return REGISTRY[name]


def accumulated(maps) -> list[MapSpec]:
    """The requested maps that take channels in the accumulation buffer, in request order."""
    return [REGISTRY[m] for m in maps if m in REGISTRY and REGISTRY[m].sampler is not None]
