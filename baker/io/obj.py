"""Wavefront OBJ (+ MTL) reader over numpy and numba, without trimesh.

Two readers, one result. The fast one (`_read_fast`, kernels in baker.io._obj_kernels) cuts the file into
chunks of whole lines, counts each chunk's lines of every kind in parallel, and then parses all chunks in
parallel straight from the bytes, each into its own rows of the output arrays; numbers are converted exactly
(see that module), and the few that need a full decimal conversion go through numpy's parser. It reads the
common subset of OBJ (plain decimal numbers, `v`, `v/vt`, `v//vn`, `v/vt/vn` corners, indices in range) and
gives up on anything else. Then the Python reader (`_read_python`) reads the file: it reads everything below,
and it is the one that names the problem, with the file and line, in a file that cannot be read.

How the Python reader is fast: the file is read once and classified line by line with array operations on its
bytes (the first two or three bytes of each line say `v`, `vt`, `vn` or `f`). The lines of each kind
are gathered into one byte string (runs of consecutive lines are sliced, not copied line by line),
their keywords blanked, and all numbers parsed by numpy's C parser in one call; the structure
(numbers per line, the `/` slots of face corners) comes from vectorised scans of the same bytes.
Only the rare other lines (`o`, `g`, `usemtl`, `mtllib`, ...) go through a Python loop.

What it reads:
- `v x y z [w]` and `v x y z r g b [a]` (colours become corner_colors, taken as given), `vt u [v [w]]`,
  `vn x y z`;
- `f` with `v`, `v/vt`, `v//vn`, `v/vt/vn` corners, negative (relative) indices; polygons are
  fan-triangulated and every triangle of one polygon shares a `face_ids` value (the polygon's
  0-based position among the file's faces);
- `o` / `g` start a named part: the last of them before a face names its mesh (mesh_ids);
- `usemtl` picks the material (material_ids in first-use order); `mtllib` files (inside the OBJ's
  folder only) give Kd, d / Tr, Ke, Pr, Pm, map_Kd, map_Ke. A texture or MTL path that leaves the
  OBJ's folder is not read: it is ignored and counted in stats["paths_refused"]. If a file never says
  `usemtl` and its MTL defines exactly one material, that material is used.
- CRLF or CR line endings, tabs, comments (also at the end of data lines), blank lines, leading
  whitespace, `\\` line continuations, a UTF-8 byte-order mark.
`l`, `p`, `s` and free-form geometry statements are ignored. Smoothing groups are not used: corners
without `vn` get baker.mesh.smooth_normals, grouped by `v` index.
"""
from __future__ import annotations

import os
import re
from pathlib import Path
from typing import NamedTuple

import numpy as np

from baker.errors import MeshError
from baker.io import _common
from baker.mesh import Material, Mesh

_V, _VT, _VN, _F, _CTRL, _SKIP = 1, 2, 3, 4, 5, 0

# statements that are valid OBJ but carry nothing the baker uses
_KNOWN_UNUSED = {
    "s", "l", "p", "vp", "cstype", "deg", "bmat", "step", "curv", "curv2", "surf", "parm", "trim",
    "hole", "scrv", "sp", "end", "con", "mg", "bevel", "c_interp", "d_interp", "lod", "usemap",
    "maplib", "shadow_obj", "trace_obj", "ctech", "stech", "call", "csh",
}


def _float_error(label: str, kind: str, text: str, lineno: int) -> MeshError:
    return MeshError(f"{label}: line {lineno}: bad number in '{kind}' line: {text[:80]!r}")


class _Lines:
    """The file's bytes split into lines, with each line's kind."""

    def __init__(self, data: bytes):
        self._classify(data)
        if (self.c0 == 32).any():  # indented lines: strip leading spaces once, then classify again
            self._classify(re.sub(rb"(?m)^ +", b"", data))

    def _classify(self, data: bytes):
        self.data = data
        buf = np.frombuffer(data, np.uint8)
        self.nl = np.flatnonzero(buf == 10)
        self.ls = np.empty_like(self.nl)
        self.ls[:1] = 0
        self.ls[1:] = self.nl[:-1] + 1
        last = len(buf) - 1
        c0 = buf[self.ls]
        c1 = buf[np.minimum(self.ls + 1, last)]
        c2 = buf[np.minimum(self.ls + 2, last)]
        kind = np.full(len(self.ls), _CTRL, np.uint8)
        is_v = c0 == ord("v")
        kind[is_v & (c1 == 32)] = _V
        kind[is_v & (c1 == ord("t")) & (c2 == 32)] = _VT
        kind[is_v & (c1 == ord("n")) & (c2 == 32)] = _VN
        kind[(c0 == ord("f")) & (c1 == 32)] = _F
        kind[(c0 == 10) | (c0 == ord("#"))] = _SKIP
        kind[((c0 == ord("s")) | (c0 == ord("l")) | (c0 == ord("p"))) & ((c1 == 32) | (c1 == 10))] = _SKIP
        self.kind = kind
        self.c0 = c0

    def text(self, i: int) -> str:
        return self.data[self.ls[i] : self.nl[i]].decode("utf-8", "replace")

    def gather(self, code: int):
        """All lines of one kind as b"\n" + lines (each ending in \n), their line indices, and where
        each line starts in those bytes. Comments after the data are removed."""
        idx = np.flatnonzero(self.kind == code)
        if len(idx) == 0:
            return b"\n", idx, idx
        brk = np.flatnonzero(np.diff(idx) != 1) + 1
        first = idx[np.r_[0, brk]]
        last = idx[np.r_[brk - 1, len(idx) - 1]]
        mv = memoryview(self.data)
        parts = [b"\n"]
        parts += [mv[s:e] for s, e in zip(self.ls[first].tolist(), (self.nl[last] + 1).tolist())]
        chunk = b"".join(parts)
        if b"#" in chunk:  # comments after the data
            chunk = re.sub(rb"#[^\n]*", b"", chunk)
            starts = np.flatnonzero(np.frombuffer(chunk, np.uint8) == 10)[:-1] + 1
        else:
            lengths = self.nl[idx] + 1 - self.ls[idx]
            starts = np.ones(len(idx), np.int64)
            np.cumsum(lengths[:-1], out=starts[1:])
            starts[1:] += 1
        return chunk, idx, starts


