"""The numba OBJ reader (baker.io._obj_kernels behind baker.io.obj._read_fast) against the Python reader and
against Python's float(): the same mesh, bit for bit, for every file it reads, and the Python reader's error
for every file it gives up on."""
from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import baker.io.obj as obj
from baker.errors import MeshError
from baker.io import _obj_kernels as K

FIELDS = ["positions", "triangles", "corner_normals", "corner_uvs", "corner_colors", "face_ids", "mesh_ids",
          "material_ids"]


def read(path: Path, fast: bool, monkeypatch=None):
    """load_obj with the fast reader, or with the Python reader alone: the mesh, or the exception."""
    saved = obj._read_fast
    if not fast:
        obj._read_fast = lambda *a: None
    try:
        return obj.load_obj(path, str(path))
    except Exception as exc:  # compared below: the same type and message
        return exc
    finally:
        obj._read_fast = saved


def assert_same(a, b):
    if isinstance(a, Exception) or isinstance(b, Exception):
        assert type(a) is type(b) and str(a) == str(b), (a, b)
        return
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes(), name
    assert a.stats == b.stats
    assert a.mesh_names == b.mesh_names
    assert [m.name for m in a.materials] == [m.name for m in b.materials]


def fast_result(data: bytes):
    """What the fast reader makes of the bytes: its parse, None where it gives up, or the statement error it
    raises (the Python reader's, from the same loop)."""
    try:
        spare = np.frombuffer(data + b"\0", np.uint8).copy()
        return obj._read_fast("x", spare, {"format": "obj", "warnings": []})
    except MeshError as exc:
        return exc


# ----------------------------------------------------------------------------- numbers

def float_bits(tokens):
    return np.array([float(t) for t in tokens]).view(np.int64)


def random_token(r: random.Random) -> bytes:
    sign = r.choice(["", "", "-", "+"])
    if r.random() < 0.3:  # what exporters write
        t = str(r.randint(0, 10 ** r.randint(0, 4)))
        frac = "".join(r.choice("0123456789") for _ in range(r.randint(0, 9)))
        if frac or r.random() < 0.3:
            t += "." + frac
    else:
        digits = "".join(r.choice("0123456789") for _ in range(r.randint(1, 25)))
        if r.random() < 0.2:
            digits = "0" * r.randint(1, 6) + digits
        if r.random() < 0.2:
            digits += "0" * r.randint(1, 25)
        dot = r.randint(0, len(digits))
        t = digits[:dot] + "." + digits[dot:] if r.random() < 0.8 else digits
    if r.random() < 0.35:
        t += r.choice("eE") + r.choice(["", "-", "+"]) + str(r.choice([r.randint(0, 30), r.randint(0, 400)]))
    return (sign + t).encode()


EDGE_NUMBERS = [
    b"0", b"-0", b"0.0", b"-0.0", b"00", b"0e0", b"-0e-999", b"0.000000000000000000000000", b"1e22", b"1e23",
    b"9007199254740992", b"9007199254740993", b"9007199254740991", b"4503599627370497.5", b"1e-22", b"1e-23",
    b"8.98846567431158e307", b"1.7976931348623157e308", b"1.7976931348623159e308", b"2.2250738585072014e-308",
    b"2.2250738585072011e-308", b"4.9e-324", b"2.4703282292062327e-324", b"2.4703282292062328e-324",
    b"123456789012345678", b"1234567890123456789", b"999999999999999999", b"0.1", b"0.2", b"0.3", b"2.675", b".1",
    b"1.", b"-.5", b"+.5e+1", b"1" + b"0" * 37, b"1" + b"0" * 38, b"9007199254740993e22", b"1e-400", b"1e400",
    b"0.30000000000000004", b"-0.53134379", b"1.0000000000000000000000001", b"3.141592653589793238462643383",
]


