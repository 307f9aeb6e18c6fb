"""The image's HEALTHCHECK command, `python -m api.healthcheck [api|worker]` (standard library only)."""
import os
import subprocess
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

from api import healthcheck
from tests.api.server import free_port
from tests.conftest import ROOT


def test_worker_health_is_a_fresh_file(tmp_path, monkeypatch):
    monkeypatch.setenv("MESHBAKE_DATA", str(tmp_path))
    assert "missing" in healthcheck.check("worker")
    path = tmp_path / "worker-health"
    path.write_text("{}")
    assert healthcheck.check("worker") is None
    old = time.time() - 10 * healthcheck.STALE
    os.utime(path, (old, old))
    assert "old" in healthcheck.check("worker")


def test_api_health_asks_healthz(monkeypatch):
    class Handler(BaseHTTPRequestHandler):
        def do_GET(self):
            self.send_response(200 if self.path == "/healthz" else 404)
            self.end_headers()

        def log_message(self, *args):
            pass

    server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        monkeypatch.setenv("MESHBAKE_PORT", str(server.server_address[1]))
        assert healthcheck.check("api") is None
        env = {**os.environ, "MESHBAKE_PORT": str(server.server_address[1])}
        assert subprocess.run([sys.executable, "-m", "api.healthcheck", "api"], cwd=ROOT, env=env).returncode == 0
    finally:
        server.shutdown()
    monkeypatch.setenv("MESHBAKE_PORT", str(free_port()))
    assert "/healthz" in healthcheck.check("api")
    env = {**os.environ, "MESHBAKE_PORT": os.environ["MESHBAKE_PORT"]}
    r = subprocess.run([sys.executable, "-m", "api.healthcheck", "api"], cwd=ROOT, env=env, capture_output=True)
    assert r.returncode == 1 and b"unhealthy" in r.stderr
