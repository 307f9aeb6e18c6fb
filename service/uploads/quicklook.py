"""A full read of one uploaded mesh by the bake's own loader (baker.io.load_mesh), at submission time, in a child
process (`python -m service.uploads.quicklook`).

FBX and USD can only be told apart from junk by their libraries, and the part names that bake groups match
(match: name) only exist once a file is read; so these are read as the bake will read them, with the same
messages. In a child because the read holds the whole mesh (up to the triangle limit, which the child lowers the
loaders' own guard to, so an instancing bomb stops there) and that memory leaves with it, and because a crash of a
C++ reader ends the child, not the API. ufbx keeps running in its own grandchild (baker.io.fbx).

Before a USD stage is composed, every layer it names (sublayers, references, payloads, value clips, in every layer
it reaches inside the upload) is checked from its text, as glTF URIs are: a path that leaves the upload's folder is
refused, so nothing outside it is ever opened. (The loader refuses such layers too, but only once composed.)
"""
from __future__ import annotations

import importlib
import json
import logging
import os
import signal
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

from baker.errors import MeshError

from ..errors import LimitExceeded

USD_EXTENSIONS = (".usd", ".usda", ".usdc", ".usdz")
SCENE_EXTENSIONS = (".fbx", *USD_EXTENSIONS)  # read only through their loaders
TIMEOUT_S = 300
DEFAULT_MAX_TRIANGLES = 50_000_000  # as MESHBAKE_MAX_TRIANGLES, for callers without a config
MAX_LAYERS = 1000  # layers one USD upload may name
MAX_PARTS = 100_000  # distinct part names reported for matching
_SLOTS = threading.BoundedSemaphore(2)  # children at once: each may hold a mesh up to the triangle limit
_ROOT = Path(__file__).resolve().parents[2]
log = logging.getLogger("meshbake.uploads")


def read(role: str, path: Path, *, max_triangles: int, uv_set=None, require_uvs: bool = False,
         parts: bool = False, shown_root: Path | None = None) -> dict:
    """Read path in a child. Returns {format, triangles, has_uvs, uv_missing, warnings, parts?}, or raises
    MeshError (field=role) with the loader's message, or LimitExceeded for the triangle limit.
    Messages name files relative to shown_root (default: the file's folder), never the server's folders."""
    args = {"path": str(path), "role": role, "uv_set": uv_set, "require_uvs": require_uvs, "parts": parts,
            "max_triangles": max_triangles}
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in [str(_ROOT), os.environ.get("PYTHONPATH", "")] if p))
    kind = "FBX" if path.suffix.lower() == ".fbx" else "USD" if path.suffix.lower() in USD_EXTENSIONS else "mesh"
    with _SLOTS, tempfile.TemporaryDirectory(prefix="meshbake-look-") as tmp:
        out, err = Path(tmp) / "look.json", Path(tmp) / "stderr.txt"
        with open(err, "wb") as stderr:
            proc = subprocess.Popen([sys.executable, "-m", "service.uploads.quicklook", json.dumps(args), str(out)],
                                    env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=stderr,
                                    start_new_session=True)  # its own group, with ufbx's grandchild
            try:
                proc.wait(TIMEOUT_S)
            except subprocess.TimeoutExpired:
                _kill_group(proc)
                raise MeshError(f"{role}: {path.name}: reading the {kind} file took more than {TIMEOUT_S} s",
                                field=role) from None
        if proc.returncode != 0 or not out.is_file():
            why = f"signal {-proc.returncode}" if proc.returncode < 0 else f"exit code {proc.returncode}"
            log.warning("reading %s ended with %s: %s", path, why, err.read_bytes()[-2000:].decode(errors="replace"))
            raise MeshError(f"{role}: {path.name}: the {kind} reader failed on this file ({why}); the file is "
                            "malformed or uses something meshbake does not read", field=role)
        result = json.loads(out.read_text())
    if "error" in result:
        detail = _shown(result["error"], path, shown_root or path.parent)
        if result.get("over_limit"):
            raise LimitExceeded(f"{role}: {path.name} has more than {max_triangles:,} triangles, over the limit of "
                                f"{max_triangles:,} (MESHBAKE_MAX_TRIANGLES)", limit="MESHBAKE_MAX_TRIANGLES",
                                value=max_triangles, field=role)
        raise MeshError(detail, field=role)
    result["warnings"] = [_shown(w, path, shown_root or path.parent) for w in result["warnings"]]
    return result


def _kill_group(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)  # the group is still led by the child: it has not been waited for
    except (ProcessLookupError, PermissionError):
        pass
    proc.wait()


def _shown(text: str, path: Path, root: Path) -> str:
    for folder in {str(root.resolve()), str(root)}:
        text = text.replace(folder + os.sep, "").replace(folder, "")
    return text