def test_numbers_convert_as_python_float():
    """Brute force: every token the kernel converts itself has float()'s bits; the others are valid numbers."""
    r = random.Random(20240611)
    tokens = EDGE_NUMBERS + [random_token(r) for _ in range(300_000)]
    rng = np.random.default_rng(5)
    tokens += [repr(x).encode() for x in (rng.normal(0, 1, 50_000) * 10.0 ** rng.integers(-8, 8, 50_000)).tolist()]
    tokens += [f"{x:.{d}f}".encode() for d in range(10) for x in rng.uniform(-1e3, 1e3, 3000).tolist()]
    kinds, values = K.parse_numbers(tokens)
    assert (kinds != K.BAD).all()
    exact = kinds == K.NUM
    assert exact.mean() > 0.5
    assert np.array_equal(values[exact].view(np.int64), float_bits([t for t, e in zip(tokens, exact) if e]))
    # the others go through numpy's parser, which the reader uses for them: float()'s bits too
    slow = [t for t, e in zip(tokens, exact) if not e]
    got = np.fromstring(b" ".join(slow), dtype=np.float64, sep=" ")
    assert np.array_equal(got.view(np.int64), float_bits(slow))


def test_exponent_extension_range():
    """m * 10**e with e in 23..37 is converted where m * 10**(e - 22) stays an exact integer, else left to numpy."""
    tokens = [f"{m}e{e}".encode() for m in (1, 7, 123, 9007199254740991, 45035996273704) for e in range(18, 40)]
    tokens += [f"{m}e-{e}".encode() for m in (1, 3, 99, 9007199254740991) for e in range(15, 26)]
    kinds, values = K.parse_numbers(tokens)
    exact = kinds == K.NUM
    assert np.array_equal(values[exact].view(np.int64), float_bits([t for t, e in zip(tokens, exact) if e]))
    assert (kinds[~exact] == K.SLOW).all()
    assert K.parse_numbers([b"1e37"])[0][0] == K.NUM and K.parse_numbers([b"1e38"])[0][0] == K.SLOW


def test_tokens_outside_the_grammar_are_refused():
    bad = [b"nan", b"inf", b"-inf", b"infinity", b"0x10", b"1_0", b"1e", b"e1", b".", b"-", b"+", b"1.2.3", b"--1",
           b"1e+", b"1e5.5", "\u0661".encode(), b"1,5", b"1d5", b"+-1", b".e1", b"1..", b"1e5x", b"#1"]
    kinds, _ = K.parse_numbers(bad)
    assert (kinds == K.BAD).all(), [t for t, k in zip(bad, kinds) if k != K.BAD]


@settings(max_examples=300, deadline=None)
@given(st.floats(allow_nan=False, allow_infinity=False), st.integers(0, 17))
def test_formatted_floats(x, digits):
    tokens = [repr(x).encode(), f"{x:.{digits}e}".encode(), f"{x:.{digits}g}".encode()]
    if abs(x) < 1e20:
        tokens.append(f"{x:.{digits}f}".encode())
    kinds, values = K.parse_numbers(tokens)
    for t, k, v in zip(tokens, kinds, values):
        assert k != K.BAD
        if k == K.NUM:
            assert np.float64(v).tobytes() == np.float64(float(t)).tobytes(), t


# ----------------------------------------------------------------------------- whole files

def test_fast_reader_reads_real_meshes(meshes):
    for name in ("spot/spot_high.obj", "spot/spot_low.obj", "spot/spot_control_mesh.obj",
                 "sphere/icosphere5_smart_uv.obj"):
        path = meshes / name
        assert fast_result(path.read_bytes()) is not None, name
        assert_same(read(path, True), read(path, False))


