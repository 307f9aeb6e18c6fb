"""Stage 6: the seed's float accumulation buffer, H·W × (4 + 3n), weighted by fragment area.

Channels 0-2 hold the normal, channel 3 the weight (the summed area of samples that hit), and each further map
three channels. Normals are normalised at resolve time, every other channel is divided by the weight.

Each thread owns a range of texels and adds its fragments in list order: no two threads ever add into the same
texel, and the result is the same on any number of cores.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

WEIGHT = 3


def new_buffer(texels: int, maps: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The (texels, 4 + 3·maps) accumulation buffer and the (texels,) coverage of every fragment, hit or not."""
    return np.zeros((texels, 4 + 3 * maps), np.float32), np.zeros(texels, np.float32)


@njit(cache=True, nogil=True)
def _texel_bounds(texel, first_texel, texels, parts):
    """parts + 1 texel bounds that split the fragments into runs of about equal size (by a histogram of 4096
    texel ranges, over at most about 2**16 evenly spaced fragments), so each thread of _accumulate gets its share.
    The bounds only balance the work: any bounds give the same sums."""
    bins = 4096
    width = max(1, (texels + bins - 1) // bins)
    counts = np.zeros(bins + 1, np.int64)
    # measured on a 16-sample 2048² bake: the full scan took 0.42 s, one of 2**20 fragments 0.13 s
    stride = max(1, texel.shape[0] >> 16)
    for f in range(0, texel.shape[0], stride):
        if texel[f] >= 0:
            counts[(texel[f] - first_texel) // width] += 1
    total = counts.sum()
    bounds = np.empty(parts + 1, np.int64)
    bounds[0] = 0
    k = 1
    running = 0
    for b in range(bins + 1):
        running += counts[b]
        while k < parts and running * parts >= total * k:
            bounds[k] = min(texels, (b + 1) * width)
            k += 1
    for j in range(k, parts + 1):
        bounds[j] = texels
    return bounds


@njit(cache=True, nogil=True, parallel=True)
def _accumulate(texel, area, values, first_texel, buffer, coverage, bounds):
    """Each part owns the texels in [bounds[i], bounds[i + 1]) and walks the whole fragment list in order, adding
    only its own: no two threads touch one texel, and each texel's sum runs in fragment order, as serially."""
    channels = values.shape[1]
    for i in prange(bounds.shape[0] - 1):
        lo = bounds[i]
        hi = bounds[i + 1]
        for f in range(texel.shape[0]):
            p = texel[f] - first_texel
            if not (texel[f] >= 0 and p >= lo and p < hi):
                continue
            a = area[f]
            coverage[p] += a
            if values[f, WEIGHT] > 0.0:
                for c in range(channels):
                    buffer[p, c] += a * values[f, c]


def accumulate(frags, values: np.ndarray, buffer: np.ndarray, coverage: np.ndarray, first_texel: int = 0) -> None:
    """Add area · value of every fragment into the buffer; texel indices are offset by first_texel (for tiles).

    The result is bit-identical on any number of threads (see _accumulate).
    """
    import numba

    if values.shape[0] != len(frags.texel) or values.shape[1] != buffer.shape[1]:
        raise ValueError("values must be (fragments, buffer channels)")
    parts = numba.get_num_threads() if len(frags.texel) > 1 << 16 else 1
    bounds = _texel_bounds(frags.texel, int(first_texel), len(buffer), parts)
    _accumulate(frags.texel, frags.area, values, int(first_texel), buffer, coverage, bounds)


@njit(cache=True, nogil=True, parallel=True)
def _resolve_normals(buffer, background, out, covered):
    for p in prange(buffer.shape[0]):
        x = buffer[p, 0]
        y = buffer[p, 1]
        z = buffer[p, 2]
        length = np.sqrt(x * x + y * y + z * z)
        if buffer[p, WEIGHT] > 0.0 and length > 0.0:
            out[p, 0] = 0.5 * x / length + 0.5
            out[p, 1] = 0.5 * y / length + 0.5
            out[p, 2] = 0.5 * z / length + 0.5
            covered[p] = True
        else:
            out[p, 0] = background[0]
            out[p, 1] = background[1]
            out[p, 2] = background[2]
            covered[p] = False


def resolve_normals(buffer: np.ndarray, background=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Encoded normals rgb = n/2 + 1/2 (texels, 3) float32 from the summed channels 0-2, and the covered mask.

    Texels that no ray hit get `background` (already encoded).
    """
    out = np.empty((buffer.shape[0], 3), np.float32)
    covered = np.empty(buffer.shape[0], np.bool_)
    _resolve_normals(buffer, np.asarray(background, np.float32), out, covered)
    return out, covered


@njit(cache=True, nogil=True, parallel=True)
def _missed(buffer, coverage, first, out):
    for p in prange(out.shape[0]):
        out[p] = coverage[first + p] > 0.0 and buffer[first + p, WEIGHT] <= 0.0


def missed_texels(buffer: np.ndarray, coverage: np.ndarray, first: int, out: np.ndarray) -> None:
    """out[p] = texel first + p is covered by some fragment but no ray hit it: coverage > 0 and weight <= 0.

    Written straight into the caller's rows (numpy's expression over a 4096² band took 35 to 75 ms, one thread
    and two temporaries)."""
    if not (0 <= first and first + out.shape[0] <= buffer.shape[0] == coverage.shape[0]):
        raise ValueError("out must fit in the buffer from `first` on")
    _missed(buffer, coverage, int(first), out)


def resolve_channels(buffer: np.ndarray, first: int, count: int = 3) -> np.ndarray:
    """Weighted mean of channels [first, first + count): sum divided by the weight; zero where nothing hit."""
    weight = buffer[:, WEIGHT:WEIGHT + 1]
    out = np.zeros((buffer.shape[0], count), np.float32)
    np.divide(buffer[:, first:first + count], weight, out=out, where=weight > 0)
    return out
