"""Fixtures for the dashboard's end-to-end tests: the built front end, a real meshbake server (a subprocess of
`meshbake serve` on a free port with a temp data dir), and Debian's Chromium driven by Playwright.

Chromium is never downloaded: Playwright drives /usr/bin/chromium (`apt-get install chromium`; .ci/run does it).
Without it, or without Playwright, the tests skip (they fail under MESHBAKE_REQUIRE_SERVICES=1).
"""
from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

from tests.api.server import Server
from tests.conftest import MESHES, ROOT, require_service

DASHBOARD = ROOT / "api" / "dashboard"
DIST = DASHBOARD / "dist"
ARTIFACTS = ROOT / "tests" / "artifacts" / "e2e"
SPOT = MESHES / "spot"
CHROMIUM = Path(os.environ.get("MESHBAKE_CHROMIUM", "/usr/bin/chromium"))
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    # WebGL without a GPU: ANGLE on SwiftShader (software), for the 3D view.
    "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
]
LAPTOP = {"width": 1440, "height": 900}
API_KEY = "e2e-key-7f3a"

# Small enough to keep the tests quick, roomy enough for Spot (high: 5,856 triangles, 330 KB).
LIMITS = {
    "MESHBAKE_MAX_UPLOAD_BYTES": str(3_000_000),
    "MESHBAKE_MAX_TRIANGLES": "30000",  # the bumpy sphere's high mesh has 20,480
    "MESHBAKE_MAX_MAP_SIZE": "2048",
}
# Every job's first attempt pauses this long at its first progress report (service/workers/worker.py), so the
# list shows it running and a test can cancel it; a cancel ends the pause at once.
STALL = "stall:8"


def _sources() -> list[Path]:
    files = [p for p in (DASHBOARD / "src").rglob("*") if p.is_file()]
    return files + [DASHBOARD / n for n in ("package.json", "package-lock.json", "build.mjs", "tsconfig.json")]


def dashboard_is_stale() -> bool:
    index = DIST / "index.html"
    if not index.is_file():
        return True
    built = index.stat().st_mtime
    return any(p.stat().st_mtime > built for p in _sources() if p.exists())


@pytest.fixture(scope="session")
def dashboard() -> Path:
    """api/dashboard/dist, built first when it is missing or older than its sources (as `make dashboard` does)."""
    if dashboard_is_stale():
        npm = shutil.which("npm")
        require_service("npm", npm is not None, "Node 20 and npm build the dashboard (api/dashboard)")
        lock = DASHBOARD / "package-lock.json"
        marker = DASHBOARD / "node_modules" / ".package-lock.json"
        if not marker.exists() or marker.stat().st_mtime < lock.stat().st_mtime:
            subprocess.run([npm, "ci", "--no-audit", "--no-fund"], cwd=DASHBOARD, check=True)
        subprocess.run([npm, "run", "build"], cwd=DASHBOARD, check=True)
    assert (DIST / "index.html").is_file()
    return DIST


@pytest.fixture(scope="session")
def browser():
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        require_service("chromium", False, "Python Playwright is not installed (pip install -e '.[dev]')")
    require_service("chromium", CHROMIUM.is_file(), f"{CHROMIUM} is missing (apt-get install chromium)")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def dash_server(tmp_path_factory, dashboard):
    s = Server(tmp_path_factory.mktemp("dash") / "data", env={**LIMITS, "MESHBAKE_TEST_HOOK": STALL})
    s.start()
    yield s
    s.stop()


@pytest.fixture(scope="module")
def auth_server(tmp_path_factory, dashboard):
    s = Server(tmp_path_factory.mktemp("dash-auth") / "data", env={**LIMITS, "MESHBAKE_API_KEYS": API_KEY})
    s.start()
    yield s
    s.stop()


class PageErrors(list):
    def check(self):
        assert not self, "the page logged errors:\n" + "\n".join(self)


@pytest.fixture
def page(browser, request):
    """A fresh laptop-sized tab. Uncaught exceptions fail the test; so do console errors other than failed
    requests (a 404 the page expects, such as a missing optional output, is the server's answer, not a bug)."""
    context = browser.new_context(viewport=LAPTOP, device_scale_factor=1)
    tab = context.new_page()
    errors = PageErrors()
    tab.on("pageerror", lambda e: errors.append(f"uncaught: {e}"))
    tab.on("console", lambda m: errors.append(f"console.error: {m.text}") if m.type == "error"
           and "Failed to load resource" not in m.text else None)
    tab.errors = errors
    yield tab
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    if request.node.rep_call.failed if hasattr(request.node, "rep_call") else False:
        tab.screenshot(path=str(ARTIFACTS / f"{request.node.name}-failed.png"), full_page=True)
    context.close()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    setattr(item, f"rep_{report.when}", report)


@pytest.fixture(scope="session")
def bumpy_sphere(tmp_path_factory) -> Path:
    """The shared tools' closed-form pair: a UV sphere (low) and a bumpy icosphere (high), whose normal map has
    strong detail along both tangent axes, so a wrong green channel shows."""
    import sys
    out = tmp_path_factory.mktemp("sphere")
    tool = ROOT.parent / "shared" / "tools" / "make_sphere_pair.py"
    subprocess.run([sys.executable, str(tool), str(out), "5"], check=True, capture_output=True)
    return out


def artifact(name: str) -> Path:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    return ARTIFACTS / name