def test_chunking_does_not_change_the_result(tmp_path, monkeypatch):
    """Chunks of a few lines: negative indices, n-gons, parts and comments across chunk boundaries."""
    r = random.Random(7)
    lines = ["# head", "mtllib none.mtl", "o first"]
    nv = nvt = 0
    for block in range(40):
        for _ in range(r.randint(1, 6)):
            lines.append(f"v {r.uniform(-5, 5):.6f} {r.uniform(-5, 5):.6f} {r.uniform(-5, 5):.6f}")
            lines.append(f"vt {r.random():.5f} {r.random():.5f}")
            nv += 1
            nvt += 1
        if block % 7 == 3:
            lines += ["g part%d" % block, "usemtl m%d" % (block % 3), "s off", "   # indented comment"]
        for _ in range(r.randint(1, 4)):
            k = r.randint(3, 6)
            corners = []
            for i in r.sample(range(1, nv + 1), min(k, nv)):
                vi = str(i) if r.random() < 0.5 else str(i - nv - 1)
                corners.append(f"{vi}/{r.randint(1, nvt)}")
            if len(corners) >= 3:
                lines.append("f " + " ".join(corners) + (" # c" if r.random() < 0.2 else ""))
    path = tmp_path / "chunks.obj"
    path.write_text("\n".join(lines) + "\n")
    whole = read(path, True)
    reference = read(path, False)
    assert_same(whole, reference)
    for size in (16, 100, 1000):
        monkeypatch.setattr(obj, "_CHUNK_BYTES", size)
        data = path.read_bytes()
        assert fast_result(data) is not None
        assert_same(read(path, True), reference)


def test_slow_numbers_land_in_their_places(tmp_path):
    text = """v 0.30000000000000004 1e-320 -0.7976931348623157e-8 0.123456789012345678 1 0.5 0.25
v 1 0 0 1234567890.1234567890123 0 0
v 0 1.00000000000000000000001 0
vt 0.1000000000000000055511151231257827 7e-400 3.14159265358979323846
vn 1e-310 0.33333333333333333333 0.5
f 1/1/1 2/1/1 3/1/1
"""
    path = tmp_path / "slow.obj"
    path.write_text(text)
    assert fast_result(path.read_bytes()) is not None
    fast = read(path, True)
    assert_same(fast, read(path, False))
    assert fast.positions[0, 0] == 0.30000000000000004 and fast.positions[0, 1] == 1e-320
    assert fast.corner_colors[0, 0, 0] == np.float32(0.123456789012345678)
    assert fast.stats["vertex_colors"] is True
    assert fast.corner_uvs[0, 0, 0] == 0.1000000000000000055511151231257827


@pytest.mark.parametrize("text", [
    "v 0 0 0\nv 1 0 nan\nv 0 1 0\nf 1 2 3\n",
    "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n",
    "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 0\n",
    "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2/1 3/0\n",
    "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1/ 2 3\n",
    "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\n",
    "v 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
    "v 0 0 0 1 1 1 1 1\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
    "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt\nvt \nf 1 2 3\n",
    "v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0\nf 1//1 2//1 3//1\n",
    "v 0 0 0\nv 1 0 0\nv 0 1 0\nf -4 2 3\n",
    "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 99999999999999999999\n",
    "v 0 0 0\nv 1 0 0\nv 0 1 0\n",
    "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 +3\n",
    "v 0x1 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
])
def test_fast_reader_gives_up_and_the_python_reader_explains(tmp_path, text):
    path = tmp_path / "bad.obj"
    path.write_text(text)
    assert fast_result(path.read_bytes()) is None
    assert_same(read(path, True), read(path, False))


def test_statement_errors_and_warnings_are_the_python_readers(tmp_path):
    path = tmp_path / "s.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nfoo 1\nbar\nf 1 2 3\nvn\n")
    fast, slow = read(path, True), read(path, False)
    assert isinstance(fast, MeshError) and "line 7" in str(fast)
    assert_same(fast, slow)
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nfoo 1\nbar\nf 1 2 3\n")
    fast = read(path, True)
    assert fast.stats["unknown_statements"] == 2
    assert_same(fast, read(path, False))


def test_normalised_bytes_go_through_the_same_reader(tmp_path):
    """CR line ends, tabs, continuations and a byte-order mark: _normalise first, then the kernels."""
    body = "v 0 0 0\r\nv\t1 0 0\r\nv 0 \\\r\n 1 0\r\nvt 0 0\r\nf 1/1 2/1 3/1"
    for data in (body.encode(), b"\xef\xbb\xbf" + body.encode(), body.replace("\r\n", "\r").encode()):
        path = tmp_path / "n.obj"
        path.write_bytes(data)
        assert fast_result(data) is not None
        assert_same(read(path, True), read(path, False))


