"""Maps transferred from the high mesh's materials at the hit: basecolor, roughness, metallic, opacity, emissive, id.

At each hit the high triangle's material is looked up (`material_ids`), its corner UVs are blended with the hit's
barycentrics, and the texture is read there with bilinear filtering, wrap addressing and the OBJ convention
(v up: texel row = (1 − v)·H, texel centres at half-integers). Textures are decoded once per bake into linear
float (sRGB → linear for colour textures, as given for the metallic-roughness one) before any filtering, so
filtering and the accumulation's averaging both happen in linear light.

What each map is (glTF's metallic-roughness model; OBJ's MTL fills the same `Material` fields):
- basecolor: base_color factor × baseColorTexture (or map_Kd) × vertex colour, RGB, linear.
- opacity: `Material.opacity` (the loaders' alpha: MTL d / Tr, glTF baseColorFactor alpha unless OPAQUE) × the
  base colour texture's alpha × the vertex colour's alpha.
- roughness, metallic: the factor × the metallic-roughness texture's G (roughness) or B (metallic) channel.
- emissive: emissive factor × emissive texture (glTF: the factor scales the texture; a texture under a zero factor
  is black, as the spec says).
- id: a flat colour per high-poly mesh (when the high file holds several meshes) or else per material, from a
  fixed golden-ratio hue palette, so neighbouring ids get well-separated hues.
A missing or undecodable texture does not stop the bake: the map uses the factor alone there, and the report
says so under maps.<name>.warnings.
"""
from __future__ import annotations

import colorsys
import math

import numpy as np
from numba import njit, prange

GOLDEN = 0.6180339887498949
ID_SATURATION = 0.7
ID_VALUE = 0.9

# What each map reads: (texture field, decode sRGB?, use vertex colours?)
_SOURCES = {
    "basecolor": ("base_color_texture", True, True),
    "opacity": ("base_color_texture", True, True),
    "roughness": ("metallic_roughness_texture", False, False),
    "metallic": ("metallic_roughness_texture", False, False),
    "emissive": ("emissive_texture", True, False),
}