def _normalise(data: bytes) -> bytes:
    """One line ending, spaces for tabs; each test is a fast single-byte search that is rarely true."""
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    if b"\r" in data:
        data = data.replace(b"\r\n", b"\n").replace(b"\r", b"\n")
    for ws in (b"\t", b"\x0b", b"\x0c"):
        if ws in data:
            data = data.replace(ws, b" ")
    if b"\\" in data and b"\\\n" in data:
        data = data.replace(b"\\\n", b" ")
    if not data.endswith(b"\n"):
        data += b"\n"
    return data


def _per_line(positions: np.ndarray, starts: np.ndarray, end: int) -> np.ndarray:
    """How many of the sorted byte `positions` fall in each line [starts[i], starts[i+1])."""
    return np.diff(np.searchsorted(positions, np.r_[starts, end]))


def _mark_lines(chunk: bytes, keyword: bytes, marker: bytes) -> bytes:
    """Replace each line's keyword by a marker number: b"\nv 1 2\nv 3 4\n" -> b"\nM 1 2\nM 3 4\n"."""
    return chunk.replace(b"\n" + keyword, b"\n" + marker + b" ")


def _parse_floats(label, lines: _Lines, code: int, keyword: str, max_count: int):
    """All numbers of the lines of one kind: (values (n, maxcount) NaN-padded, counts, line indices).

    A line with more than `max_count` numbers is an error, found before the padded table is allocated.
    """
    chunk, idx, starts = lines.gather(code)
    n = len(idx)
    if n == 0:
        return np.zeros((0, 3)), np.zeros(0, np.int64), idx
    # fast path: +inf marks each line's start; a genuine +inf in the file sends us to the byte scan
    vals = None
    try:
        vals = np.fromstring(_mark_lines(chunk, keyword.encode() + b" ", b"inf"), dtype=np.float64, sep=" ")
    except ValueError:
        pass
    if vals is not None:
        mark = np.flatnonzero(vals == np.inf)
        if len(mark) == n and mark[0] == 0:
            counts = np.diff(mark, append=len(vals)) - 1
            c = int(counts.max())
            if int(counts.min()) == c:
                return vals.reshape(n, c + 1)[:, 1:], counts, idx
            if c > max_count:
                raise _first_bad_line(label, lines, idx, counts > max_count,
                                      f"'{keyword}' line with more than {max_count} numbers")
            keep = np.ones(len(vals), bool)
            keep[mark] = False
            return _ragged(vals[keep], counts, n), counts, idx
    # byte scan: count whitespace-separated tokens per line, then parse and compare
    a = np.frombuffer(chunk, np.uint8).copy()
    a[starts] = 32
    if len(keyword) == 2:
        a[starts + 1] = 32
    ws = (a == 32) | (a == 10)
    tok = ~ws
    tok[1:] &= ws[:-1]
    counts = _per_line(np.flatnonzero(tok), starts, len(a))
    total = int(counts.sum())
    try:
        vals = np.fromstring(a.tobytes() + b" 0", dtype=np.float64, sep=" ")[:-1]
    except ValueError:
        vals = None
    if vals is None or len(vals) != total:
        for i in idx.tolist():  # error path: find the line and say what is wrong
            text = lines.text(i)
            try:
                [float(x) for x in text.split("#")[0].split()[1:]]
            except ValueError:
                raise _float_error(label, keyword, text, i + 1) from None
        raise MeshError(f"{label}: unreadable numbers in '{keyword}' lines")
    if int(counts.max()) > max_count:
        raise _first_bad_line(label, lines, idx, counts > max_count,
                              f"'{keyword}' line with more than {max_count} numbers")
    return _ragged(vals, counts, n), counts, idx


def _ragged(vals: np.ndarray, counts: np.ndarray, n: int) -> np.ndarray:
    c = int(counts.max()) if n else 0
    if int(counts.min()) == c:
        return vals.reshape(n, c)
    rows = np.full((n, c), np.nan)
    line = np.repeat(np.arange(n), counts)
    col = np.arange(len(vals)) - np.repeat(np.cumsum(counts) - counts, counts)
    rows[line, col] = vals
    return rows