# ----------------------------------------------------------------------------- generated files, both readers

NUMS = ["0", "1", "-1", "0.5", "-0.0", "1e3", "1E-3", "+2", ".5", "5.", "-.25", "1.5e+2", "0.30000000000000004",
        "123456789012345678", "1234567890123456789012", "1e400", "1e-400", "1e-320", "nan", "inf", "1e", "1.2.3",
        "--1", "-", ".", "0x10", "1_0", "1e5x", "12#c", "9007199254740993", "1e22", "1e23", "4e37", "1e38"]


def _number(r, bad):
    c = r.random()
    if c < 0.6:
        return f"{r.uniform(-10, 10):.{r.randint(0, 9)}f}"
    if c < 0.75:
        return repr(r.uniform(-1e3, 1e3))
    if c < 0.85 or r.random() > bad * 20:
        return f"{r.uniform(-1, 1):.{r.randint(1, 8)}e}"
    return r.choice(NUMS)


def _index(r, n, bad):
    c = r.random()
    if c < 0.8 or (c >= 0.93 and r.random() > bad * 20):
        return str(r.randint(1, max(n, 1)))
    if c < 0.93:
        return str(-r.randint(1, max(n, 1)))
    return r.choice(["0", "-0", str(n + 1), "+1", "1-", "x", "99999999999999999999", "0001", ""])


def _corner(r, n, form, bad):
    v, t, nn = _index(r, n, bad), _index(r, n, bad), _index(r, n, bad)
    if r.random() < bad:
        return r.choice([f"{v}/", f"{v}/{t}/", f"{v}//", f"/{v}", f"{v}/{t}/{nn}/1", f"{v}///{nn}"])
    return {"v": v, "vt": f"{v}/{t}", "vn": f"{v}//{nn}", "vtn": f"{v}/{t}/{nn}"}[form]


def messy_obj(seed: int, bad: float) -> bytes:
    """A random OBJ in the corners of the format; with probability ~`bad` per token, something broken."""
    r = random.Random(seed)
    n = r.randint(3, 12)
    forms = ["v", "vt", "vn", "vtn"]
    form = r.choice(forms)

    def sep():
        return r.choice([" "] * 8 + ["  ", "\t", " \t"])

    out = ["\ufeff"] if r.random() < 0.05 else []
    for _ in range(r.randint(1, 4)):
        for _ in range(n):
            count = r.choice([3] * 10 + [4, 6, 7] + ([2, 8] if r.random() < bad * 10 else [3]))
            out.append(r.choice([""] * 8 + [" ", "  "]) + "v" + "".join(sep() + _number(r, bad) for _ in range(count)))
            if r.random() < 0.8:
                count = r.choice([2, 2, 1, 3] + ([0, 4] if r.random() < bad * 10 else [2]))
                out.append("vt" + "".join(sep() + _number(r, bad) for _ in range(count)))
            if r.random() < 0.7:
                count = r.choice([3, 3, 3] + ([2, 4] if r.random() < bad * 10 else [3]))
                out.append("vn" + "".join(sep() + _number(r, bad) for _ in range(count)))
        if r.random() < 0.4:
            out.append(r.choice(["# comment", "", "s 1", "s off", "o part", "g group name", "usemtl x", "usemtl", "o",
                                 "mtllib none.mtl", "l 1 2", "p 1", "vx 1", "foo bar", "  # indented",
                                 "cstype bezier", "é unicode", "# with \\", "#\\"]))
        for _ in range(r.randint(1, 6)):
            k = r.choice([3] * 6 + [4, 5, 8] + ([2] if r.random() < bad * 10 else [3]))
            tail = r.choice([""] * 6 + [" ", " # note", "#x"] + (["\\"] if r.random() < bad * 10 else []))
            face_form = form if r.random() < 0.8 else r.choice(forms)
            out.append("f" + "".join(sep() + _corner(r, n, face_form if r.random() < 0.9 else r.choice(forms), bad)
                                     for _ in range(k)) + tail)
    eol = r.choice(["\n"] * 6 + ["\r\n", "\r"])
    text = eol.join(out) + (eol if r.random() < 0.8 else "")
    if r.random() < 0.05:
        text = text.replace("\n", "\\\n", 1)
    return text.encode("utf-8")


