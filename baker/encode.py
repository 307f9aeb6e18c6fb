"""Writing maps to files: 8/16-bit PNG (our own encoder), OpenEXR, masks, and dashboard previews.

Conventions for every writer here:

* ``image`` is float ``(H, W, C)`` with C in {1, 3, 4} (a 2-D array is taken as C = 1), row 0 is the
  top of the image. PNG clips values to [0, 1] and writes NaN as 0.
* PNG quantises with ``round(v * 255)`` / ``round(v * 65535)``. For float32 input in [0, 1] the
  product is exact in float64 and is never a tie except at v = 0.5, so round-half-up (what the
  kernel does) and Python's round-half-even agree on every input.
* ``colorspace="srgb"`` applies the sRGB transfer function (IEC 61966-2-1) before quantising
  and tags the PNG with an sRGB chunk; ``"linear"`` (data and normal maps) writes values as given.
  EXR always stores the float values exactly as given, whatever the colorspace, unclipped: the maps
  in object-space units (height, curvature, thickness) keep their raw values there.

Why the PNG encoder is ours: Pillow cannot write 16-bit RGB and pypng is slow. Rows are quantised
and filtered by a parallel numba kernel, then the scanline bytes are deflated in chunks on a thread
pool (zlib releases the GIL), each chunk ending in a sync flush so that the pieces form one zlib
stream. The Adler-32 is computed by the kernel per band of rows while the band is in cache (a
vectorised sum, cheaper than zlib.adler32) and the band checksums are combined. Each piece is its own IDAT chunk,
so nothing large is ever concatenated. The filter (up under ISA-L, Paeth under zlib) and zlib settings (level 1,
Z_RLE) were chosen by measurement on baked-looking normal maps: see ``_FILTER_ISAL``, ``_FILTER_ZLIB`` and
``_ZSTRATEGY``. The deflate threads are kept from image to image (``_deflate_pool``).

OpenEXR, Pillow and pypng are never imported here at module level; only ``exr`` imports OpenEXR.
"""
from __future__ import annotations

import functools
import os
import struct
import sys
import threading
import zlib
from pathlib import Path

import numpy as np
from numba import njit, prange

__all__ = ["FORMATS", "COLORSPACES", "PngStream", "write_image", "write_mask", "encode_png", "to_preview_png", "srgb_encode"]

FORMATS = ("png8", "png16", "exr")
COLORSPACES = ("linear", "srgb")

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_COLOR_TYPE = {1: 0, 3: 2, 4: 6}  # channels -> PNG colour type (grey, RGB, RGBA)

# PNG filter for every row, by deflater (see _deflater). Measured on 2048² UV-layout normal maps (charts on a
# flat background), deflated by zlib with Z_RLE: 16-bit smooth: none 18.1 MB, up 8.2, sub 8.6, Paeth 7.6; 16-bit
# with noise: up 9.41, Paeth 9.42; 8-bit: up 0.83, Paeth 0.80. Paeth is never worse than ~1% and up to 7% better.
_FILTER_ZLIB = 4
# ISA-L turns that round: up beat Paeth on every map of Spot and the sphere at 2048², in both time (filter and
# deflate: 10 to 40% less CPU time, e.g. the tangent normal map 66 against 86 ms at 16 bits) and size at 16 bits
# (2 to 13% smaller: 7.87 against 8.29 MB; the sphere's object-space map 9.98 against 11.50), within 1% at 8 bits.
_FILTER_ISAL = 2
# zlib: Z_RLE beat the default strategy at levels 1-3 on those maps in both size and speed
# (16-bit smooth, Paeth: L1 7.81 MB 217 ms, L2 7.71 MB 241 ms, RLE 7.64 MB 140 ms).
_ZLEVEL = 1
_ZSTRATEGY = zlib.Z_RLE
_ZLIB_HEADER = b"\x78\x01"  # deflate, 32 KiB window, "fastest" level; (0x78 * 256 + 0x01) % 31 == 0
_WINDOW = 32768
_ROW_BAND = 32  # rows per parallel task of the filter kernel (the row above each band is redone)
_SERIAL_BYTES = 1 << 20  # below this many scanline bytes, deflate in one piece on this thread
_MIN_CHUNK = 1 << 20
_ADLER_MOD = 65521
_LITTLE = sys.byteorder == "little"  # PNG's samples are big-endian