def _first_bad_line(label, lines, idx, mask, what):
    j = int(np.flatnonzero(mask)[0])
    i = int(idx[j])
    return MeshError(f"{label}: line {i + 1}: {what}: {lines.text(i)[:80]!r}")


_INDEX_MARK = 99999999999  # starts each face line in the fast path; larger than any valid index
# digits, minus and whitespace stay, slashes become spaces, anything else an 'x' that numpy refuses
_FACE_TABLE = bytes(c if chr(c) in "0123456789- \n" else (32 if c == 47 else ord("x")) for c in range(256))


def _uniform_slashes(reduced: bytes) -> int | None:
    """`reduced` is the face bytes without digits and minus signs: each corner is " ", " /" or " //"."""
    if not reduced.replace(b" //", b"").translate(None, b"\n"):
        return 2
    if not reduced.replace(b" /", b"").translate(None, b"\n"):
        return 1
    return None


def _faces_fast(chunk: bytes, n: int):
    """Faces whose corners all have the same form (v, v/vt, v//vn or v/vt/vn), parsed with bytes ops.

    Returns None whenever anything is unusual; the byte scan then parses (or explains) the file.
    """
    s = _mark_lines(chunk, b"f ", str(_INDEX_MARK).encode())
    if b"-" in s and (b"--" in s or b"- " in s or b"-/" in s or b"-\n" in s):
        return None  # numpy would read a lone "-" as part of the next number
    dd = 0
    tokens = None
    k = 0
    if b"/" in s:
        dd = s.count(b"//")
        if dd:
            s = s.replace(b"//", b"/0/")
        reduced = s.translate(None, b"0123456789-")
        k = _uniform_slashes(reduced)
        if k is None and (b"  " in s or b" \n" in s):  # extra spaces: tidy up, then look again
            while b"  " in s:
                s = s.replace(b"  ", b" ")
            s = s.replace(b" \n", b"\n")
            reduced = s.translate(None, b"0123456789-")
            k = _uniform_slashes(reduced)
        if k is None:
            return None
        tokens = (len(reduced) - (n + 1)) // (k + 1)
    try:
        vals = np.fromstring(s.translate(_FACE_TABLE), dtype=np.int64, sep=" ")
    except ValueError:
        return None
    mark = np.flatnonzero(vals == _INDEX_MARK)
    if len(mark) != n or mark[0] != 0:
        return None
    per_line = np.diff(mark, append=len(vals)) - 1
    if k:
        if (per_line % (k + 1)).any() or int(per_line.sum()) != tokens * (k + 1):
            return None
        counts = per_line // (k + 1)
    else:
        counts = per_line
    if len(vals) == (3 * (k + 1) + 1) * n:  # all triangles: drop the marker column without a mask
        vals = vals.reshape(n, -1)[:, 1:].reshape(-1, k + 1)
    else:
        keep = np.ones(len(vals), bool)
        keep[mark] = False
        vals = vals[keep].reshape(-1, k + 1)
    if vals.size == 0:
        return None
    zero_count = int(np.count_nonzero(vals == 0)) if (dd or vals.min() <= 0) else 0
    if zero_count != dd or (dd and ((vals[:, 0] == 0).any() or (vals[:, -1] == 0).any())):
        return None  # a genuine index 0: let the byte scan say where
    v = vals[:, 0]
    vt = vals[:, 1] if k >= 1 and not (k == 2 and dd == len(vals)) else None
    vn = vals[:, 2] if k == 2 else None
    return v, vt, vn, counts


