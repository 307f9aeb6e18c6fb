"""Texture decoding with limits: PNG and JPEG to (H, W, 4) uint8, row 0 at the top of the image.

How materials hold textures: the mesh readers never decode. A texture field of `baker.mesh.Material`
(`base_color_texture`, `metallic_roughness_texture`, `emissive_texture`) holds either None or a
`Texture`: a handle on a file path (OBJ's map_Kd, a glTF image URI) or on encoded bytes (an image
embedded in a GLB or a data: URI). `Texture.load()` decodes on first use and caches the array.
Consumers should call `texture_array(material.base_color_texture)`, which also accepts a plain path
or an already decoded array, so code that builds a `Material` by hand keeps working.

Decompression bombs: the pixel count that an image's header declares is checked against a limit
(default `MAX_PIXELS`, 64 Mi pixels, so an 8192 x 8192 texture passes) BEFORE any pixel is decoded.
Pillow's own bomb check (about 179 MP, a process-wide setting this module does not change) also
applies, so a limit configured above it is capped there. Every failure is a `MeshError` naming the
image. Pillow is imported only when a texture is actually decoded.
"""
from __future__ import annotations

import io
import os
import warnings
from pathlib import Path

import numpy as np

from baker.errors import MeshError

MAX_PIXELS = 64 * 1024 * 1024
FORMATS = ("PNG", "JPEG")


class Texture:
    """A texture that is decoded on first use. Exactly one of `path` and `data` is set."""

    __slots__ = ("path", "data", "name", "_array")

    def __init__(self, *, path: str | os.PathLike | None = None, data: bytes | None = None, name: str = ""):
        if (path is None) == (data is None):
            raise ValueError("Texture needs exactly one of path and data")
        self.path = Path(path) if path is not None else None
        self.data = bytes(data) if data is not None else None
        self.name = name or (str(self.path) if self.path is not None else "embedded image")
        self._array = None

    def load(self, *, max_pixels: int | None = None) -> np.ndarray:
        """The decoded (H, W, 4) uint8 array, cached after the first call."""
        if self._array is None:
            source = self.path if self.path is not None else self.data
            self._array = decode_image(source, max_pixels=max_pixels, name=self.name)
        return self._array

    def __repr__(self) -> str:
        where = f"path={str(self.path)!r}" if self.path is not None else f"{len(self.data)} bytes"
        return f"Texture({self.name!r}, {where})"


def _open(source, name: str):
    from PIL import Image, UnidentifiedImageError  # lazy: Pillow costs import time

    if isinstance(source, (bytes, bytearray, memoryview)):
        fp = io.BytesIO(bytes(source))
    else:
        try:
            if not Path(source).is_file():
                raise MeshError(f"{name}: image file not found (or not a regular file)")
            with open(source, "rb") as fh:
                fp = io.BytesIO(fh.read())
        except OSError as exc:
            raise MeshError(f"{name}: cannot read image: {exc.strerror or exc}") from None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            return Image.open(fp, formats=FORMATS)
    except Image.DecompressionBombError as exc:
        fp.close()
        raise MeshError(f"{name}: image refused as a decompression bomb: {exc}") from None
    except UnidentifiedImageError:
        fp.close()
        raise MeshError(f"{name}: not a PNG or JPEG image (or its header is corrupt)") from None
    except (OSError, ValueError, SyntaxError, EOFError) as exc:  # Pillow's header parsers raise these
        fp.close()
        raise MeshError(f"{name}: corrupt image header: {exc}") from None


def image_size(source, *, name: str | None = None) -> tuple[int, int]:
    """(width, height) from the header alone, without decoding pixels."""
    name = name or str(source if not isinstance(source, (bytes, bytearray, memoryview)) else "embedded image")
    with _open(source, name) as im:
        return im.size


def decode_image(source, *, max_pixels: int | None = None, name: str | None = None) -> np.ndarray:
    """Decode a PNG or JPEG (a path or its bytes) to a C-contiguous (H, W, 4) uint8 RGBA array.

    The header's declared size is checked against `max_pixels` (default MAX_PIXELS) before decoding.
    Grey, palette and RGB images gain alpha 255; 16-bit greys are reduced to their high byte.
    """
    limit = MAX_PIXELS if max_pixels is None else int(max_pixels)
    if name is None:
        name = "embedded image" if isinstance(source, (bytes, bytearray, memoryview)) else str(source)
    im = _open(source, name)
    with im:
        w, h = im.size
        if w <= 0 or h <= 0:
            raise MeshError(f"{name}: image has no pixels ({w}x{h})")
        if w * h > limit:
            raise MeshError(
                f"{name}: image header declares {w}x{h} = {w * h:,} pixels, more than the limit of "
                f"{limit:,}; refused before decoding"
            )
        try:
            im.load()
            if im.mode in ("I;16", "I;16B", "I;16L", "I;16N", "I"):
                grey = np.asarray(im)
                grey = (grey.astype(np.int64) >> 8).clip(0, 255)  # PNG 16-bit grey opens as I;16 or I
                grey = grey.astype(np.uint8)
                out = np.empty(grey.shape + (4,), np.uint8)
                out[..., :3] = grey[..., None]
                out[..., 3] = 255
                return out
            rgba = im if im.mode == "RGBA" else im.convert("RGBA")
            out = np.asarray(rgba, dtype=np.uint8)
        except (OSError, ValueError, SyntaxError, EOFError) as exc:
            raise MeshError(f"{name}: cannot decode image (truncated or corrupt): {exc}") from None
    if out.shape != (h, w, 4):
        raise MeshError(f"{name}: decoded to an unexpected shape {out.shape}")
    return np.ascontiguousarray(out)


def texture_array(value, *, max_pixels: int | None = None) -> np.ndarray | None:
    """Whatever a Material's texture field holds (None, Texture, path, bytes or array) as (H, W, 4) uint8."""
    if value is None:
        return None
    if isinstance(value, Texture):
        return value.load(max_pixels=max_pixels)
    if isinstance(value, np.ndarray):
        arr = value
        if arr.ndim == 2:
            arr = arr[..., None]
        if arr.ndim != 3 or arr.shape[2] not in (1, 2, 3, 4):
            raise MeshError(f"texture array has shape {value.shape}; expected (H, W, 1..4)")
        if arr.dtype != np.uint8:
            raise MeshError(f"texture array has dtype {arr.dtype}; expected uint8")
        c = arr.shape[2]
        if c == 4:
            return np.ascontiguousarray(arr)
        out = np.empty(arr.shape[:2] + (4,), np.uint8)
        if c in (1, 2):
            out[..., :3] = arr[..., :1]
            out[..., 3] = arr[..., 1] if c == 2 else 255
        else:
            out[..., :3] = arr
            out[..., 3] = 255
        return out
    if isinstance(value, (bytes, bytearray, memoryview)):
        return decode_image(bytes(value), max_pixels=max_pixels)
    if isinstance(value, (str, os.PathLike)):
        return decode_image(Path(value), max_pixels=max_pixels)
    raise MeshError(f"cannot use {type(value).__name__} as a texture")