# --------------------------------------------------------------------------------------------
# validation


def _check_colorspace(colorspace: str) -> None:
    if colorspace not in COLORSPACES:
        raise ValueError(f"colorspace must be one of {COLORSPACES}, not {colorspace!r}")


def _as_image(image) -> np.ndarray:
    """(H, W, C) float32, C-contiguous; C in {1, 3, 4}."""
    a = np.asarray(image)
    if a.ndim == 2:
        a = a[:, :, None]
    if a.ndim != 3 or a.shape[2] not in (1, 3, 4):
        raise ValueError(f"image must be (H, W, C) with C in 1, 3, 4; got shape {a.shape}")
    if a.shape[0] < 1 or a.shape[1] < 1:
        raise ValueError(f"image must be at least 1x1; got shape {a.shape}")
    if not np.issubdtype(a.dtype, np.floating):
        raise TypeError(f"image must hold floats in [0, 1]; got dtype {a.dtype}")
    return np.ascontiguousarray(a, dtype=np.float32)


# --------------------------------------------------------------------------------------------
# sRGB


def srgb_encode(linear):
    """The sRGB transfer function (linear light -> encoded), float64, on values clipped to [0, 1]."""
    v = np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0)
    return np.where(v <= 0.0031308, 12.92 * v, 1.055 * np.power(v, 1.0 / 2.4) - 0.055)


@functools.lru_cache(maxsize=2)
def _srgb_tables(maxval: int):
    """Exact lookup tables for q(v) = floor(srgb_encode(v) * maxval + 0.5) over float32 v in [0, 1].

    thresholds[k] (k = 1..maxval) is the smallest float32 v with q(v) >= k, found by bisection over
    float32 bit patterns (which order like the values for v >= 0); thresholds[maxval + 1] = inf.
    start[b] = q(b / grid): the code at the start of bucket b; the kernel walks up from there, which
    takes at most one or two steps because no bucket spans more than about one code.
    """
    k = np.arange(1, maxval + 1)
    lo = np.zeros(maxval, np.int64)
    hi = np.full(maxval, 0x3F800000, np.int64)  # bits of 1.0f, where q = maxval
    while np.any(lo < hi):
        mid = (lo + hi) // 2
        v = mid.astype(np.uint32).view(np.float32)
        ok = np.floor(srgb_encode(v) * maxval + 0.5) >= k
        hi = np.where(ok, mid, hi)
        lo = np.where(ok, lo, mid + 1)
    thresholds = np.empty(maxval + 2, np.float32)
    thresholds[0] = -np.inf
    thresholds[1:-1] = lo.astype(np.uint32).view(np.float32)
    thresholds[-1] = np.inf
    grid = 1 << 20 if maxval > 255 else 1 << 14
    starts = np.arange(grid + 1, dtype=np.float64) / grid
    start = np.searchsorted(thresholds[1:-1], starts.astype(np.float32), side="right").astype(np.int32)
    return thresholds, start, float(grid)


_NO_TABLE_F = np.empty(0, np.float32)
_NO_TABLE_I = np.empty(0, np.int32)


# --------------------------------------------------------------------------------------------
# kernels