def _parse_faces(label, lines: _Lines):
    """Face corners: (v, vt, vn) raw OBJ indices per corner (0 = absent), corners per face, face line indices."""
    chunk, idx, starts = lines.gather(_F)
    if len(idx) == 0:
        z = np.zeros(0, np.int64)
        return z, z, z, z, idx
    fast = _faces_fast(chunk, len(idx))
    if fast is not None:
        return (*fast, idx)
    a = np.frombuffer(chunk, np.uint8).copy()
    a[starts] = 32
    n = len(a)
    digit = (a >= 48) & (a <= 57)
    slash = a == 47
    minus = a == 45
    ok = digit | slash | minus | (a == 32) | (a == 10)
    if not ok.all():
        pos = int(np.flatnonzero(~ok)[0])
        line = int(np.searchsorted(starts, pos, "right") - 1)
        raise MeshError(
            f"{label}: line {int(idx[line]) + 1}: unexpected character in face: {lines.text(int(idx[line]))[:80]!r}"
        )
    numch = digit | minus
    start = numch.copy()
    start[1:] &= ~numch[:-1]
    # structure rules, checked where the rare characters are
    bad_at = []
    mpos = np.flatnonzero(minus)
    if len(mpos):
        nxt = a[np.minimum(mpos + 1, n - 1)]
        bad = ~start[mpos] | ~((nxt >= 48) & (nxt <= 57))
        if bad.any():
            bad_at.append(int(mpos[bad][0]))
    spos = np.flatnonzero(slash)
    if len(spos):
        prv = a[spos - 1]
        nxt = a[np.minimum(spos + 1, n - 1)]
        prv2 = a[np.maximum(spos - 2, 0)]
        prv_digit = (prv >= 48) & (prv <= 57)
        nxt_num = ((nxt >= 48) & (nxt <= 57)) | (nxt == 45)
        # "a/b": digit before, number after; "a//c": the first slash has a digit before and a slash after,
        # the second a slash before (itself after a digit) and a number after
        good = (prv_digit & (nxt_num | (nxt == 47))) | ((prv == 47) & (prv2 >= 48) & (prv2 <= 57) & nxt_num)
        if not good.all():
            bad_at.append(int(spos[~good][0]))
    if bad_at:
        pos = min(bad_at)
        line = int(np.searchsorted(starts, pos, "right") - 1)
        raise MeshError(f"{label}: line {int(idx[line]) + 1}: malformed face corner: {lines.text(int(idx[line]))[:80]!r}")

    ns = np.flatnonzero(start)
    if len(spos):
        pc = a[ns - 1]
        ppc = a[np.maximum(ns - 2, 0)]
        after_dd = (pc == 47) & (ppc == 47)
        slot = np.where(pc == 47, np.where(after_dd, 2, -1), 0)
        for _ in range(2):
            u = np.flatnonzero(slot < 0)
            if len(u) == 0:
                break
            prev = slot[u - 1]
            known = prev >= 0
            slot[u[known]] = prev[known] + 1
        too_many = (slot < 0) | (slot > 2)
        dd_at = np.flatnonzero(after_dd)
        too_many[dd_at[slot[dd_at - 1] != 0]] = True  # "a/b//c": the // must follow the first index
        if too_many.any():
            pos = int(ns[too_many][0])
            line = int(np.searchsorted(starts, pos, "right") - 1)
            raise MeshError(f"{label}: line {int(idx[line]) + 1}: face corner with more than 3 indices: "
                            f"{lines.text(int(idx[line]))[:80]!r}")
        a[spos] = 32
    else:
        slot = None
    try:
        vals = np.fromstring(a.tobytes() + b" 0", dtype=np.int64, sep=" ")[:-1]
    except ValueError:
        vals = None
    if vals is None or len(vals) != len(ns):
        raise MeshError(f"{label}: unreadable face indices")
    if slot is None:
        v = vals
        vt = vn = None
        corner_pos = ns
    else:
        is_corner = slot == 0
        v = vals[is_corner]
        ci = np.cumsum(is_corner) - 1
        vt = np.zeros(len(v), np.int64)
        vn = np.zeros(len(v), np.int64)
        s1 = slot == 1
        s2 = slot == 2
        vt[ci[s1]] = vals[s1]
        vn[ci[s2]] = vals[s2]
        corner_pos = ns[is_corner]
        if not s1.any():
            vt = None
        if not s2.any():
            vn = None
    counts = _per_line(corner_pos, starts, n)
    if (vals == 0).any():
        pos = int(ns[np.flatnonzero(vals == 0)[0]])
        line = int(np.searchsorted(starts, pos, "right") - 1)
        raise MeshError(f"{label}: line {int(idx[line]) + 1}: index 0 in face (OBJ indices start at 1): "
                        f"{lines.text(int(idx[line]))[:80]!r}")
    return v, vt, vn, counts, idx


def _resolve(raw, before, total: int, label, lines, idx, counts, what, present=None):
    """OBJ indices (1-based, negative = relative to what precedes the face's line) to 0-based, checked.

    `before` is, per face, how many entries of this kind precede its line (needed only for negative
    indices). Corners where `present` is False (no index of this kind, raw 0) come back as -1.
    """
    lo = int(raw.min())
    if lo < 0:
        out = np.where(raw < 0, np.repeat(before, counts) + raw, raw - 1)
    else:
        out = raw - 1
    if present is not None and not present.all():
        out[~present] = -1
        bad = ((out < 0) | (out >= total)) & present
    elif int(out.min()) < 0 or int(out.max()) >= total:
        bad = (out < 0) | (out >= total)
    else:
        return out
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        face = int(np.searchsorted(np.cumsum(counts), k, "right"))
        i = int(idx[face])
        where = " before this line" if raw[k] < 0 else ""
        raise MeshError(
            f"{label}: line {i + 1}: {what} index {int(raw[k])} out of range (the file has {total:,} "
            f"{what} entries{where}): {lines.text(i)[:80]!r}"
        )
    return out


def _is_file(path: Path) -> bool:
    """Path.is_file() that answers False where the name cannot be looked up (too long, not permitted)."""
    try:
        return path.is_file()
    except OSError:
        return False


def _inside(folder: Path, rel: str) -> Path | None:
    rel = rel.strip().strip('"').replace("\\", "/")
    if not rel or "\x00" in rel:
        return None
    p = Path(rel)
    candidate = (p if p.is_absolute() else folder / p).resolve()
    root = folder.resolve()
    return candidate if candidate.is_relative_to(root) else None