def srgb_to_linear(encoded):
    """The inverse sRGB transfer function (IEC 61966-2-1) on values in [0, 1], float64."""
    c = np.asarray(encoded, np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_texture(texture: np.ndarray, srgb: bool) -> np.ndarray:
    """(H, W, 4) uint8 to (H, W, 4) float32 in [0, 1]: RGB through the sRGB decode when `srgb`, alpha linear."""
    texture = np.asarray(texture)
    if texture.ndim != 3 or texture.shape[2] != 4 or texture.dtype != np.uint8:
        raise ValueError("texture must be (H, W, 4) uint8")
    table = np.arange(256, dtype=np.float64) / 255.0
    rgb_table = (srgb_to_linear(table) if srgb else table).astype(np.float32)
    out = np.empty(texture.shape, np.float32)
    out[..., :3] = rgb_table[texture[..., :3]]
    out[..., 3] = table.astype(np.float32)[texture[..., 3]]
    return out


# --------------------------------------------------------------------------------------------------------------
# The sampling kernel
# --------------------------------------------------------------------------------------------------------------


@njit(cache=True, inline="always")
def _wrap(i, n):
    i = i % n
    return i + n if i < 0 else i


@njit(cache=True, nogil=True, inline="always")
def _bilinear(flat, offset, width, height, u, v):
    """Bilinear RGBA at (u, v), wrap addressing, v up. Returns (ok, r, g, b, a); ok is False for bad UVs."""
    x = u * width - 0.5
    y = (1.0 - v) * height - 0.5
    if not (abs(x) < 1e15 and abs(y) < 1e15):
        return False, 1.0, 1.0, 1.0, 1.0
    fx0 = math.floor(x)
    fy0 = math.floor(y)
    tx = x - fx0
    ty = y - fy0
    x0 = _wrap(np.int64(fx0), width)
    y0 = _wrap(np.int64(fy0), height)
    x1 = x0 + 1 if x0 + 1 < width else 0
    y1 = y0 + 1 if y0 + 1 < height else 0
    w00 = (1.0 - tx) * (1.0 - ty)
    w10 = tx * (1.0 - ty)
    w01 = (1.0 - tx) * ty
    w11 = tx * ty
    a = offset + (y0 * width + x0) * 4
    b = offset + (y0 * width + x1) * 4
    c = offset + (y1 * width + x0) * 4
    d = offset + (y1 * width + x1) * 4
    r = w00 * flat[a] + w10 * flat[b] + w01 * flat[c] + w11 * flat[d]
    g = w00 * flat[a + 1] + w10 * flat[b + 1] + w01 * flat[c + 1] + w11 * flat[d + 1]
    bl = w00 * flat[a + 2] + w10 * flat[b + 2] + w01 * flat[c + 2] + w11 * flat[d + 2]
    al = w00 * flat[a + 3] + w10 * flat[b + 3] + w01 * flat[c + 3] + w11 * flat[d + 3]
    return True, r, g, bl, al


@njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def _sample_materials(flat, meta, factors, material_ids, uvs, has_uvs, colors, has_colors, hit_tri, hit_bary, out):
    for f in prange(hit_tri.shape[0]):
        h = hit_tri[f]
        if h < 0:
            for k in range(4):
                out[f, k] = 0.0
            continue
        m = material_ids[h]
        b1 = np.float64(hit_bary[f, 0])
        b2 = np.float64(hit_bary[f, 1])
        b0 = 1.0 - b1 - b2
        t0 = 1.0
        t1 = 1.0
        t2 = 1.0
        t3 = 1.0
        if has_uvs and meta[m, 3] != 0:
            u = b0 * uvs[h, 0, 0] + b1 * uvs[h, 1, 0] + b2 * uvs[h, 2, 0]
            v = b0 * uvs[h, 0, 1] + b1 * uvs[h, 1, 1] + b2 * uvs[h, 2, 1]
            ok, t0, t1, t2, t3 = _bilinear(flat, meta[m, 0], meta[m, 1], meta[m, 2], u, v)
        for k in range(4):
            texel = t0 if k == 0 else (t1 if k == 1 else (t2 if k == 2 else t3))
            value = factors[m, k] * texel
            if has_colors:
                value *= b0 * colors[h, 0, k] + b1 * colors[h, 1, k] + b2 * colors[h, 2, k]
            out[f, k] = value


def sample_materials(textures, factors, material_ids, corner_uvs, corner_colors, hit_tri, hit_bary) -> np.ndarray:
    """RGBA per sample: factors[m] × texture m at the hit's UV (where there is one) × vertex colour (if given).

    textures: one (H, W, 4) float32 linear array or None per material; factors (M, 4); material_ids (T,);
    corner_uvs (T, 3, 2) or None; corner_colors (T, 3, 4) or None. Returns (F, 4) float32, zeros for misses.
    """
    factors = np.ascontiguousarray(factors, np.float64)
    material_ids = np.ascontiguousarray(material_ids, np.int32)
    if factors.ndim != 2 or factors.shape[1] != 4 or len(textures) != len(factors):
        raise ValueError("factors must be (M, 4) with one texture entry per material")
    if len(material_ids) and not (material_ids.min() >= 0 and material_ids.max() < len(factors)):
        raise ValueError("material id out of range")
    hit_tri = np.ascontiguousarray(hit_tri, np.int32)
    if len(hit_tri) and not int(hit_tri.max(initial=-1)) < len(material_ids):
        raise ValueError("hit triangle index out of range")
    meta = np.zeros((len(factors), 4), np.int64)
    pieces, offset = [], 0
    for m, tex in enumerate(textures):
        if tex is None:
            continue
        tex = np.ascontiguousarray(tex, np.float32)
        if tex.ndim != 3 or tex.shape[2] != 4 or tex.shape[0] < 1 or tex.shape[1] < 1:
            raise ValueError("textures must be (H, W, 4)")
        meta[m] = (offset, tex.shape[1], tex.shape[0], 1)
        pieces.append(tex.reshape(-1))
        offset += tex.size
    flat = np.concatenate(pieces) if pieces else np.zeros(4, np.float32)
    has_uvs = corner_uvs is not None
    uvs = np.ascontiguousarray(corner_uvs, np.float64) if has_uvs else np.zeros((1, 3, 2))
    has_colors = corner_colors is not None
    colors = np.ascontiguousarray(corner_colors, np.float32) if has_colors else np.zeros((1, 3, 4), np.float32)
    out = np.empty((len(hit_tri), 4), np.float32)
    _sample_materials(flat, meta, factors, material_ids, uvs, has_uvs, colors, has_colors, hit_tri,
                      np.ascontiguousarray(hit_bary, np.float32), out)
    return out


# --------------------------------------------------------------------------------------------------------------
# Per-bake inputs: decoded textures and factors, once per bake
# --------------------------------------------------------------------------------------------------------------


def _factors(name: str, material) -> tuple[float, float, float, float]:
    if name in ("basecolor", "opacity"):
        r, g, b, _ = material.base_color
        return (r, g, b, material.opacity)
    if name in ("roughness", "metallic"):
        return (1.0, material.roughness, material.metallic, 1.0)
    r, g, b = material.emissive
    return (r, g, b, 1.0)


def _inputs(ctx, name: str):
    """(textures, factors, use vertex colours, warnings) for one map, memoised per bake."""
    field, srgb, colours = _SOURCES[name]
    key = ("transfer", field, name in ("roughness", "metallic"))
    memo = ctx.cache.get(key)
    if memo is not None:
        return memo
    from .errors import MeshError
    from .io.images import texture_array

    decoded = ctx.cache.setdefault("decoded_textures", {})
    textures, factors, warnings = [], [], []
    high = ctx.high
    for material in high.materials:
        factors.append(_factors(name, material))
        source = getattr(material, field, None)
        tex = None
        if source is not None:
            if high.corner_uvs is None:
                warnings.append(f"material {material.name!r} has a texture but the high mesh has no UVs: "
                                "its factor alone is used")
            else:
                cache_key = (id(source), srgb)
                if cache_key not in decoded:
                    try:
                        decoded[cache_key] = (source, linear_texture(texture_array(source), srgb))
                    except MeshError as error:
                        decoded[cache_key] = (source, None)
                        warnings.append(f"material {material.name!r}: {error.detail}; its factor alone is used")
                tex = decoded[cache_key][1]
        textures.append(tex)
    memo = (textures, np.asarray(factors, np.float64).reshape(-1, 4), colours and high.corner_colors is not None,
            warnings)
    ctx.cache[key] = memo
    return memo


def _sample(ctx, hits, name: str) -> np.ndarray:
    textures, factors, colours, _ = _inputs(ctx, name)
    high = ctx.high
    return sample_materials(textures, factors, high.material_ids, high.corner_uvs,
                            high.corner_colors if colours else None, hits.triangle, hits.bary)


def _write(out, hits, values):
    out[...] = 0.0
    out[:, :values.shape[1]] = values
    out[hits.triangle < 0] = 0.0


def sample_basecolor(ctx, frags, hits, out):
    _write(out, hits, _sample(ctx, hits, "basecolor")[:, :3])


def sample_opacity(ctx, frags, hits, out):
    _write(out, hits, _sample(ctx, hits, "opacity")[:, 3:4])


def sample_roughness(ctx, frags, hits, out):
    _write(out, hits, _sample(ctx, hits, "roughness")[:, 1:2])


def sample_metallic(ctx, frags, hits, out):
    _write(out, hits, _sample(ctx, hits, "metallic")[:, 2:3])


def sample_emissive(ctx, frags, hits, out):
    _write(out, hits, _sample(ctx, hits, "emissive")[:, :3])


def _resolve(ctx, mean, report_maps, name, channels):
    entry = {"encoding": ("linear" if ctx.settings.format == "exr" or name not in ("basecolor", "emissive")
                          else "sRGB in the file (linear light in the image)")}
    warnings = _inputs(ctx, name)[3]
    if warnings:
        entry["warnings"] = warnings
    report_maps[name] = entry
    image = mean[..., :channels]
    if ctx.settings.format == "exr" and name == "emissive":
        return np.maximum(image, 0.0).astype(np.float32)  # emission may exceed 1
    return np.clip(image, 0.0, 1.0).astype(np.float32)


def resolve_basecolor(ctx, mean, covered, report_maps):
    return _resolve(ctx, mean, report_maps, "basecolor", 3)


def resolve_emissive(ctx, mean, covered, report_maps):
    return _resolve(ctx, mean, report_maps, "emissive", 3)


def resolve_opacity(ctx, mean, covered, report_maps):
    return _resolve(ctx, mean, report_maps, "opacity", 1)


def resolve_roughness(ctx, mean, covered, report_maps):
    return _resolve(ctx, mean, report_maps, "roughness", 1)


def resolve_metallic(ctx, mean, covered, report_maps):
    return _resolve(ctx, mean, report_maps, "metallic", 1)


# --------------------------------------------------------------------------------------------------------------
# id
# --------------------------------------------------------------------------------------------------------------


def palette(count: int) -> np.ndarray:
    """(count, 3) sRGB-encoded colours: hue k·φ⁻¹ (mod 1), fixed saturation and value. Index 0 is red."""
    return np.array([colorsys.hsv_to_rgb((k * GOLDEN) % 1.0, ID_SATURATION, ID_VALUE) for k in range(count)],
                    np.float64).reshape(-1, 3)


def id_keys(high) -> tuple[str, np.ndarray, list[str]]:
    """What the id map colours by: ("mesh", per-triangle ids, names) when the high file holds more than one mesh,
    else ("material", ids, names)."""
    mesh_ids = np.asarray(high.mesh_ids)
    if len(np.unique(mesh_ids)) > 1:
        return "mesh", mesh_ids, list(high.mesh_names)
    return "material", np.asarray(high.material_ids), [m.name for m in high.materials]


def _id_inputs(ctx):
    memo = ctx.cache.get("id")
    if memo is None:
        by, ids, names = id_keys(ctx.high)
        count = max(int(ids.max(initial=0)) + 1, len(names), 1)
        colours = palette(count)
        memo = (by, np.ascontiguousarray(ids, np.int32), names, colours,
                np.ascontiguousarray(srgb_to_linear(colours), np.float32))
        ctx.cache["id"] = memo
    return memo


def sample_id(ctx, frags, hits, out):
    _, ids, _, _, linear = _id_inputs(ctx)
    tri = hits.triangle
    values = np.zeros((len(tri), 3), np.float32)
    hit = tri >= 0
    values[hit] = linear[ids[tri[hit]]]
    _write(out, hits, values)


def resolve_id(ctx, mean, covered, report_maps):
    by, ids, names, colours, _ = _id_inputs(ctx)
    used = np.unique(ids)
    report_maps["id"] = {"by": by, "colors": {
        (names[k] if k < len(names) else str(k)): "#%02x%02x%02x" % tuple(int(round(c * 255)) for c in colours[k])
        for k in used.tolist()}}
    return np.clip(mean[..., :3], 0.0, 1.0).astype(np.float32)