@njit(cache=True, nogil=True)
def _filter_row(cur, prev, dst, bpp, filt):
    """PNG-filter one row of raw bytes `cur` (row above: `prev`) into dst = [filter type, bytes...].

    Loops index shifted slices with the bare loop variable so that numba drops its negative-index
    checks and LLVM vectorises them (Paeth: 3.5 -> 0.7 ns per byte).
    """
    n = cur.size
    dst[0] = filt
    out = dst[1:]
    if filt == 0:
        for i in range(n):
            out[i] = cur[i]
        return
    first = min(bpp, n)
    if filt == 1:
        for i in range(first):
            out[i] = cur[i]
    else:  # up and Paeth: left and upper-left are 0 in the first pixel, where Paeth predicts "up"
        for i in range(first if filt == 4 else n):
            out[i] = (np.int32(cur[i]) - np.int32(prev[i])) & 255
    if filt == 2 or n <= bpp:
        return
    m = n - bpp
    left = cur[:m]
    here = cur[bpp:]
    up = prev[bpp:]
    upleft = prev[:m]
    rest = out[bpp:]
    if filt == 1:
        for j in range(m):
            rest[j] = (np.int32(here[j]) - np.int32(left[j])) & 255
    else:
        for j in range(m):
            a = np.int32(left[j])
            b = np.int32(up[j])
            c = np.int32(upleft[j])
            pa = abs(b - c)
            pb = abs(a - c)
            pc = abs(a + b - 2 * c)
            bc = b if pb <= pc else c
            pred = a if pa <= min(pb, pc) else bc
            rest[j] = (np.int32(here[j]) - pred) & 255


@njit(cache=True, nogil=True)
def _quantise_row(row, maxval, thresholds, start, grid, q):
    """Clip a row of float32 samples to [0, 1] (NaN -> 0) and quantise to 0..maxval into q."""
    n = row.size
    if thresholds.size == 0:
        for i in range(n):
            v = np.float64(row[i])
            v = v if v > 0.0 else 0.0
            v = v if v < 1.0 else 1.0
            q[i] = np.int32(v * maxval + 0.5)
    else:
        for i in range(n):
            v = row[i]
            v = v if v > 0.0 else np.float32(0.0)
            v = v if v < 1.0 else np.float32(1.0)
            k = start[np.int64(np.float64(v) * grid)]
            while v >= thresholds[k + 1]:
                k += 1
            q[i] = k


@njit(cache=True, nogil=True)
def _adler32_rows(rows):
    """Adler-32 (started from 1) of a C-contiguous 2-D uint8 block read row after row.

    Per run of n <= 4096 bytes: a += sum(x), b += n * a + sum((n - i) * x_i), which LLVM vectorises
    (unlike a += x; b += a). 4096 keeps sum((n - i) * x_i) <= 255 * 4096 * 4097 / 2 < 2^32: uint32 lanes.
    """
    flat = rows.reshape(rows.size)
    a = np.int64(1)
    b = np.int64(0)
    total = flat.size
    pos = 0
    while pos < total:
        n = min(4096, total - pos)
        block = flat[pos : pos + n]
        s1 = np.uint32(0)
        s2 = np.uint32(0)
        for i in range(n):
            x = np.uint32(block[i])
            s1 += x
            s2 += np.uint32(n - i) * x
        b = (b + n * a + np.int64(s2)) % 65521
        a = (a + np.int64(s1)) % 65521
        pos += n
    return (b << 16) | a


@njit(cache=True, nogil=True, parallel=True)
def _png_rows_float(img, channels, maxval, thresholds, start, grid, filt, above, last):
    """(H, W*C) float32 -> (H, 1 + W*C*bytes) filtered PNG scanlines, and each band's Adler-32. Parallel over
    bands of rows. above: the raw bytes of the row above row 0 (zeros for a whole image; a streamed band gets
    its predecessor's last row); the raw bytes of the last row are written into `last`."""
    h, n = img.shape
    bps = 2 if maxval > 255 else 1
    rb = n * bps
    bpp = channels * bps
    out = np.empty((h, rb + 1), np.uint8)
    nbands = (h + _ROW_BAND - 1) // _ROW_BAND
    adlers = np.empty(nbands, np.int64)
    for band in prange(nbands):
        y0 = band * _ROW_BAND
        y1 = min(h, y0 + _ROW_BAND)
        prev = np.zeros(rb, np.uint8)
        if y0 == 0:
            prev[:] = above
        cur = np.empty(rb, np.uint8)
        q = np.empty(n, np.int32)
        for y in range(max(0, y0 - 1), y1):
            _quantise_row(img[y], maxval, thresholds, start, grid, q)
            if bps == 2:  # big-endian samples, stored two bytes at once (12% of the kernel's time, against bytes)
                c16 = cur.view(np.uint16)
                for i in range(n):
                    v = np.uint16(q[i])
                    c16[i] = (v >> np.uint16(8)) | (v << np.uint16(8)) if _LITTLE else v
            else:
                for i in range(n):
                    cur[i] = q[i]
            if y >= y0:
                _filter_row(cur, prev, out[y], bpp, filt)
            if y == h - 1:
                last[:] = cur
            prev, cur = cur, prev
        adlers[band] = _adler32_rows(out[y0:y1])  # while the band is still in cache
    return out, adlers


