"""Browser-sized PNG previews of a job's maps (EXR included), and its uploaded inputs, for the dashboard.

A preview is made once per map and size, stored beside the result (results/<key>/preview-…png, so the retention
sweep removes it with the result) and served from there afterwards. PNG maps are box-reduced by Pillow on their
stored (encoded) values; EXR maps are read with OpenEXR as floats and shrunk by baker.encode.to_preview_png, with
the sRGB transfer applied to colour maps. The maps measured in object-space units (height, curvature, thickness)
hold raw values in EXR, and any EXR may leave [0, 1]: those are shown stretched over their own range, and the
preview says so (`scale`), since clipped to [0, 1] they would be all but black.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import BinaryIO

import numpy as np

from .errors import Gone, InvalidRequest, NotFound
from .jobs import service as jobs
from .jobs.service import result_prefix

MIN_SIDE, MAX_SIDE, DEFAULT_SIDE = 16, 2048, 512
RAW_IN_EXR = frozenset({"height", "curvature", "thickness"})  # baker/maps.py: raw object-space values in EXR
INPUT_MEDIA_TYPES = {"obj": "text/plain", "gltf": "model/gltf+json", "glb": "model/gltf-binary",
                     "usda": "text/plain", "usdz": "model/vnd.usdz+zip"}


@dataclass
class Preview:
    png: bytes
    scale: tuple[float, float] | None  # the value range stretched to 0..1, when the map's values leave [0, 1]


def _colorspace(map_name: str) -> str:
    from baker.maps import REGISTRY

    entry = REGISTRY.get(map_name)
    return entry.colorspace if entry is not None else "linear"


def _png_preview(path_or_file, max_side: int) -> Preview:
    from PIL import Image

    from baker.encode import to_preview_png

    with Image.open(path_or_file) as im:
        if im.mode in ("I;16", "I;16B", "I;16L", "I"):
            a = np.asarray(im, dtype=np.float32) / 65535.0  # 16-bit grey: to_preview_png shrinks it
            return Preview(to_preview_png(a, max_side, "linear"), None)
        if im.mode not in ("L", "LA", "RGB", "RGBA"):
            im = im.convert("RGBA" if "A" in im.getbands() else "RGB")
        factor = math.ceil(max(im.size) / max_side)
        if factor > 1:
            im = im.reduce(factor)  # a box filter, in C, on the encoded 8-bit values
        a = np.asarray(im, dtype=np.float32) / 255.0
    if a.ndim == 3 and a.shape[2] == 2:  # grey + alpha: show the grey
        a = a[:, :, :1]
    # Values are already encoded as the file stores them: write them as they are.
    return Preview(to_preview_png(a, max_side, "linear"), None)


def _exr_preview(path: str, colorspace: str, max_side: int, stretch: bool = False) -> Preview:
    import OpenEXR

    from baker.encode import to_preview_png

    with OpenEXR.File(path, separate_channels=True) as exr:
        channels = {name: np.asarray(ch.pixels, dtype=np.float32) for name, ch in exr.channels().items()}
    names = [n for n in ("R", "G", "B") if n in channels] or [n for n in ("Y",) if n in channels] \
        or sorted(channels)[:3]
    if not names:
        raise InvalidRequest("the EXR has no channels to show")
    img = np.stack([channels[n] for n in names], axis=2)
    img = np.nan_to_num(img, nan=0.0, posinf=0.0, neginf=0.0)
    lo, hi = float(img.min()), float(img.max())
    scale = None
    if stretch or lo < -1e-6 or hi > 1.0 + 1e-6:
        scale = (lo, hi)
        img = (img - lo) / ((hi - lo) or 1.0)
        colorspace = "linear"
    return Preview(to_preview_png(img, max_side, colorspace), scale)


def preview(svc, job_id: str, owner: str, filename: str, max_side: int = DEFAULT_SIDE) -> Preview:
    """The preview PNG of one output map, at most max_side texels on its longer side."""
    if not (MIN_SIDE <= max_side <= MAX_SIDE):
        raise InvalidRequest(f"max_side must be {MIN_SIDE} to {MAX_SIDE}", field="max_side")
    if not filename.endswith((".png", ".exr")):
        raise NotFound(f"{filename!r} is not a map; previews are made of .png and .exr outputs")
    ref = jobs.open_output(svc, job_id, owner, filename)  # checks the name, the owner, expiry and presence
    job = jobs.get(svc, job_id, owner)
    map_name = next((o["map"] for o in job.outputs or [] if o["filename"] == filename), filename.rsplit(".", 1)[0])
    stem, ext = filename.rsplit(".", 1)
    cache = result_prefix(job.result_key) + f"preview-{stem}-{ext}-{max_side}.png"
    meta = cache[:-4] + ".json"
    if svc.storage.exists(cache):
        scale = None
        if svc.storage.exists(meta):
            scale = tuple(json.loads(svc.storage.get(meta))["scale"])
        return Preview(svc.storage.get(cache), scale)

    if ext == "png":
        with svc.storage.open(ref.key) as f:
            result = _png_preview(f, max_side)
    else:
        if ref.path is not None:
            result = _exr_preview(str(ref.path), _colorspace(map_name), max_side, map_name in RAW_IN_EXR)
        else:  # OpenEXR reads files by name: copy the object out first
            import tempfile

            with tempfile.NamedTemporaryFile(suffix=".exr") as tmp, svc.storage.open(ref.key) as src:
                while chunk := src.read(1 << 20):
                    tmp.write(chunk)
                tmp.flush()
                result = _exr_preview(tmp.name, _colorspace(map_name), max_side, map_name in RAW_IN_EXR)

    with svc.files_lock:  # not while a sweep removes this result: store only beside a whole result
        if svc.storage.exists(result_prefix(job.result_key) + "report.json"):
            if result.scale is not None:
                svc.storage.put(meta, json.dumps({"scale": list(result.scale)}).encode())
            svc.storage.put(cache, result.png)
    return result


@dataclass
class InputRef:
    filename: str
    media_type: str
    file: BinaryIO


def open_input(svc, job_id: str, owner: str, role: str) -> InputRef:
    """One of a job's uploaded files as it was sent (a .zip stays a .zip), for the dashboard's 3D view."""
    job = jobs.get(svc, job_id, owner)
    spec = (job.inputs or {}).get(role)
    if spec is None:
        raise NotFound(f"bake {job_id} has no {role} input")
    media = "application/zip" if spec.get("archive") else INPUT_MEDIA_TYPES.get(spec.get("format"),
                                                                                  "application/octet-stream")
    try:
        f = svc.storage.open(spec["key"])
    except KeyError:
        raise Gone(f"the {role} upload of bake {job_id} is no longer stored (MESHBAKE_RETENTION_SECONDS)") from None
    return InputRef(spec["filename"], media, f)
