"""BakeSettings: the one settings model shared by the CLI, the API, the dashboard and the result cache.

Field names are the ones artists know from xNormal, Substance, Marmoset and Blender.
"""
from __future__ import annotations

import json
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_serializer, field_validator, model_validator

# Maps the baker can write. Normal first: it is the default and the one every preset is about.
NORMAL_MAPS = ("normal",)
TRANSFER_MAPS = ("basecolor", "roughness", "metallic", "opacity", "emissive", "id")
COMPUTED_MAPS = ("height", "ao", "bentnormal", "curvature", "thickness", "position", "objectnormal")
DEBUG_MAPS = ("miss", "fragments")
ALL_MAPS = NORMAL_MAPS + TRANSFER_MAPS + COMPUTED_MAPS + DEBUG_MAPS

MAX_SIZE = 16384

# Green channel of common targets: OpenGL-style (up) or DirectX-style (down).
PRESETS = {"blender": "up", "gltf": "up", "unity": "up", "unreal": "down"}


def _parse_size(value) -> tuple[int, int]:
    if isinstance(value, bool):
        raise ValueError("size must be N or WxH")
    if isinstance(value, int):
        return value, value
    if isinstance(value, (list, tuple)) and len(value) == 2:
        def side(v):
            if isinstance(v, int) and not isinstance(v, bool):
                return v
            if isinstance(v, str) and v.strip().isascii() and v.strip().isdigit():
                return int(v)
            raise ValueError(f"size must be N or WxH, not {value!r}")

        return side(value[0]), side(value[1])
    if isinstance(value, str):
        text = value.strip().lower()
        parts = text.split("x")
        if len(parts) in (1, 2) and all(p.isascii() and p.isdigit() for p in parts):
            w = int(parts[0])
            return (w, int(parts[1])) if len(parts) == 2 else (w, w)
    raise ValueError(f"size must be N or WxH, not {value!r}")