@njit(cache=True, nogil=True, parallel=True)
def _png_rows_u8(img, channels, filt):
    """(H, W*C) uint8 samples -> (H, 1 + W*C) filtered PNG scanlines, and each band's Adler-32."""
    h, n = img.shape
    out = np.empty((h, n + 1), np.uint8)
    zero = np.zeros(n, np.uint8)
    nbands = (h + _ROW_BAND - 1) // _ROW_BAND
    adlers = np.empty(nbands, np.int64)
    for band in prange(nbands):
        y0 = band * _ROW_BAND
        y1 = min(h, y0 + _ROW_BAND)
        for y in range(y0, y1):
            _filter_row(img[y], img[y - 1] if y > 0 else zero, out[y], channels, filt)
        adlers[band] = _adler32_rows(out[y0:y1])
    return out, adlers


@njit(cache=True, nogil=True, parallel=True)
def _box_downscale(img, factor):
    """Mean of each factor x factor box (partial boxes at the right/bottom edge average what they hold).

    Values are clipped to [0, 1] (NaN -> 0) before averaging, as the PNG writers clip.
    """
    h, w, c = img.shape
    oh = (h + factor - 1) // factor
    ow = (w + factor - 1) // factor
    out = np.empty((oh, ow, c), np.float32)
    for oy in prange(oh):
        acc = np.zeros((ow, c), np.float64)
        y0 = oy * factor
        y1 = min(h, y0 + factor)
        for y in range(y0, y1):
            for x in range(w):
                ox = x // factor
                for ch in range(c):
                    v = np.float64(img[y, x, ch])
                    v = v if v > 0.0 else 0.0
                    v = v if v < 1.0 else 1.0
                    acc[ox, ch] += v
        for ox in range(ow):
            n = (y1 - y0) * (min(w, (ox + 1) * factor) - ox * factor)
            for ch in range(c):
                out[oy, ox, ch] = acc[ox, ch] / n
    return out


@njit(cache=True, nogil=True, parallel=True)
def _planes(img):
    """(H, W, C) float32 -> (C, H, W) float32 planes, values as given (for EXR)."""
    h, w, c = img.shape
    out = np.empty((c, h, w), np.float32)
    for y in prange(h):
        for x in range(w):
            for ch in range(c):
                out[ch, y, x] = img[y, x, ch]
    return out


# --------------------------------------------------------------------------------------------
# PNG container and parallel deflate


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(data, zlib.crc32(kind)))


def adler32_combine(adler1: int, adler2: int, len2: int) -> int:
    """Adler-32 of A + B from adler32(A), adler32(B) and len(B) (both checksums started from 1)."""
    a1, b1 = adler1 & 0xFFFF, adler1 >> 16
    a2, b2 = adler2 & 0xFFFF, adler2 >> 16
    n = len2 % _ADLER_MOD
    a = (a1 + a2 - 1) % _ADLER_MOD
    b = (b1 + b2 + n * a1 - n) % _ADLER_MOD
    return (b << 16) | a


@functools.lru_cache(maxsize=1)
def _deflater():
    """(module, level, strategy, PNG filter): ISA-L's deflate where installed, else zlib.

    On Spot's 16-bit normal maps ISA-L level 1 writes files of the same size several times faster than zlib
    level 1 (measured); deflate was 70-80% of the encoder's time. Any inflater reads either stream.
    """
    try:
        from isal import isal_zlib

        return isal_zlib, 1, isal_zlib.Z_DEFAULT_STRATEGY, _FILTER_ISAL
    except ImportError:
        return zlib, _ZLEVEL, _ZSTRATEGY, _FILTER_ZLIB


def _filter() -> int:
    """The PNG filter of every row: the one that suits the deflater."""
    return _deflater()[3]


