"""baker.encode: decoded with other libraries (pypng, Pillow, OpenEXR) and checked against closed forms."""
import io
import math
import os
import signal
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import OpenEXR
import png
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from baker import encode
from baker.encode import adler32_combine, encode_png, to_preview_png, write_image, write_mask

MAXVAL = {8: 255, 16: 65535}


def expected_codes(image, bits):
    """round(clip(v) * maxval), NaN as 0: the documented quantisation. np.rint rounds half to even,
    like Python's round (test_half_steps_round_like_round checks against round itself)."""
    a = np.asarray(image, dtype=np.float64)
    a = np.where(np.isnan(a), 0.0, np.clip(a, 0.0, 1.0))
    return np.rint(a * MAXVAL[bits]).astype(np.int64)


def srgb_closed_form(v: float) -> float:
    """IEC 61966-2-1, written out with math (not numpy)."""
    return 12.92 * v if v <= 0.0031308 else 1.055 * math.pow(v, 1 / 2.4) - 0.055


def decode_pypng(data: bytes) -> tuple[np.ndarray, dict]:
    width, height, rows, info = png.Reader(bytes=data).read()
    planes = info["planes"]
    arr = np.vstack([np.asarray(r, dtype=np.int64) for r in rows]).reshape(height, width, planes)
    return arr, info


def decode_pillow(data: bytes) -> np.ndarray:
    with Image.open(io.BytesIO(data)) as im:
        im.load()
        arr = np.asarray(im).astype(np.int64)
    return arr[:, :, None] if arr.ndim == 2 else arr


