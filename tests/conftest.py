"""Shared test fixtures: where the shared meshes and references live, and how service-dependent tests skip."""
import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
MESHES = SHARED / "meshes"
REFERENCE = SHARED / "reference"

# Kernels compiled by tests land in the repo's cache, not the user's.
os.environ.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".numba-cache"))
# A developer's running bake daemon must not serve the tests' CLI runs; the daemon's own test turns it on.
os.environ["MESHBAKE_DAEMON"] = "0"


def require_service(name: str, available: bool, why: str) -> None:
    """Skip a test whose service is missing, unless MESHBAKE_REQUIRE_SERVICES=1 makes that a failure."""
    if available:
        return
    message = f"{name} is not available: {why}"
    if os.environ.get("MESHBAKE_REQUIRE_SERVICES") == "1":
        pytest.fail(message + " (MESHBAKE_REQUIRE_SERVICES=1)")
    pytest.skip(message)


@pytest.fixture(scope="session")
def meshes() -> Path:
    assert MESHES.is_dir(), f"shared meshes not found at {MESHES}"
    return MESHES


@pytest.fixture(scope="session")
def reference() -> Path:
    assert REFERENCE.is_dir(), f"shared references not found at {REFERENCE}"
    return REFERENCE