def _deflate_piece(data: memoryview, start: int, stop: int, last: bool, prime: bytes = b"", first: bool = True):
    """Raw-deflate data[start:stop], primed with the 32 KiB before it, as one IDAT chunk's payload.

    prime: the bytes that came before data (a streamed band's predecessor), used when start is 0.
    Returns (head, piece, running CRC of the chunk so far). The first piece of the first band's head is the zlib
    header; the last one's Adler-32 trailer is added by the caller.
    """
    mod, level, strategy, _ = _deflater()
    if start > 0:
        co = mod.compressobj(level, mod.DEFLATED, -15, 9, strategy, zdict=data[max(0, start - _WINDOW):start])
    elif prime:
        co = mod.compressobj(level, mod.DEFLATED, -15, 9, strategy, zdict=prime[-_WINDOW:])
    else:
        co = mod.compressobj(level, mod.DEFLATED, -15, 9, strategy)
    piece = co.compress(data[start:stop]) + co.flush(mod.Z_FINISH if last else mod.Z_SYNC_FLUSH)
    head = _ZLIB_HEADER if start == 0 and first else b""
    return head, piece, zlib.crc32(piece, zlib.crc32(b"IDAT" + head))


def _workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


_pool_lock = threading.Lock()
_pool = None  # (pid, ThreadPoolExecutor)


def _deflate_pool(workers: int):
    """The process's deflate threads, kept from image to image. A pool per image started its threads while numba's
    workers still spun after the row kernel, about 2 ms each here, which undid the parallel deflate of a bake
    written band by band (Spot 2048² at 16 samples, 11 bands: the normal map's stream 62 -> 49 ms, its deflate
    47 -> 29 ms, as fast as the whole image's). A forked child starts its own."""
    global _pool
    with _pool_lock:
        if _pool is None or _pool[0] != os.getpid():
            from concurrent.futures import ThreadPoolExecutor

            _pool = (os.getpid(), ThreadPoolExecutor(max_workers=workers, thread_name_prefix="meshbake-deflate"))
        return _pool[1]


def _combine_band_adlers(adlers: np.ndarray, height: int, row_bytes: int) -> int:
    """The Adler-32 of all scanlines from the kernel's per-band checksums (bands of _ROW_BAND rows)."""
    adler = int(adlers[0])
    for band in range(1, len(adlers)):
        rows = min(_ROW_BAND, height - band * _ROW_BAND)
        adler = adler32_combine(adler, int(adlers[band]), rows * row_bytes)
    return adler