def png_chunks(data: bytes):
    """Walk the chunks by hand, checking every CRC; return [(type, payload)]."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, chunks = 8, []
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind = data[pos + 4 : pos + 8]
        payload = data[pos + 8 : pos + 8 + length]
        (crc,) = struct.unpack(">I", data[pos + 8 + length : pos + 12 + length])
        assert crc == zlib.crc32(kind + payload), kind
        chunks.append((kind, payload))
        pos += 12 + length
    assert pos == len(data)
    return chunks


def random_image(rng, h, w, c, lo=0.0, hi=1.0):
    return rng.uniform(lo, hi, (h, w, c)).astype(np.float32)


# ------------------------------------------------------------------------------------------ PNG


@pytest.mark.parametrize("channels", [1, 3, 4])
def test_png16_decodes_with_pypng_to_the_rounded_values(tmp_path, channels):
    rng = np.random.default_rng(channels)
    img = random_image(rng, 37, 53, channels, -0.1, 1.1)
    path = write_image(tmp_path / "m.png", img, "png16")
    arr, info = decode_pypng(path.read_bytes())
    assert info["bitdepth"] == 16 and info["planes"] == channels
    assert info["greyscale"] == (channels == 1) and info["alpha"] == (channels == 4)
    np.testing.assert_array_equal(arr, expected_codes(img, 16))


@pytest.mark.parametrize("channels", [1, 3, 4])
def test_png8_decodes_with_pillow_to_the_rounded_values(tmp_path, channels):
    rng = np.random.default_rng(10 + channels)
    img = random_image(rng, 41, 29, channels, -0.1, 1.1)
    path = write_image(tmp_path / "m.png", img, "png8")
    with Image.open(path) as im:
        assert im.mode == {1: "L", 3: "RGB", 4: "RGBA"}[channels]
        assert im.size == (29, 41)
    np.testing.assert_array_equal(decode_pillow(path.read_bytes()), expected_codes(img, 8))


def test_row_zero_is_the_top_and_channels_are_in_order():
    img = np.zeros((3, 2, 3), np.float32)
    img[0, 0] = (1.0, 0.0, 0.0)
    img[2, 1] = (0.0, 0.0, 1.0)
    arr = decode_pillow(encode_png(img, 8))
    assert arr[0, 0].tolist() == [255, 0, 0]
    assert arr[2, 1].tolist() == [0, 0, 255]
    assert arr.sum() == 510


def test_values_are_clipped_and_nan_is_zero():
    img = np.array([[[-1.0], [0.0], [0.5], [1.0], [2.0], [np.nan], [np.inf], [-np.inf]]], np.float32)
    arr, _ = decode_pypng(encode_png(img, 16))
    assert arr.reshape(-1).tolist() == [0, 0, 32768, 65535, 65535, 0, 65535, 0]


def test_half_steps_round_like_round():
    # k/255 and (k + 0.5)/255 as float32: the nearest code either side of each rounding boundary.
    k = np.arange(256)
    vals = np.concatenate([k / 255, (k[:-1] + 0.5) / 255, np.nextafter((k[:-1] + 0.5) / 255, 0), [0.5]])
    img = vals.astype(np.float32).reshape(1, -1, 1)
    for bits in (8, 16):
        arr, _ = decode_pypng(encode_png(img, bits))
        assert arr.reshape(-1).tolist() == [round(float(v) * MAXVAL[bits]) for v in img.reshape(-1)]


@pytest.mark.parametrize("shape", [(1, 1), (1, 7), (7, 1), (13, 17), (2, 3)])
@pytest.mark.parametrize("fmt", ["png8", "png16"])
def test_tiny_and_odd_sizes(tmp_path, shape, fmt):
    rng = np.random.default_rng(sum(shape))
    for channels in (1, 3, 4):
        img = random_image(rng, *shape, channels)
        arr, info = decode_pypng(write_image(tmp_path / "m.png", img, fmt).read_bytes())
        assert (info["size"]) == (shape[1], shape[0])
        np.testing.assert_array_equal(arr, expected_codes(img, int(fmt[3:])))


@pytest.mark.parametrize("bits", [8, 16])
def test_srgb_matches_the_closed_form(bits):
    values = [0.0, 0.0005, 0.002, 0.0031308, 0.004, 0.01, 0.05, 0.18, 0.214, 0.5, 0.73, 0.99, 1.0]
    img = np.array(values, np.float32).reshape(1, -1, 1)
    arr, _ = decode_pypng(encode_png(img, bits, "srgb"))
    expected = [round(srgb_closed_form(float(v)) * MAXVAL[bits]) for v in img.reshape(-1)]
    assert arr.reshape(-1).tolist() == expected
    # Spot values anyone can check by hand: 18% grey is about 46% encoded, mid grey about 73.5%.
    assert abs(arr[0, 7, 0] / MAXVAL[bits] - 0.4614) < 0.003
    assert abs(arr[0, 9, 0] / MAXVAL[bits] - 0.7354) < 0.003


@pytest.mark.parametrize("bits", [8, 16])
def test_srgb_lookup_agrees_with_the_closed_form_on_many_values(bits):
    rng = np.random.default_rng(bits)
    v = np.concatenate([rng.uniform(0, 1, 20000), rng.uniform(0, 0.01, 5000)]).astype(np.float32)
    arr, _ = decode_pypng(encode_png(v.reshape(1, -1, 1), bits, "srgb"))
    expected = [math.floor(srgb_closed_form(float(x)) * MAXVAL[bits] + 0.5) for x in v]
    assert arr.reshape(-1).tolist() == expected


def test_srgb_png_is_tagged_and_linear_is_not():
    img = np.full((2, 2, 3), 0.5, np.float32)
    kinds_srgb = [k for k, _ in png_chunks(encode_png(img, 8, "srgb"))]
    kinds_lin = [k for k, _ in png_chunks(encode_png(img, 8, "linear"))]
    assert b"sRGB" in kinds_srgb and b"sRGB" not in kinds_lin
    assert b"gAMA" not in kinds_lin


@pytest.mark.parametrize("bits,shape", [(16, (700, 650, 3)), (8, (1200, 1100, 3)), (16, (1500, 800, 1))])
def test_large_images_go_through_the_parallel_path_and_stay_valid(bits, shape):
    """Above 1 MiB of scanlines the stream is deflated in pieces: check the container by hand too."""
    rng = np.random.default_rng(0)
    h, w, c = shape
    yy, xx = np.mgrid[0:h, 0:w]
    img = (0.5 + 0.4 * np.sin(xx / 37.0)[..., None] * np.cos(yy / 23.0)[..., None]).repeat(c, -1)
    img = (img + rng.normal(0, 0.002, img.shape)).astype(np.float32)
    img[h // 3 : h // 2] = 0.25  # a flat band, like an empty background
    data = encode_png(img, bits)
    chunks = png_chunks(data)
    kinds = [k for k, _ in chunks]
    assert kinds[0] == b"IHDR" and kinds[-1] == b"IEND" and kinds.count(b"IDAT") > 1
    width, height, depth, ctype, comp, filt, interlace = struct.unpack(">IIBBBBB", chunks[0][1])
    assert (width, height, depth, ctype, comp, filt, interlace) == (w, h, bits, {1: 0, 3: 2}[c], 0, 0, 0)
    stream = b"".join(p for k, p in chunks if k == b"IDAT")
    raw = zlib.decompress(stream)  # checks the combined Adler-32
    assert len(raw) == h * (1 + w * c * bits // 8)
    arr, _ = decode_pypng(data)
    np.testing.assert_array_equal(arr, expected_codes(img, bits))
    if bits == 8:
        np.testing.assert_array_equal(decode_pillow(data), expected_codes(img, 8))


@settings(max_examples=60, deadline=None)
@given(
    h=st.integers(1, 24),
    w=st.integers(1, 24),
    channels=st.sampled_from([1, 3, 4]),
    bits=st.sampled_from([8, 16]),
    colorspace=st.sampled_from(["linear", "srgb"]),
    seed=st.integers(0, 2**32 - 1),
)
def test_property_random_small_images_round_trip(h, w, channels, bits, colorspace, seed):
    rng = np.random.default_rng(seed)
    img = random_image(rng, h, w, channels, -0.2, 1.2)
    img[rng.random(img.shape) < 0.1] = 0.5  # some exact ties and flat runs
    arr, info = decode_pypng(encode_png(img, bits, colorspace))
    assert info["size"] == (w, h) and info["planes"] == channels and info["bitdepth"] == bits
    if colorspace == "linear":
        expected = expected_codes(img, bits)
    else:
        clipped = np.clip(np.nan_to_num(img.astype(np.float64)), 0, 1).reshape(-1)
        expected = np.array(
            [math.floor(srgb_closed_form(float(v)) * MAXVAL[bits] + 0.5) for v in clipped]
        ).reshape(img.shape)
    np.testing.assert_array_equal(arr, expected)


@settings(max_examples=50, deadline=None)
@given(a=st.binary(max_size=3000), b=st.binary(max_size=3000))
def test_adler32_combine_matches_zlib_over_the_concatenation(a, b):
    assert adler32_combine(zlib.adler32(a), zlib.adler32(b), len(b)) == zlib.adler32(a + b)


@pytest.mark.parametrize("shape", [(1, 1, 1), (31, 7, 3), (33, 5, 4), (200, 900, 3)])
def test_kernel_band_checksums_combine_to_zlibs_adler32(shape):
    rng = np.random.default_rng(shape[0])
    img = random_image(rng, *shape)
    h, w, c = shape
    for maxval in (255, 65535):
        row_bytes = w * c * (2 if maxval > 255 else 1)
        scanlines, adlers = encode._png_rows_float(
            img.reshape(h, w * c), c, maxval, encode._NO_TABLE_F, encode._NO_TABLE_I, 0.0, encode._filter(),
            np.zeros(row_bytes, np.uint8), np.empty(row_bytes, np.uint8)
        )
        combined = encode._combine_band_adlers(adlers, h, scanlines.shape[1])
        assert combined == zlib.adler32(scanlines.tobytes())
    mask = (rng.random((h, w)) < 0.5).view(np.uint8) * np.uint8(255)
    scanlines, adlers = encode._png_rows_u8(mask, 1, encode._filter())
    assert encode._combine_band_adlers(adlers, h, scanlines.shape[1]) == zlib.adler32(scanlines.tobytes())


def test_adler32_combine_with_long_second_part():
    rng = np.random.default_rng(3)
    a = rng.integers(0, 256, 70000, dtype=np.uint8).tobytes()
    b = rng.integers(200, 256, 200000, dtype=np.uint8).tobytes()
    assert adler32_combine(zlib.adler32(a), zlib.adler32(b), len(b)) == zlib.adler32(a + b)


# ------------------------------------------------------------------------------------------ mask, preview


def test_write_mask_is_8bit_grey_0_or_255(tmp_path):
    rng = np.random.default_rng(5)
    mask = rng.random((19, 23)) < 0.4
    path = write_mask(tmp_path / "mask.png", mask)
    with Image.open(path) as im:
        assert im.mode == "L" and im.size == (23, 19)
        arr = np.asarray(im)
    np.testing.assert_array_equal(arr, np.where(mask, 255, 0))


def test_write_mask_rejects_non_bool(tmp_path):
    with pytest.raises(TypeError):
        write_mask(tmp_path / "m.png", np.ones((2, 2), np.uint8))


def box_mean_brute_force(img, factor):
    h, w, c = img.shape
    oh, ow = -(-h // factor), -(-w // factor)
    out = np.zeros((oh, ow, c))
    for oy in range(oh):
        for ox in range(ow):
            box = img[oy * factor : (oy + 1) * factor, ox * factor : (ox + 1) * factor]
            out[oy, ox] = np.clip(box.astype(np.float64), 0, 1).reshape(-1, c).mean(axis=0)
    return out


@pytest.mark.parametrize("shape,max_side,factor", [((64, 40, 3), 16, 4), ((50, 31, 1), 8, 7), ((9, 9, 4), 100, 1)])
def test_preview_is_a_box_filtered_8bit_png(shape, max_side, factor):
    rng = np.random.default_rng(7)
    img = random_image(rng, *shape, -0.1, 1.1)
    arr = decode_pillow(to_preview_png(img, max_side))
    expected = box_mean_brute_force(img, factor)
    assert arr.shape == expected.shape and max(arr.shape[:2]) <= max_side
    assert np.abs(arr - np.rint(expected * 255)).max() <= 1  # a float32 mean may fall either side of .5
    assert np.mean(arr == np.rint(expected * 255)) > 0.95


def test_preview_of_constant_boxes_is_exact_and_srgb_applies_after_averaging():
    img = np.zeros((8, 8, 3), np.float32)
    img[:, :4] = 0.2
    img[:, 4:] = np.tile([0.0, 1.0], 4)[:, None, None].repeat(4, 1)  # rows alternate 0 and 1
    arr = decode_pillow(to_preview_png(img, 2, "srgb"))
    assert arr.shape == (2, 2, 3)
    assert arr[0, 0, 0] == round(srgb_closed_form(0.2) * 255)
    assert arr[0, 1, 0] == round(srgb_closed_form(0.5) * 255)  # the mean of 0 and 1, then encoded


def test_preview_rejects_bad_max_side():
    with pytest.raises(ValueError):
        to_preview_png(np.zeros((4, 4, 3), np.float32), 0)


# ------------------------------------------------------------------------------------------ EXR


@pytest.mark.parametrize("channels,names", [(1, ["Y"]), (3, ["B", "G", "R"]), (4, ["A", "B", "G", "R"])])
def test_exr_reads_back_with_openexr_as_given(tmp_path, channels, names):
    rng = np.random.default_rng(channels)
    img = random_image(rng, 11, 13, channels, -2.0, 3.0)  # raw values (height maps) leave [0, 1]
    img[0, 0, 0] = np.nan
    img[1, 1, -1] = np.inf
    path = write_image(tmp_path / "m.exr", img, "exr", colorspace="srgb")  # EXR ignores the colorspace
    with OpenEXR.File(str(path), separate_channels=True) as exr:
        header = exr.header()
        chans = exr.channels()
        assert sorted(chans) == names
        assert header["compression"] == OpenEXR.ZIP_COMPRESSION
        order = ["Y"] if channels == 1 else ["R", "G", "B", "A"][:channels]
        for i, name in enumerate(order):
            px = chans[name].pixels
            assert px.dtype == np.float32 and px.shape == (11, 13)
            np.testing.assert_array_equal(px, img[:, :, i])  # NaN compares equal to NaN here


def test_exr_normal_map_keeps_the_encoded_values_and_half_is_optional(tmp_path):
    n = np.array([[[0.0, 0.0, 1.0], [0.6, 0.0, 0.8]]], np.float32)
    encoded = n * 0.5 + 0.5
    with OpenEXR.File(str(write_image(tmp_path / "f.exr", encoded, "exr")), separate_channels=True) as exr:
        assert exr.channels()["B"].pixels.tolist() == [[1.0, np.float32(0.9)]]
        assert exr.channels()["R"].pixels[0, 1] == np.float32(0.8)
    with OpenEXR.File(str(write_image(tmp_path / "h.exr", encoded, "exr", half=True)), separate_channels=True) as exr:
        ch = exr.channels()["R"]
        assert ch.pixels.dtype == np.float16
        np.testing.assert_array_equal(ch.pixels, encoded[:, :, 0].astype(np.float16))


def test_exr_one_by_one(tmp_path):
    path = write_image(tmp_path / "p.exr", np.full((1, 1, 3), 0.25, np.float32), "exr")
    with OpenEXR.File(str(path), separate_channels=True) as exr:
        assert exr.channels()["G"].pixels.tolist() == [[0.25]]


# ------------------------------------------------------------------------------------------ contract


def test_write_image_returns_the_path_and_leaves_no_temporary(tmp_path):
    out = write_image(str(tmp_path / "n.png"), np.zeros((4, 4, 3), np.float32), "png16")
    assert out == tmp_path / "n.png" and out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["n.png"]


@pytest.mark.parametrize(
    "kwargs,error",
    [
        ({"format": "jpg"}, ValueError),
        ({"format": "png8", "colorspace": "rec709"}, ValueError),
        ({"format": "png8", "image": np.zeros((4, 4, 2), np.float32)}, ValueError),
        ({"format": "png8", "image": np.zeros((0, 4, 3), np.float32)}, ValueError),
        ({"format": "png8", "image": np.zeros((4, 4, 3), np.uint8)}, TypeError),
    ],
)
def test_bad_arguments_are_refused(tmp_path, kwargs, error):
    args = {"image": np.zeros((4, 4, 3), np.float32), **kwargs}
    with pytest.raises(error):
        write_image(tmp_path / "x", **args)
    assert list(tmp_path.iterdir()) == []


def test_importing_encode_does_not_import_image_libraries():
    code = (
        "import sys, baker.encode as e, numpy as np; "
        "e.encode_png(np.zeros((2, 2, 3), np.float32)); "
        "print(sorted(m for m in ('OpenEXR', 'PIL', 'png') if m in sys.modules))"
    )
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=root)
    assert out.stdout.strip() == "[]"


@pytest.mark.parametrize("deflater", ["isal", "zlib"])
def test_each_deflater_writes_its_own_filter_and_a_valid_png(deflater, monkeypatch):
    """Where ISA-L is missing, zlib deflates with the filter measured for it; both streams decode right, whole
    (in parallel pieces) and streamed band by band."""
    if deflater == "zlib":
        monkeypatch.setattr(encode, "_deflater", lambda: (zlib, encode._ZLEVEL, encode._ZSTRATEGY,
                                                          encode._FILTER_ZLIB))
        want = encode._FILTER_ZLIB
    else:
        pytest.importorskip("isal", reason="ISA-L (the isal package) is not installed")
        want = encode._FILTER_ISAL
    rng = np.random.default_rng(5)
    img = random_image(rng, 400, 700, 3)  # 1.7 MB of 16-bit scanlines: deflated in pieces
    out = io.BytesIO()
    stream = encode.PngStream(out, 700, 400, 3, 16)
    stream.write(img[:150])
    stream.write(img[150:])
    for data in (encode_png(img, 16), out.getvalue()):
        raw = zlib.decompress(b"".join(p for k, p in png_chunks(data) if k == b"IDAT"))
        rows = np.frombuffer(raw, np.uint8).reshape(400, 1 + 700 * 3 * 2)
        assert set(rows[:, 0].tolist()) == {want}
        arr, _ = decode_pypng(data)
        np.testing.assert_array_equal(arr, expected_codes(img, 16))


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs os.fork")
def test_a_forked_child_deflates_in_its_own_threads():
    """The deflate threads are kept from image to image; a child forked after they started has none of them and
    must not wait on its parent's pool. (Only the pool: numba's OpenMP kernels refuse to run in a forked child.)"""
    encode._deflate_pool(2).submit(int).result()  # the parent's threads are running
    pid = os.fork()
    if pid == 0:  # the child: exit 0 if its pool deflates, killed by the alarm if it waits forever
        signal.alarm(30)
        try:
            pool = encode._deflate_pool(2)
            data = bytes(range(256)) * 4096
            head, piece, _ = pool.submit(encode._deflate_piece, memoryview(data), 0, len(data), True).result()
            os._exit(0 if zlib.decompress(piece, -15) == data else 1)
        except BaseException:
            os._exit(2)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0


@pytest.mark.parametrize("filt", [0, 1, 2, 4])
def test_every_filter_the_kernel_knows_decodes_right(filt):
    """The filter in use was picked by measurement; all the others must stay correct too."""
    rng = np.random.default_rng(filt)
    for bits, channels in ((8, 3), (16, 4), (16, 1)):
        img = random_image(rng, 9, 11, channels)
        h, w, c = img.shape
        row_bytes = w * c * bits // 8
        rows = encode._png_rows_float(
            img.reshape(h, w * c), c, MAXVAL[bits], encode._NO_TABLE_F, encode._NO_TABLE_I, 0.0, filt,
            np.zeros(row_bytes, np.uint8), np.empty(row_bytes, np.uint8)
        )
        assert set(rows[0][:, 0].tolist()) == {filt}
        data = b"".join(encode._png_parts(rows, w, h, bits, c, False))
        arr, _ = decode_pypng(data)
        np.testing.assert_array_equal(arr, expected_codes(img, bits))


# ------------------------------------------------------------------------------------------ streamed PNG


@pytest.mark.parametrize("bits,shape,colorspace", [(16, (700, 650, 3), "linear"), (8, (301, 97, 1), "srgb"),
                                                   (16, (9, 5, 4), "linear"), (8, (1200, 1100, 3), "linear")])
def test_streamed_png_decodes_to_the_rounded_values_whatever_the_bands(bits, shape, colorspace):
    """Rows written in uneven bands (one row, a few, many) form one valid PNG with the documented codes."""
    rng = np.random.default_rng(sum(shape))
    h, w, c = shape
    img = random_image(rng, h, w, c, -0.1, 1.1)
    img[h // 4 : h // 2] = 0.5  # flat runs that reach across band edges
    out = io.BytesIO()
    stream = encode.PngStream(out, w, h, c, bits, colorspace)
    row, sizes = 0, iter([1, 2, 3] + [500] * 10)
    while row < h:
        size = next(sizes)
        stream.write(img[row : row + size])
        row += size
    assert stream.complete
    data = out.getvalue()
    chunks = png_chunks(data)
    assert chunks[0][0] == b"IHDR" and chunks[-1][0] == b"IEND"
    raw = zlib.decompress(b"".join(p for k, p in chunks if k == b"IDAT"))  # one zlib stream, Adler-32 checked
    assert len(raw) == h * (1 + w * c * bits // 8)
    arr, info = decode_pypng(data)
    assert info["bitdepth"] == bits and info["planes"] == c
    if colorspace == "linear":
        np.testing.assert_array_equal(arr, expected_codes(img, bits))
    else:
        closed = np.vectorize(lambda v: srgb_closed_form(min(max(v, 0.0), 1.0)))(img.astype(np.float64))
        np.testing.assert_array_equal(arr, np.rint(closed * MAXVAL[bits]).astype(np.int64))
    if bits == 8:
        np.testing.assert_array_equal(decode_pillow(data), arr)


def test_streamed_png_refuses_wrong_rows():
    stream = encode.PngStream(io.BytesIO(), 4, 3, 3, 16)
    with pytest.raises(ValueError, match="rows must be"):
        stream.write(np.zeros((1, 5, 3), np.float32))
    stream.write(np.zeros((3, 4, 3), np.float32))
    with pytest.raises(ValueError, match="height 3"):
        stream.write(np.zeros((1, 4, 3), np.float32))
