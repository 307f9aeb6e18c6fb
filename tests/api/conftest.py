"""Fixtures for the API tests: the Spot meshes as uploads, and real servers with different configurations."""
import io
import zipfile

import pytest

from tests.conftest import MESHES

from .server import Server

SPOT = MESHES / "spot"
WEBHOOK_SECRET = "whsec_MfKQ9r8GKYqrTwjUPD8ILPZIo2LaLaSw"

# Limits small enough to test with Spot (high: 5,856 triangles, 330 KB) but roomy enough to bake it.
LIMITS = {
    "MESHBAKE_MAX_UPLOAD_BYTES": str(3_000_000),
    "MESHBAKE_MAX_TRIANGLES": "8000",
    "MESHBAKE_MAX_MAP_SIZE": "2048",
    "MESHBAKE_MAX_SAMPLES": "16",
    "MESHBAKE_MAX_AO_RAYS": "256",
}


@pytest.fixture(scope="session")
def spot_low() -> tuple[str, bytes]:
    return "spot_low.obj", (SPOT / "spot_low.obj").read_bytes()


@pytest.fixture(scope="session")
def spot_high_zip() -> tuple[str, bytes]:
    """spot_high.obj with its MTL and texture, as a client would send an OBJ with its files."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for name in ("spot_high.obj", "spot_high.mtl", "spot_texture.png"):
            zf.write(SPOT / name, f"spot/{name}")
    return "spot_high.zip", buf.getvalue()


@pytest.fixture(scope="session")
def spot_high() -> tuple[str, bytes]:
    return "spot_high.obj", (SPOT / "spot_high.obj").read_bytes()


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """A plain server: no auth, one worker, small limits, signed webhooks with fast retries."""
    s = Server(tmp_path_factory.mktemp("plain") / "data",
               env={**LIMITS, "MESHBAKE_WEBHOOK_SECRET": WEBHOOK_SECRET, "MESHBAKE_WEBHOOK_BACKOFF": "0.2"})
    s.start()
    yield s
    s.stop()


@pytest.fixture
def client(server):
    with server.client() as c:
        yield c
