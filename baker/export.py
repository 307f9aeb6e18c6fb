"""`low_baked.glb`: the low-poly mesh with the bake applied, and the exact tangents the bake used.

Any glTF viewer or engine that reads the TANGENT attribute decodes the normal map with the bake's own basis, so
it syncs by construction. The map is embedded green up (glTF's convention) whatever `green` the files use.
Other maps ride along where glTF has a slot: basecolor (baseColorTexture), ao (occlusionTexture), emissive.
"""
from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

from .mesh import Mesh

_FLOAT, _UINT32 = 5126, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963


def _weld(*columns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique rows of the corner attributes side by side: (first corner of each unique row, index per corner)."""
    joined = np.ascontiguousarray(np.concatenate([c.reshape(len(c), -1).astype(np.float32) for c in columns], 1))
    keys = joined.view(np.dtype((np.void, joined.dtype.itemsize * joined.shape[1]))).ravel()
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    return first, inverse.astype(np.uint32)


class _Builder:
    """Accumulates buffer views and accessors into one BIN chunk, 4-byte aligned."""

    def __init__(self):
        self.blob = bytearray()
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def view(self, data: bytes, target: int | None = None) -> int:
        while len(self.blob) % 4:
            self.blob.append(0)
        entry = {"buffer": 0, "byteOffset": len(self.blob), "byteLength": len(data)}
        if target is not None:
            entry["target"] = target
        self.blob.extend(data)
        self.views.append(entry)
        return len(self.views) - 1

    def accessor(self, array: np.ndarray, kind: str, component: int, target: int, bounds: bool = False) -> int:
        view = self.view(np.ascontiguousarray(array).tobytes(), target)
        entry = {"bufferView": view, "componentType": component, "count": int(len(array)), "type": kind}
        if bounds:
            entry["min"] = [float(v) for v in array.min(axis=0)]
            entry["max"] = [float(v) for v in array.max(axis=0)]
        self.accessors.append(entry)
        return len(self.accessors) - 1


def baked_glb(low: Mesh, tangents: np.ndarray, signs: np.ndarray, textures: dict[str, bytes],
              extras: dict | None = None) -> bytes:
    """The GLB bytes. textures: PNG bytes by glTF slot ("normal", "basecolor", "occlusion", "emissive")."""
    t = low.triangle_count
    positions = low.positions[low.triangles].reshape(-1, 3).astype(np.float32)
    normals = low.corner_normals.reshape(-1, 3).astype(np.float32)
    uvs = low.corner_uvs.reshape(-1, 2).astype(np.float32).copy()
    uvs[:, 1] = 1.0 - uvs[:, 1]  # glTF's texture origin is the top left
    tangent4 = np.concatenate([tangents.reshape(-1, 3), signs.reshape(-1, 1)], 1).astype(np.float32)
    first, index = _weld(positions, normals, uvs, tangent4)
    b = _Builder()
    attributes = {
        "POSITION": b.accessor(positions[first], "VEC3", _FLOAT, _ARRAY_BUFFER, bounds=True),
        "NORMAL": b.accessor(normals[first], "VEC3", _FLOAT, _ARRAY_BUFFER),
        "TANGENT": b.accessor(tangent4[first], "VEC4", _FLOAT, _ARRAY_BUFFER),
        "TEXCOORD_0": b.accessor(uvs[first], "VEC2", _FLOAT, _ARRAY_BUFFER),
    }
    indices = b.accessor(index.reshape(t * 3), "SCALAR", _UINT32, _ELEMENT_ARRAY_BUFFER)
    images, gl_textures = [], []
    material = {"name": "meshbake", "pbrMetallicRoughness": {"metallicFactor": 0.0, "roughnessFactor": 0.6}}
    for slot, png in textures.items():
        images.append({"bufferView": b.view(png), "mimeType": "image/png", "name": slot})
        gl_textures.append({"source": len(images) - 1, "sampler": 0})
        ref = {"index": len(gl_textures) - 1}
        if slot == "normal":
            material["normalTexture"] = ref
        elif slot == "basecolor":
            material["pbrMetallicRoughness"]["baseColorTexture"] = ref
        elif slot == "occlusion":
            material["occlusionTexture"] = ref
        elif slot == "emissive":
            material["emissiveTexture"] = ref
            material["emissiveFactor"] = [1.0, 1.0, 1.0]
    doc = {
        "asset": {"version": "2.0", "generator": "meshbake"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "name": Path(low.source).stem if low.source else "low"}],
        "meshes": [{"primitives": [{"attributes": attributes, "indices": indices, "material": 0, "mode": 4}]}],
        "materials": [material],
        "accessors": b.accessors,
        "bufferViews": b.views,
        "buffers": [{"byteLength": len(b.blob)}],
    }
    if images:
        doc.update(images=images, textures=gl_textures, samplers=[{"wrapS": 33071, "wrapT": 33071}])
    if extras:
        doc["extras"] = {"meshbake": extras}
    while len(b.blob) % 4:
        b.blob.append(0)
    text = json.dumps(doc, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    total = 12 + 8 + len(text) + 8 + len(b.blob)
    return b"".join([struct.pack("<4sII", b"glTF", 2, total), struct.pack("<I4s", len(text), b"JSON"), text,
                     struct.pack("<I4s", len(b.blob), b"BIN\x00"), bytes(b.blob)])