_MAP_OPTIONS = {"-blendu": 1, "-blendv": 1, "-bm": 1, "-boost": 1, "-cc": 1, "-clamp": 1, "-imfchan": 1,
                "-mm": 2, "-o": 3, "-s": 3, "-t": 3, "-texres": 1, "-type": 1}


def _map_filename(rest: str) -> str:
    toks = rest.split()
    i = 0
    while i < len(toks) and toks[i].lower() in _MAP_OPTIONS:
        n = _MAP_OPTIONS[toks[i].lower()]
        i += 1
        taken = 0
        while taken < n and i < len(toks) - 1:  # the last token is always part of the name
            try:
                float(toks[i])
            except ValueError:
                if taken and n == 3:  # -o/-s/-t take 1 to 3 numbers
                    break
                if toks[i].lower() not in ("on", "off") and n != 1:
                    break
            i += 1
            taken += 1
    return " ".join(toks[i:])


def parse_mtl(path: Path, folder: Path, stats: dict) -> dict[str, Material]:
    """Materials of one MTL file. Bad values are skipped with a warning: materials never block a bake."""
    from baker.io.images import Texture

    warnings_ = stats.setdefault("warnings", [])
    out: dict[str, Material] = {}
    try:
        text = path.read_bytes().decode("utf-8", "replace")
    except OSError as exc:
        warnings_.append(f"material library {path.name}: cannot read ({exc.strerror or exc})")
        return out
    mat = None
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip() if not raw.lstrip().startswith("newmtl") else raw.strip()
        if not line:
            continue
        key, _, rest = line.partition(" ")
        key = key.strip()
        rest = rest.strip()
        low = key.lower()
        if low == "newmtl":
            mat = Material(name=rest)
            out[rest] = mat
            continue
        if mat is None:
            continue
        try:
            nums = [float(x) for x in rest.split()] if low in ("kd", "ke", "d", "tr", "pr", "pm") else None
            if nums is not None and (not nums or not all(np.isfinite(nums))):
                raise ValueError(rest)
        except ValueError:
            warnings_.append(f"{path.name} line {lineno}: bad value for {key}, ignored")
            continue
        if low == "kd":
            rgb = (nums * 3)[:3] if len(nums) == 1 else nums[:3]
            mat.base_color = (rgb[0], rgb[1], rgb[2], mat.base_color[3])
        elif low == "ke":
            rgb = (nums * 3)[:3] if len(nums) == 1 else nums[:3]
            mat.emissive = (rgb[0], rgb[1], rgb[2])
        elif low == "d":
            mat.opacity = min(max(nums[0], 0.0), 1.0)
            mat.base_color = mat.base_color[:3] + (mat.opacity,)
        elif low == "tr":
            mat.opacity = min(max(1.0 - nums[0], 0.0), 1.0)
            mat.base_color = mat.base_color[:3] + (mat.opacity,)
        elif low == "pr":
            mat.roughness = min(max(nums[0], 0.0), 1.0)
        elif low == "pm":
            mat.metallic = min(max(nums[0], 0.0), 1.0)
        elif low in ("map_kd", "map_ke"):
            name = _map_filename(rest)
            target = _inside(folder, name)
            if target is None:
                stats["paths_refused"] = stats.get("paths_refused", 0) + 1
                warnings_.append(f"{path.name} line {lineno}: texture path {name!r} leaves the OBJ's folder; not read")
                continue
            if not _is_file(target):
                stats["textures_missing"] = stats.get("textures_missing", 0) + 1
                warnings_.append(f"{path.name} line {lineno}: texture {name!r} not found")
                continue
            tex = Texture(path=target, name=str(target))
            if low == "map_kd":
                mat.base_color_texture = tex
            else:
                mat.emissive_texture = tex
    return out


def _statement_before(lines: list, f_idx: np.ndarray) -> np.ndarray:
    """Per face, which of the statements at `lines` (sorted line numbers) comes last before it; -1: none."""
    if not lines:
        return np.full(len(f_idx), -1, np.int64)
    return np.searchsorted(np.asarray(lines, np.int64), f_idx, "right") - 1


def _per_triangle_ids(ids_of_face: np.ndarray, names: list, face_of_tri: np.ndarray) -> np.ndarray:
    """ids_of_face[face_of_tri]; with one name every id is 0."""
    if len(names) == 1:
        return np.zeros(len(face_of_tri), np.int64)
    return ids_of_face[face_of_tri]


def _names_to_ids(state: np.ndarray, names: list[str], default: str):
    """Per-face index into `names` (-1 = before any; nondecreasing in file order) to compact ids in
    first-use order, and those names (a name used twice keeps one id)."""
    if len(state) == 0:
        return state, []
    if state[0] == state[-1]:  # one statement (or none) before every face
        return np.zeros(len(state), np.int64), [default if state[0] < 0 else names[state[0]]]
    run = np.flatnonzero(np.diff(state)) + 1
    used = state[np.r_[0, run]].tolist()
    remap = np.zeros(len(names) + 1, np.int64)
    out_names: list[str] = []
    key_to_id: dict[str, int] = {}
    for st in used:
        nm = default if st < 0 else names[st]
        if nm not in key_to_id:
            key_to_id[nm] = len(out_names)
            out_names.append(nm)
        remap[st + 1] = key_to_id[nm]
    return remap[state + 1], out_names


