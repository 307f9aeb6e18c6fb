"""meshbake's baker: pure computation. Meshes and settings in, maps and a report out.

Imports are lazy so that `meshbake --help` and the service's API process never pay for numba.
"""
import os

# numba reads this at import; set it before anything imports numba.
os.environ.setdefault(
    "NUMBA_CACHE_DIR", os.path.join(os.path.expanduser("~"), ".cache", "meshbake", "numba")
)

__version__ = "0.1.0"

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