class BakeSettings(BaseModel):
    """Everything that decides a bake's output. Two equal settings give byte-identical maps."""

    # Every number is finite: an infinite distance bakes nonsense and cannot be written as JSON.
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    size: tuple[int, int] = Field(
        (1024, 1024), description="Map size in texels: N for N×N, or WxH (each 1 to 16384)."
    )
    maps: tuple[str, ...] = Field(("normal",), description="Maps to bake, in one pass of fragments.")
    space: Literal["tangent", "object"] = Field("tangent", description="Normal map space.")
    tangents: Literal["mikktspace", "per-triangle"] = Field(
        "mikktspace", description="Tangent basis: MikkTSpace (engine standard) or the seed's per-triangle frames."
    )
    bitangent: Literal["per-pixel", "per-vertex"] = Field(
        "per-pixel", description="Where the bitangent is built: per texel (glTF, Blender) or per vertex."
    )
    green: Literal["up", "down"] | None = Field(
        None, description="Green channel: up (OpenGL: Blender, glTF, Unity) or down (DirectX: Unreal)."
    )
    preset: Literal["blender", "gltf", "unity", "unreal"] | None = Field(
        None, description="Target engine; sets green when green is not given."
    )
    rays: Literal["outside-in", "nearest"] = Field(
        "outside-in",
        description="Ray rule: first hit walking inward from the front limit (desktop bakers), or the seed's nearest hit.",
    )
    front: float | None = Field(
        None, ge=0, description="Ray distance outward from the low surface. Default: 2% of the low mesh's bounding-box diagonal."
    )
    back: float | None = Field(None, ge=0, description="Ray distance inward from the low surface. Default: as front.")
    ignore_backfaces: bool = Field(False, description="Skip hits on high-poly faces that face away from the ray.")
    fallback: Literal["none", "nearest"] = Field(
        "none", description="When a ray finds nothing in range: leave a miss, or take the nearest surface point."
    )
    cage_offset: float | None = Field(
        None, ge=0, description="Build a cage by pushing the low vertices out along averaged normals by this much."
    )
    samples: Literal[1, 4, 16, 64] = Field(1, description="Rays per texel fragment, stratified inside it.")
    padding: int = Field(16, ge=0, le=4096, description="Texels of dilation outward from the UV charts.")
    fill: bool = Field(False, description="Fill every empty texel, not only the padding band.")
    format: Literal["png8", "png16", "exr"] | None = Field(
        None, description="File format. Default: 16-bit PNG for normal-like maps, 8-bit PNG for the others."
    )
    grid: int | None = Field(
        None, ge=1, le=1024, description="Voxel grid resolution along the longest axis. Default: chosen from the triangle count."
    )
    ao_rays: int = Field(64, ge=1, le=4096, description="Hemisphere rays per sample for ao and bentnormal.")
    ao_distance: float | None = Field(None, gt=0, description="Maximum AO ray length. Default: unlimited.")
    seed: int = Field(0, ge=0, le=2**31 - 1, description="Random seed for AO, so results are deterministic.")
    match: Literal["off", "name"] = Field(
        "off",
        description="Bake groups: 'name' bakes each <name>_low part only against the <name>_high parts (match by "
        "mesh name, for exploded bakes without exploding); 'off' bakes every low part against the whole high mesh.",
    )
    unmatched_high: Literal["all", "refuse"] = Field(
        "all",
        description="With match by name: a high part named after no low part bakes onto every low part ('all'), "
        "or the bake is refused ('refuse').",
    )
    uv_set: int | str | None = Field(
        None,
        description="The low mesh's UV set, by name or number (0 = the first), for FBX and USD files with several. "
        "Default: the first (in USD, primvars:st).",
    )
    tiles: Literal["auto"] | tuple[int, ...] | None = Field(
        None,
        description="UDIM tiles: 'auto' bakes every tile the low mesh's UVs use, or list the tiles (1001,1002,1011); "
        "each map is written per tile as <map>.<tile>.png. Default: one image over UV 0 to 1.",
    )
    height_range: float | None = Field(
        None, gt=0, description="Height maps 0..1 over [-range, +range]. Default: max(front, back)."
    )

    @field_validator("size", mode="before")
    @classmethod
    def _size(cls, value):
        w, h = _parse_size(value)
        if not (1 <= w <= MAX_SIZE and 1 <= h <= MAX_SIZE):
            raise ValueError(f"size {w}x{h} is out of range: each side must be 1 to {MAX_SIZE}")
        return w, h

    @field_serializer("size")
    def _size_out(self, size):
        return list(size)

    @field_validator("uv_set")
    @classmethod
    def _uv_set(cls, value):
        if isinstance(value, bool):
            raise ValueError("uv_set must be a UV set's name or number")
        if isinstance(value, int) and value < 0:
            raise ValueError("uv_set must be 0 or more (0 = the first UV set), or a name")
        if isinstance(value, str) and not (0 < len(value) <= 200):
            raise ValueError("uv_set must be a name of 1 to 200 characters, or a number")
        return value

    @field_validator("tiles", mode="before")
    @classmethod
    def _tiles(cls, value):
        if value is None or value == "auto":
            return value
        if isinstance(value, str):
            parts = [p for p in value.replace(" ", "").split(",") if p]
            if not parts or not all(p.isascii() and p.isdigit() for p in parts):
                raise ValueError("tiles must be 'auto' or UDIM tile numbers such as 1001,1002")
            value = [int(p) for p in parts]
        if isinstance(value, int) and not isinstance(value, bool):
            value = [value]
        if not isinstance(value, (list, tuple)) or not value or not all(
                isinstance(v, int) and not isinstance(v, bool) for v in value):
            raise ValueError("tiles must be 'auto' or a list of UDIM tile numbers such as [1001, 1002]")
        bad = [v for v in value if not 1001 <= v <= 1100]
        if bad:
            raise ValueError(f"UDIM tile {bad[0]} is out of range: tiles run from 1001 to 1100 "
                             "(10 across, 10 up)")
        return tuple(sorted(set(value)))

    @field_validator("maps", mode="before")
    @classmethod
    def _maps(cls, value):
        if isinstance(value, str):
            value = [m for m in value.replace(" ", "").split(",") if m]
        if not isinstance(value, (list, tuple)) or not all(isinstance(m, str) for m in value):
            raise ValueError("maps must be a list of map names or a comma-separated string of them")
        names = list(dict.fromkeys(value))  # keep order, drop repeats
        if not names:
            raise ValueError("maps must name at least one map")
        unknown = [m for m in names if m not in ALL_MAPS]
        if unknown:
            raise ValueError(f"unknown map {unknown[0]!r}; known maps: {', '.join(ALL_MAPS)}")
        return tuple(names)

    @model_validator(mode="after")
    def _consistent(self):
        if self.front is not None and self.back is not None and not (self.front + self.back > 0):
            raise ValueError("front + back must be greater than 0, or rays have no length")
        return self

    # Resolved values: what the bake actually uses.
    @property
    def green_up(self) -> bool:
        if self.green is not None:
            return self.green == "up"
        return PRESETS.get(self.preset or "blender", "up") == "up"

    def canonical_json(self) -> str:
        """Stable text for cache keys: sorted keys, no whitespace."""
        return json.dumps(self.model_dump(mode="json"), sort_keys=True, separators=(",", ":"))


def default_distance(diagonal: float) -> float:
    """Front and back when not given: 2% of the low mesh's bounding-box diagonal.

    Spot's measured need is 0.047 over a diagonal of 2.59 (1.8%); most decimated assets fall in 1-3%.
    """
    return 0.02 * float(diagonal)

