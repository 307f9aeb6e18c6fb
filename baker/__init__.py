"""meshbake's baker: pure computation. Meshes and settings in, maps and a report out.

Imports are lazy so that `meshbake --help` and the service's API process never pay for numba.
"""
import hashlib
import os
import sys

__version__ = "0.1.0"


def _kernel_cache_dir(base: str, root: str = os.path.dirname(os.path.abspath(__file__))) -> str:
    """base/src-<hash of the package's sources under root>.

    numba checks a cached kernel against its own file only, but kernels inline helpers from other modules
    (every cast inlines raycast's intersector): after an upgrade that changed only raycast.py, occlusion.py's
    cached kernels would run the old intersector on the new records. One folder per version of the sources
    rules that out; each holds a few MB.
    """
    digest = hashlib.sha1(__version__.encode())
    for folder, subfolders, files in os.walk(root):
        subfolders[:] = sorted(d for d in subfolders if d != "__pycache__")
        for name in sorted(files):
            if name.endswith(".py"):
                path = os.path.join(folder, name)
                digest.update(os.path.relpath(path, root).encode() + b"\0")
                with open(path, "rb") as f:
                    digest.update(f.read())
    leaf = "src-" + digest.hexdigest()[:16]
    return base if os.path.basename(os.path.normpath(base)) == leaf else os.path.join(base, leaf)


# numba reads this at import, and our kernels' caches are made when their modules are imported: set it first.
# SOURCES names this version of the sources (the daemon's socket is keyed by it too).
os.environ["NUMBA_CACHE_DIR"] = _kernel_cache_dir(
    os.environ.get("NUMBA_CACHE_DIR") or os.path.join(os.path.expanduser("~"), ".cache", "meshbake", "numba"))
SOURCES = os.path.basename(os.environ["NUMBA_CACHE_DIR"])
if "numba" in sys.modules:  # imported before us (a test runner, a notebook): tell its config too
    sys.modules["numba"].config.CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]

# How long numba's OpenMP threads spin at the end of a parallel loop before they sleep. libgomp spins 300,000
# turns unless it sees more threads than cores; on a shared machine a neighbour's load makes that so without
# libgomp knowing, and the spinning threads then take the time of the one still working. Spot 2048² beside one
# busy process on 2 cores: 0.53 s a bake at the default, 0.36 at 1,000 turns (libgomp's own value for an
# overcommitted machine); 16 samples 2.25 against 1.44 s. Unloaded, the same within noise. libgomp reads it
# when it is loaded, at the first parallel kernel, which comes after this import. A value set by the user stays.
os.environ.setdefault("GOMP_SPINCOUNT", "1000")

_LAZY = {
    "bake": "baker.pipeline",
    "BakeResult": "baker.pipeline",
    "load_mesh": "baker.io",
    "Mesh": "baker.mesh",
    "BakeSettings": "baker.settings",
}

__all__ = ["__version__", *_LAZY]


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'baker' has no attribute {name!r}")