def _idat_chunks(data: memoryview, adler: int | None, prime: bytes = b"", first: bool = True) -> list:
    """The zlib stream of `data` as byte strings: whole IDAT chunks.

    For a whole image, adler is its Adler-32 and the stream is finished. A streamed band passes the bytes before
    it as prime (first=False after the first band) and adler None until the last band, whose adler is that of
    every band together.
    """
    n = len(data)
    last_band = adler is not None
    workers = _workers()
    if n < _SERIAL_BYTES or workers == 1:
        pieces = [_deflate_piece(data, 0, n, last_band, prime, first)]
    else:
        count = max(1, min(4 * workers, n // _MIN_CHUNK))
        bounds = [(n * i // count, n * (i + 1) // count) for i in range(count)]
        pool = _deflate_pool(workers)
        futures = [pool.submit(_deflate_piece, data, a, b, last_band and i == count - 1, prime, first)
                   for i, (a, b) in enumerate(bounds)]
        pieces = [f.result() for f in futures]
    out = []
    last = len(pieces) - 1
    for i, (head, piece, crc) in enumerate(pieces):
        tail = struct.pack(">I", adler) if last_band and i == last else b""
        out.append(struct.pack(">I", len(head) + len(piece) + len(tail)) + b"IDAT" + head)
        out.append(piece)
        out.append(tail + struct.pack(">I", zlib.crc32(tail, crc)))
    return out


def _png_head(width: int, height: int, bitdepth: int, channels: int, srgb: bool) -> list:
    ihdr = struct.pack(">IIBBBBB", width, height, bitdepth, _COLOR_TYPE[channels], 0, 0, 0)
    parts = [_PNG_SIGNATURE, _chunk(b"IHDR", ihdr)]
    if srgb:
        parts.append(_chunk(b"sRGB", b"\x00"))  # rendering intent: perceptual
    return parts


def _png_parts(kernel_out, width: int, height: int, bitdepth: int, channels: int, srgb: bool) -> list:
    """A whole PNG file as a list of byte strings, from a row kernel's (scanlines, band Adler-32s)."""
    scanlines, adlers = kernel_out
    adler = _combine_band_adlers(adlers, height, scanlines.shape[1])
    parts = _png_head(width, height, bitdepth, channels, srgb)
    parts.extend(_idat_chunks(memoryview(scanlines.reshape(-1)), adler))
    parts.append(_chunk(b"IEND", b""))
    return parts


def _quantiser(bitdepth: int, colorspace: str):
    maxval = 65535 if bitdepth == 16 else 255
    if colorspace == "srgb":
        return (maxval, *_srgb_tables(maxval))
    return maxval, _NO_TABLE_F, _NO_TABLE_I, 0.0


def _png_parts_from_float(img: np.ndarray, bitdepth: int, colorspace: str) -> list:
    h, w, c = img.shape
    maxval, thresholds, start, grid = _quantiser(bitdepth, colorspace)
    row_bytes = w * c * (bitdepth // 8)
    kernel_out = _png_rows_float(img.reshape(h, w * c), c, maxval, thresholds, start, grid, _filter(),
                                 np.zeros(row_bytes, np.uint8), np.empty(row_bytes, np.uint8))
    return _png_parts(kernel_out, w, h, bitdepth, c, colorspace == "srgb")


class PngStream:
    """A PNG written band by band of rows, top to bottom, into a binary file object.

    For maps too big to hold whole (8192² and up): memory is one band's scanlines, whatever the image size. The
    bytes equal encode_png's for the same image except for how the IDAT chunks are cut (each band's deflate is
    primed with the 32 KiB before it, so the stream is one zlib stream).
    """

    def __init__(self, out, width: int, height: int, channels: int, bitdepth: int = 16,
                 colorspace: str = "linear"):
        if bitdepth not in (8, 16):
            raise ValueError(f"bitdepth must be 8 or 16, not {bitdepth!r}")
        if channels not in _COLOR_TYPE:
            raise ValueError(f"channels must be 1, 3 or 4, not {channels!r}")
        _check_colorspace(colorspace)
        self.out, self.width, self.height, self.channels = out, width, height, channels
        self.bitdepth = bitdepth
        self._quant = _quantiser(bitdepth, colorspace)
        self._above = np.zeros(width * channels * (bitdepth // 8), np.uint8)  # raw bytes of the last row written
        self._tail = b""  # the last 32 KiB of scanline bytes: primes the next band's deflate
        self._adler = 1
        self.rows = 0
        for part in _png_head(width, height, bitdepth, channels, colorspace == "srgb"):
            out.write(part)

    def write(self, rows) -> None:
        """Append rows: float (n, width, channels), the next n rows of the image."""
        img = _as_image(rows)
        n = img.shape[0]
        if img.shape[1:] != (self.width, self.channels):
            raise ValueError(f"rows must be (n, {self.width}, {self.channels}); got shape {img.shape}")
        if not (self.rows + n <= self.height):
            raise ValueError(f"{self.rows + n} rows written to a PNG of height {self.height}")
        maxval, thresholds, start, grid = self._quant
        last = np.empty_like(self._above)
        scanlines, adlers = _png_rows_float(img.reshape(n, -1), self.channels, maxval, thresholds, start, grid,
                                            _filter(), self._above, last)
        self._above = last
        flat = memoryview(scanlines.reshape(-1))
        band_adler = _combine_band_adlers(adlers, n, scanlines.shape[1])
        self._adler = adler32_combine(self._adler, band_adler, len(flat))
        first = self.rows == 0
        self.rows += n
        last = self.rows == self.height
        for part in _idat_chunks(flat, self._adler if last else None, self._tail, first=first):
            self.out.write(part)
        self._tail = bytes(flat[-_WINDOW:]) if len(flat) >= _WINDOW else (self._tail + bytes(flat))[-_WINDOW:]
        if last:
            self.out.write(_chunk(b"IEND", b""))

    @property
    def complete(self) -> bool:
        return self.rows == self.height


def encode_png(image, bitdepth: int = 16, colorspace: str = "linear") -> bytes:
    """The PNG file bytes of `image` (see the module doc) at 8 or 16 bits per sample."""
    if bitdepth not in (8, 16):
        raise ValueError(f"bitdepth must be 8 or 16, not {bitdepth!r}")
    _check_colorspace(colorspace)
    return b"".join(_png_parts_from_float(_as_image(image), bitdepth, colorspace))


# --------------------------------------------------------------------------------------------
# files


def _temp_path(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")


def _write_parts(path: Path, parts: list) -> None:
    """Write to a temporary file beside `path`, then rename: readers never see half a map."""
    tmp = _temp_path(path)
    try:
        with open(tmp, "wb") as f:
            for part in parts:
                f.write(part)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _write_exr(path: Path, img: np.ndarray, half: bool) -> None:
    import OpenEXR

    planes = _planes(img)
    if half:
        planes = planes.astype(np.float16)
    names = ("Y",) if img.shape[2] == 1 else ("R", "G", "B", "A")[: img.shape[2]]
    channels = {name: planes[i] for i, name in enumerate(names)}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    tmp = _temp_path(path)
    try:
        with OpenEXR.File(header, channels, num_threads=_workers()) as exr:  # its default is none
            exr.write(str(tmp))
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_image(path, image, format: str, colorspace: str = "linear", *, half: bool = False) -> Path:
    """Write `image` (float (H, W, C), C in 1/3/4, row 0 on top) to `path`; return the Path.

    format: "png8" | "png16" | "exr". PNG clips to [0, 1] and quantises; colorspace: "linear" (data and
    normal maps) or "srgb" (colour maps; PNG only). EXR stores the floats as given, unclipped, as
    channels R, G, B(, A), or Y for one channel, float32 (half=True: HALF), ZIP-compressed.
    """
    if format not in FORMATS:
        raise ValueError(f"format must be one of {FORMATS}, not {format!r}")
    _check_colorspace(colorspace)
    img = _as_image(image)
    path = Path(path)
    if format == "exr":
        _write_exr(path, img, half)
    else:
        _write_parts(path, _png_parts_from_float(img, 16 if format == "png16" else 8, colorspace))
    return path


def write_mask(path, mask) -> Path:
    """Write a bool (H, W) mask as an 8-bit greyscale PNG: True -> 255, False -> 0."""
    m = np.asarray(mask)
    if m.dtype != np.bool_:
        raise TypeError(f"mask must be bool; got dtype {m.dtype}")
    if m.ndim != 2 or m.shape[0] < 1 or m.shape[1] < 1:
        raise ValueError(f"mask must be (H, W) with H, W >= 1; got shape {m.shape}")
    samples = np.ascontiguousarray(m).view(np.uint8) * np.uint8(255)
    h, w = m.shape
    path = Path(path)
    _write_parts(path, _png_parts(_png_rows_u8(samples, 1, _filter()), w, h, 8, 1, False))
    return path


def to_preview_png(image, max_side: int = 512, colorspace: str = "linear") -> bytes:
    """8-bit PNG bytes of `image` shrunk by an integer box filter so that neither side passes max_side.

    For the dashboard, whatever format the map is written in (EXR included): give it the same float
    image. The factor is ceil(max(H, W) / max_side); boxes are averaged on the clipped linear values
    and the sRGB transfer (colorspace="srgb") is applied after averaging. Images that already fit are
    written at full size.
    """
    if isinstance(max_side, bool) or not isinstance(max_side, (int, np.integer)) or max_side < 1:
        raise ValueError(f"max_side must be a positive integer, not {max_side!r}")
    _check_colorspace(colorspace)
    img = _as_image(image)
    factor = -(-max(img.shape[0], img.shape[1]) // int(max_side))
    if factor > 1:
        img = _box_downscale(img, factor)
    return b"".join(_png_parts_from_float(img, 8, colorspace))