# ------------------------------------------------------------------------------------------------ the child
def _escapes(path: Path, warnings: list[str]) -> str | None:
    """Why a USD file's layers are not read (one names a path outside the upload's folder), or None; a layer named
    inside the folder but not uploaded is a warning (USD composes the stage without it). Only the layers inside the
    folder are opened, one at a time, never composed."""
    from pxr import Sdf, Tf, UsdUtils

    from .inspect import escape

    seen: set[str] = set()
    todo = [str(path.resolve())]
    while todo:
        ident = todo.pop()
        if ident in seen:
            continue
        seen.add(ident)
        if len(seen) > MAX_LAYERS:
            return f"{path.name}: the stage names more than {MAX_LAYERS} layers"
        try:
            layer = Sdf.Layer.FindOrOpen(ident)
            found = UsdUtils.ExtractExternalReferences(ident) if layer is not None else ([], [], [])
        except Tf.ErrorException:
            continue  # unreadable: the loader says what is wrong with it
        if layer is None:
            continue
        sublayers, references, payloads = found
        # references also lists asset-valued attributes (textures, never read): only paths USD opens as layers
        named = set(layer.GetCompositionAssetDependencies()) | set(sublayers) | set(payloads) | {
            r for r in references if Sdf.FileFormat.FindByExtension(Path(r.split("[", 1)[0]).suffix.lstrip("."))}
        real = layer.realPath or ident
        folder = Path(real[: real.index("[")] if "[" in real and real.endswith("]") else real).parent
        for ref in sorted(r for r in named if r):  # an empty path is a reference inside the same layer
            why = escape(folder, ref)
            if why is not None:
                return (f"{path.name}: the stage names the layer {ref[:120]!r}, which is not read: {why}; send the "
                        "stage and its layers as one .usdz (or a .zip) with paths inside it")
            target = layer.ComputeAbsolutePath(ref)
            if "[" not in target and not Path(target).is_file():  # (inside a .usdz, FindOrOpen answers)
                warnings.append(f"{path.name}: the layer {ref[:120]!r} was not uploaded; the stage is baked without "
                                "it (send the stage and its layers as one .usdz)")
                continue
            todo.append(target)
    return None


def _lower_guards(limit: int) -> None:
    """The FBX and USD loaders stop once a scene's instances pass MAX_TRIANGLES: stop at the service's limit."""
    for name in ("baker.io.usd", "baker.io.fbx"):
        module = importlib.import_module(name)
        if isinstance(getattr(module, "MAX_TRIANGLES", None), int):
            module.MAX_TRIANGLES = min(module.MAX_TRIANGLES, limit)


def _look(args: dict) -> dict:
    import numpy as np

    from baker.io import load_mesh

    from .groups import missing_uvs

    path, limit = Path(args["path"]), int(args["max_triangles"])
    layer_warnings: list[str] = []
    if path.suffix.lower() in USD_EXTENSIONS:
        try:
            why = _escapes(path, layer_warnings)
        except ImportError:
            why = None  # no usd-core: load_mesh names the extra
        if why is not None:
            return {"error": f"{args['role']}: {why}"}
    _lower_guards(limit)
    try:
        mesh = load_mesh(path, role=args["role"], require_uvs=args["require_uvs"], uv_set=args["uv_set"])
    except MeshError as exc:
        return {"error": exc.detail, "over_limit": f"more than {limit:,} triangles" in exc.detail}
    stats = mesh.stats
    dropped = int(stats.get("degenerate_dropped", 0)) + int(stats.get("duplicates_dropped", 0))
    missing = missing_uvs(mesh)
    result = {"format": path.suffix.lower().lstrip("."), "triangles": mesh.triangle_count + dropped,
              "has_uvs": mesh.corner_uvs is not None, "uv_missing": int(missing.sum()),
              "warnings": [f"{args['role']}: {w}" for w in [*layer_warnings, *stats.get("warnings", [])]][:20]}
    if args["parts"]:
        counts = np.bincount(mesh.mesh_ids, minlength=len(mesh.mesh_names))
        unmapped = np.bincount(mesh.mesh_ids[missing], minlength=len(mesh.mesh_names))
        by_name: dict[str, list[int]] = {}
        for i, name in enumerate(mesh.mesh_names):
            if counts[i]:
                tally = by_name.setdefault(str(name), [0, 0])
                tally[0] += int(counts[i])
                tally[1] += int(unmapped[i])
        if len(by_name) > MAX_PARTS:
            return {"error": f"{args['role']}: {path.name} holds more than {MAX_PARTS:,} differently named parts "
                             "to match by name"}
        result["parts"] = [{"name": n, "triangles": t, "uv_missing": m} for n, (t, m) in by_name.items()]
    return result


if __name__ == "__main__":  # python -m service.uploads.quicklook ARGS_JSON OUT_JSON
    found = _look(json.loads(sys.argv[1]))
    tmp = sys.argv[2] + ".tmp"
    Path(tmp).write_text(json.dumps(found))
    os.replace(tmp, sys.argv[2])  # whole or absent: a child killed while writing leaves no half answer