@pytest.mark.parametrize("bad", [0.0005, 0.002, 0.02])
def test_generated_files_read_the_same_by_both_readers(tmp_path, bad):
    path = tmp_path / "gen.obj"
    fast_used = 0
    for seed in range(400):
        data = messy_obj(seed, bad)
        path.write_bytes(data)
        fast_used += fast_result(data) is not None
        assert_same(read(path, True), read(path, False))
    assert fast_used > (100 if bad < 0.01 else 0)  # the fast reader is exercised, not only the fallback


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.integers(0, 2**32 - 1), st.sampled_from([0.0, 0.001, 0.01]))
def test_generated_files_hypothesis(tmp_path, seed, bad):
    path = tmp_path / "h.obj"
    path.write_bytes(messy_obj(seed, bad))
    assert_same(read(path, True), read(path, False))


# ----------------------------------------------------------------------------- the kernels' checks

def test_kernel_entry_points_check_their_input():
    good = np.frombuffer(b"v 0 0 0\n", np.uint8)
    bounds = np.array([0, len(good)], np.int64)
    with pytest.raises(ValueError, match="newline"):
        K.count_lines(np.frombuffer(b"v 0 0 0", np.uint8), np.array([0, 7], np.int64))
    with pytest.raises(ValueError, match="uint8"):
        K.count_lines(good.astype(np.int16), bounds)
    with pytest.raises(ValueError, match="rise"):
        K.count_lines(good, np.array([0, 3], np.int64))
    with pytest.raises(ValueError, match="start of a line"):
        K.count_lines(np.frombuffer(b"v 0\nv 1\n", np.uint8), np.array([0, 2, 8], np.int64))
    with pytest.raises(ValueError, match="count_lines"):
        K.parse_lines(good, bounds, np.zeros((2, K.N_COUNTS), np.int64))
    with pytest.raises(ValueError, match="token"):
        K.parse_numbers([b"1 2"])
    counts = K.count_lines(good, bounds)
    assert counts[0, K.C_V] == 1 and counts[0, K.C_LINES] == 1


def test_chunk_bounds_are_line_starts():
    data = b"".join(b"v %d 0 0\n" % i for i in range(1000)) + b"v" + b"0" * 5000 + b" 0 0\n"
    for chunks in (1, 2, 7, 64, 5000):
        b = K.chunk_bounds(np.frombuffer(data, np.uint8), chunks)
        assert b[0] == 0 and b[-1] == len(data) and (np.diff(b) >= 0).all()
        inner = b[1:-1][(b[1:-1] > 0) & (b[1:-1] < len(data))]
        assert all(data[i - 1] == 10 for i in inner)
        counts = K.count_lines(np.frombuffer(data, np.uint8), b)
        assert counts[:, K.C_V].sum() == 1000 and counts[:, K.C_CTRL].sum() == 1


def test_file_reading_keeps_every_byte(tmp_path):
    """_read_file: the bytes read_bytes() gives, with the spare byte that a missing last newline uses."""
    for data in (b"", b"v 0 0 0", b"v 0 0 0\n", bytes(range(256)) * 1000):
        path = tmp_path / "r.obj"
        path.write_bytes(data)
        spare = obj._read_file(path)
        assert spare[:-1].tobytes() == data and spare.dtype == np.uint8 and len(spare) == len(data) + 1
    path.write_bytes(b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3")  # no last newline: read in place
    assert read(path, True).triangle_count == 1
    assert_same(read(path, True), read(path, False))


def test_warm_up_runs_every_kernel():
    obj.warm_up()
    for kernel in (K._chunk_bounds, K._count_lines, K._parse_lines, K._collect_slow):
        assert kernel.signatures, kernel