class _Parsed(NamedTuple):
    """What a reader makes of the file's lines, before triangulation and materials."""
    positions: np.ndarray  # (V, 3) float64
    colors: np.ndarray | None  # (V, 4) float64 where some `v` line has colours
    uv: np.ndarray  # (VT, 2)
    normals: np.ndarray  # (VN, 3) float64
    cv: np.ndarray  # per face corner, 0-based vertex
    cvt: np.ndarray | None  # per corner, 0-based texture coordinate or -1; None where no corner has one
    cvn: np.ndarray | None  # likewise for normals
    counts: np.ndarray  # corners per face
    f_idx: np.ndarray  # 0-based line number of each face
    obj_lines: list
    obj_names: list
    mat_lines: list
    mat_names: list
    mtllibs: list


def _statements(label: str, items, stats: dict):
    """The few statement lines that are neither data nor comments: (line index, text) in file order."""
    obj_lines, obj_names, mat_lines, mat_names, mtllibs = [], [], [], [], []
    unknown = 0
    for i, text in items:
        text = text.strip()
        key, _, rest = text.partition(" ")
        rest = rest.strip()
        if key in ("o", "g"):
            obj_lines.append(i)
            obj_names.append(rest or "default")
        elif key == "usemtl":
            mat_lines.append(i)
            mat_names.append(rest or "default")
        elif key == "mtllib":
            if rest:
                mtllibs.append(rest)
        elif key in ("v", "vt", "vn", "f"):
            raise MeshError(f"{label}: line {i + 1}: '{key}' statement without values")
        elif key not in _KNOWN_UNUSED:
            unknown += 1
    if unknown:
        stats["unknown_statements"] = unknown
        stats["warnings"].append(f"{unknown:,} lines with unknown statements ignored")
    return obj_lines, obj_names, mat_lines, mat_names, mtllibs


def _read_python(label: str, data: bytes, stats: dict) -> _Parsed:
    """The reader over numpy's parsers: reads every file the format allows, and names the problem (file and
    line) in every file that it refuses."""
    lines = _Lines(_normalise(data))
    ctrl = np.flatnonzero(lines.kind == _CTRL).tolist()
    statements = _statements(label, ((i, lines.text(i)) for i in ctrl), stats)

    v_rows, v_counts, v_idx = _parse_floats(label, lines, _V, "v", 7)
    if len(v_idx) and v_counts.min() < 3:
        raise _first_bad_line(label, lines, v_idx, v_counts < 3, "vertex with fewer than 3 coordinates")
    if len(v_idx) and v_counts.max() > 7:
        raise _first_bad_line(label, lines, v_idx, v_counts > 7, "vertex with more than 7 numbers")
    positions = v_rows[:, :3] if len(v_idx) else np.zeros((0, 3))
    colors = None
    if len(v_idx) and v_counts.max() >= 6:
        colors = np.ones((len(v_idx), 4))
        has = v_counts >= 6
        colors[has, :3] = v_rows[has, 3:6]
        if v_rows.shape[1] >= 7:
            has_a = v_counts == 7
            colors[has_a, 3] = v_rows[has_a, 6]

    vt_rows, vt_counts, vt_idx = _parse_floats(label, lines, _VT, "vt", 3)
    if len(vt_idx) and vt_counts.max() > 3:
        raise _first_bad_line(label, lines, vt_idx, vt_counts > 3, "texture coordinate with more than 3 numbers")
    uv = np.zeros((len(vt_idx), 2))
    if len(vt_idx):
        uv[:, : min(2, vt_rows.shape[1])] = vt_rows[:, :2]
        uv[np.isnan(uv) & (vt_counts[:, None] == 1) & (np.arange(2) == 1)] = 0.0  # "vt u": v defaults to 0

    vn_rows, vn_counts, vn_idx = _parse_floats(label, lines, _VN, "vn", 3)
    if len(vn_idx) and (vn_counts.min() < 3 or vn_counts.max() > 3):
        raise _first_bad_line(label, lines, vn_idx, vn_counts != 3, "normal without exactly 3 numbers")
    normals = vn_rows[:, :3] if len(vn_idx) else np.zeros((0, 3))

    fv, fvt, fvn, counts, f_idx = _parse_faces(label, lines)
    if len(f_idx) == 0:
        raise MeshError(f"{label}: the file has no faces ('f' lines); nothing to bake")
    if counts.min() < 3:
        raise _first_bad_line(label, lines, f_idx, counts < 3, "face with fewer than 3 corners")

    # relative indices count what was defined before the face's line
    def before(idx_kind):
        return np.searchsorted(idx_kind, f_idx) if len(idx_kind) else np.zeros(len(f_idx), np.int64)

    has_neg = (fv < 0).any() or (fvt is not None and (fvt < 0).any()) or (fvn is not None and (fvn < 0).any())
    cv = _resolve(fv, before(v_idx) if has_neg else None, len(v_idx), label, lines, f_idx, counts, "vertex")
    cvt = cvn = None
    if fvt is not None:
        cvt = _resolve(fvt, before(vt_idx) if has_neg else None, len(vt_idx), label, lines, f_idx, counts,
                       "texture coordinate", present=fvt != 0)
    if fvn is not None:
        cvn = _resolve(fvn, before(vn_idx) if has_neg else None, len(vn_idx), label, lines, f_idx, counts,
                       "normal", present=fvn != 0)
    return _Parsed(positions, colors, uv, normals, cv, cvt, cvn, counts, f_idx, *statements)


