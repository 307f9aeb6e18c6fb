"""The map registry: what each map is, how it is sampled at the hit, and how it is resolved and written.

The normal map owns accumulation channels 0-3 (normal and weight). Every other map gets three channels of the
seed's 4 + 3n buffer, filled per sample by its sampler, averaged by area weight, then finished by `resolve`.

Map families: transferred from the high mesh's materials (`baker.transfer`: basecolor, roughness, metallic,
opacity, emissive, id), computed from its geometry at the hit (`baker.surface`: height, curvature, position,
objectnormal) and by secondary rays from the hit (`baker.occlusion`: ao, bentnormal, thickness). The modules are
imported on first use. Colour maps (colorspace "srgb") carry linear values that the writer sRGB-encodes in PNG;
EXR holds linear values, and the maps measured in object-space units (height, curvature, thickness) hold raw
values there (see each resolver).
"""
from __future__ import annotations

from dataclasses import dataclass, field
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
    # Bake groups (match: name): (baker.groups.Plan, one voxel grid per group); occlusion rays see only their
    # group's high parts, as the cast does.
    groups: tuple | None = None
    # Per-bake memo of what the samplers derive once (decoded textures, the occlusion BVH, curvature, ...),
    # filled lazily by the modules that own each entry; a new context per bake, so nothing leaks between bakes.
    cache: dict = field(default_factory=dict)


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


def _lazy(module: str, name: str):
    """A sampler or resolver that imports its module on first call: `import baker.maps` stays cheap (no numba)."""

    def call(*args):
        from importlib import import_module

        return getattr(import_module(module, __package__), name)(*args)

    call.__name__ = f"{module.lstrip('.')}.{name}"
    return call


def _transfer(name):
    return _lazy(".transfer", name)


def _occlusion(name):
    return _lazy(".occlusion", name)


def _surface(name):
    return _lazy(".surface", name)


REGISTRY: dict[str, MapSpec] = {
    "normal": MapSpec("normal", "linear", "png16", (0.5, 0.5, 1.0)),
    "miss": MapSpec("miss", "linear", "png8", (0.0,)),
    "fragments": MapSpec("fragments", "linear", "png8", (0.0, 0.0, 0.0)),
    # Transferred from the high mesh's materials at the hit (baker.transfer). Colour maps hold linear values and
    # are sRGB-encoded by the writer in PNG; data maps are linear everywhere.
    "basecolor": MapSpec("basecolor", "srgb", "png8", (0.0, 0.0, 0.0),
                         _transfer("sample_basecolor"), _transfer("resolve_basecolor")),
    "roughness": MapSpec("roughness", "linear", "png8", (0.0,),
                         _transfer("sample_roughness"), _transfer("resolve_roughness")),
    "metallic": MapSpec("metallic", "linear", "png8", (0.0,),
                        _transfer("sample_metallic"), _transfer("resolve_metallic")),
    "opacity": MapSpec("opacity", "linear", "png8", (0.0,),
                       _transfer("sample_opacity"), _transfer("resolve_opacity")),
    "emissive": MapSpec("emissive", "srgb", "png8", (0.0, 0.0, 0.0),
                        _transfer("sample_emissive"), _transfer("resolve_emissive")),
    "id": MapSpec("id", "srgb", "png8", (0.0, 0.0, 0.0), _transfer("sample_id"), _transfer("resolve_id")),
    # Computed at the hit (baker.surface, baker.occlusion).
    "height": MapSpec("height", "linear", "png16", (0.5,), _surface("sample_height"), _surface("resolve_height")),
    "ao": MapSpec("ao", "linear", "png8", (1.0,), _occlusion("sample_ao"), _occlusion("resolve_ao")),
    "bentnormal": MapSpec("bentnormal", "linear", "png16", (0.5, 0.5, 1.0),
                          _occlusion("sample_bentnormal"), _occlusion("resolve_bentnormal")),
    "curvature": MapSpec("curvature", "linear", "png8", (0.5,),
                         _surface("sample_curvature"), _surface("resolve_curvature")),
    "thickness": MapSpec("thickness", "linear", "png8", (0.0,),
                         _occlusion("sample_thickness"), _occlusion("resolve_thickness")),
    "position": MapSpec("position", "linear", "png16", (0.0, 0.0, 0.0),
                        _surface("sample_position"), _surface("resolve_position")),
    "objectnormal": MapSpec("objectnormal", "linear", "png16", (0.0, 0.0, 0.0),
                            _surface("sample_objectnormal"), _surface("resolve_objectnormal")),
}


def spec(name: str) -> MapSpec:
    return REGISTRY[name]


def accumulated(maps) -> list[MapSpec]:
    """The requested maps that take channels in the accumulation buffer, in request order."""
    return [REGISTRY[m] for m in maps if m in REGISTRY and REGISTRY[m].sampler is not None]