# bytes per chunk of the parallel reader; files up to this size are read as one chunk
_CHUNK_BYTES = 1 << 20


def _normalised(raw: np.ndarray) -> np.ndarray:
    """_normalise's bytes in a writable array (the kernels are compiled for writable arrays only)."""
    return np.frombuffer(bytearray(_normalise(raw.tobytes())), np.uint8)


def _read_fast(label: str, spare: np.ndarray, stats: dict) -> _Parsed | None:
    """The numba reader (baker.io._obj_kernels): the same result as _read_python for the files it reads, None
    for the others (anything unusual, and every file with an error), which _read_python then reads or explains.

    spare: the file's bytes and one more (writable uint8 array): a missing last newline goes there, as
    _normalise would append it."""
    from numba import get_num_threads

    from baker.io import _obj_kernels as K

    raw = spare[:-1]
    n = len(raw)
    normalised = False
    if n == 0 or (n >= 3 and raw[0] == 0xEF and raw[1] == 0xBB and raw[2] == 0xBF):
        buf = _normalised(raw)
        normalised = True
    elif raw[-1] != 10:
        buf = spare
        buf[n] = 10
    else:
        buf = raw
    chunks = max(1, min(len(buf) // _CHUNK_BYTES, 64 * get_num_threads()))
    if chunks > 1:
        chunks = max(chunks, 4 * get_num_threads())
    bounds = K.chunk_bounds(buf, chunks)
    counts = K.count_lines(buf, bounds)
    if counts[:, K.C_FLAG].any() and not normalised:
        # CR line ends, tabs, line continuations: the same lines once _normalise has rewritten them
        buf = _normalised(raw)
        bounds = K.chunk_bounds(buf, chunks)
        counts = K.count_lines(buf, bounds)
    if counts[:, K.C_F].sum() == 0:
        return None
    a, res, base = K.parse_lines(buf, bounds, counts)
    if (res[:, K.R_STATUS] != K.OK).any():
        return None
    if res[:, K.R_SLOW].any():  # numbers that need the full conversion: numpy's, as float()
        tok, dkind, didx = K.collect_slow(buf, bounds, base, res)
        try:
            vals = np.fromstring(tok[:-1].tobytes(), dtype=np.float64, sep=" ")
        except ValueError:
            return None
        if len(vals) != len(didx):
            return None
        for code, name in ((K.D_POS, "pos"), (K.D_EXT, "ext"), (K.D_UV, "uv"), (K.D_NRM, "nrm")):
            sel = dkind == code
            if sel.any():
                a[name].reshape(-1)[didx[sel]] = vals[sel]

    ctrl = a["ctrl"]
    statements = _statements(
        label, ((int(i), buf[s:e].tobytes().decode("utf-8", "replace")) for i, s, e in ctrl.tolist()), stats
    )
    vcount = a["vcount"]
    colors = None
    if len(vcount) and int(res[:, K.R_MAX_V].max()) >= 6:
        ext = a["ext"]
        colors = np.ones((len(vcount), 4))
        has = vcount >= 6
        colors[has, :3] = ext[has, :3]
        has_a = vcount == 7
        colors[has_a, 3] = ext[has_a, 3]
    cvt = a["cvt"] if res[:, K.R_WITH_VT].any() else None
    cvn = a["cvn"] if res[:, K.R_WITH_VN].any() else None
    return _Parsed(a["pos"], colors, a["uv"], a["nrm"], a["cv"], cvt, cvn, a["fcount"], a["fline"], *statements)


def _read_file(path: Path) -> np.ndarray:
    """The file's bytes and one spare byte, in a uint8 array. (numpy asks for huge pages for big arrays, which
    makes first touching 50 MB about twice as fast as a bytes object's pages.)"""
    with open(path, "rb", buffering=0) as f:
        size = os.fstat(f.fileno()).st_size
        buf = np.empty(size + 1, np.uint8)
        view = memoryview(buf)
        got = 0
        while got < size:
            k = f.readinto(view[got:size])
            if not k:
                break
            got += k
        rest = f.read()  # a file that grew since fstat: all of it, as read_bytes() reads it
    if rest:
        return np.frombuffer(buf[:got].tobytes() + rest + b"\0", np.uint8).copy()
    return buf[: got + 1]


def warm_up() -> None:
    """Compile (or load from NUMBA_CACHE_DIR) the fast reader's kernels with a tiny file held in memory, so that
    the first OBJ a process reads pays no compile: every kernel, a slow number and a missing last newline."""
    text = b"v 0 0 0\nv 1 0 0.30000000000000004\nv 0 1 0\nvt 0 0\nvn 0 0 1\no part\nf 1/1/1 2/1/1 -1/1/1"
    spare = np.frombuffer(text + b"\0", np.uint8).copy()
    if _read_fast("warm-up", spare, {"format": "obj", "warnings": []}) is None:
        raise AssertionError("the OBJ warm-up file did not go through the fast reader")


def load_obj(path: Path, label: str, *, require_uvs: bool = False) -> Mesh:
    try:
        spare = _read_file(path)
    except OSError as exc:
        raise MeshError(f"{label}: cannot read file: {exc.strerror or exc}") from None
    stats: dict = {"format": "obj", "warnings": []}
    parsed = _read_fast(label, spare, stats)
    if parsed is None:
        parsed = _read_python(label, spare[:-1].tobytes(), stats)
    positions, colors, uv, normals, cv, cvt, cvn, counts, f_idx = parsed[:9]
    obj_lines, obj_names, mat_lines, mat_names, mtllibs = parsed[9:]
    if colors is not None:
        stats["vertex_colors"] = True

    # fan triangulation: polygon corners c0, ck, ck+1
    F = len(counts)
    all_triangles = int(counts.max()) == 3
    if all_triangles:
        tri_corner = None  # corner c of triangle t is corner 3t + c
        face_of_tri = np.arange(F, dtype=np.int64)
    else:
        ntri = counts - 2
        face_of_tri = np.repeat(np.arange(F, dtype=np.int64), ntri)
        first_corner = np.cumsum(counts) - counts
        k = np.arange(len(face_of_tri), dtype=np.int64) - np.repeat(np.cumsum(ntri) - ntri, ntri) + 1
        c0 = first_corner[face_of_tri]
        tri_corner = np.stack([c0, c0 + k, c0 + k + 1], axis=1)
    stats["polygons"] = F
    stats["ngons_triangulated"] = int((counts > 3).sum())

    def per_triangle(corner_values):
        return corner_values.reshape(-1, 3) if all_triangles else np.take(corner_values, tri_corner)

    triangles = per_triangle(cv)
    corner_uvs = None
    uv_missing = 0
    if cvt is not None and len(uv):
        ti = per_triangle(cvt)
        if int(ti.min()) >= 0:
            corner_uvs = np.take(uv, ti, axis=0)
        else:
            missing = ti < 0
            corner_uvs = np.take(uv, np.maximum(ti, 0), axis=0)
            corner_uvs[missing] = 0.0
            uv_missing = int(np.unique(face_of_tri[missing.any(axis=1)]).size)
    corner_normals = None
    if cvn is not None and len(normals):
        ni = per_triangle(cvn)
        normals32 = normals.astype(np.float32)
        if int(ni.min()) >= 0:
            corner_normals = np.take(normals32, ni, axis=0)
        else:
            corner_normals = np.take(normals32, np.maximum(ni, 0), axis=0)
            corner_normals[ni < 0] = np.nan
    corner_colors = np.take(colors, triangles, axis=0) if colors is not None else None

    # parts and materials from the statements before each face
    stem = path.stem or "mesh"
    mesh_of_face, mesh_names = _names_to_ids(_statement_before(obj_lines, f_idx), obj_names, stem)

    folder = path.parent
    library: dict[str, Material] = {}
    for lib in mtllibs:
        target = _inside(folder, lib)
        if target is None or not _is_file(target):
            # Blender writes one name that may contain spaces; older writers list several
            found = False
            for part in lib.split():
                t = _inside(folder, part)
                if t is not None and _is_file(t):
                    library.update(parse_mtl(t, folder, stats))
                    found = True
            if not found:
                if target is None:
                    stats["paths_refused"] = stats.get("paths_refused", 0) + 1
                    stats["warnings"].append(f"material library {lib!r} leaves the OBJ's folder; not read")
                else:
                    stats["warnings"].append(f"material library {lib!r} not found")
            continue
        library.update(parse_mtl(target, folder, stats))
    mat_state = _statement_before(mat_lines, f_idx)
    if not mat_lines and len(library) == 1:
        only = next(iter(library))
        mat_names = [only]
        mat_state = np.zeros(F, np.int64)
    mat_of_face, used_mat_names = _names_to_ids(mat_state, mat_names, "\x00default")
    materials = []
    missing_mats = 0
    for nm in used_mat_names:
        if nm == "\x00default":
            materials.append(Material(name="default"))
        elif nm in library:
            materials.append(library[nm])
        else:
            missing_mats += 1
            materials.append(Material(name=nm))
    if missing_mats and library:
        stats["warnings"].append(f"{missing_mats} materials used by 'usemtl' are not in the material library")

    return _common.finish(
        label,
        positions=positions,
        triangles=triangles,
        corner_uvs=corner_uvs,
        corner_normals=corner_normals,
        corner_colors=corner_colors,
        face_ids=face_of_tri,
        mesh_ids=_per_triangle_ids(mesh_of_face, mesh_names, face_of_tri),
        material_ids=_per_triangle_ids(mat_of_face, used_mat_names, face_of_tri),
        mesh_names=mesh_names,
        materials=materials,
        source=str(path),
        stats=stats,
        require_uvs=require_uvs,
        uv_missing=uv_missing,
    )
