"""Distributed mode as local processes: the commands docker/compose.yaml runs (`meshbake serve`, `meshbake worker`),
against the PostgreSQL and Redis on this machine and an S3-compatible server on loopback (moto's ThreadedMotoServer).

Each test gets a fresh PostgreSQL schema, a fresh Redis key namespace and a fresh bucket, so runs never collide.
Tests skip when PostgreSQL or Redis is missing (and fail under MESHBAKE_REQUIRE_SERVICES=1).
"""
from __future__ import annotations

import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
import yaml

from tests.api.server import WARM_TIMEOUT, free_port
from tests.conftest import ROOT, require_service

PG_DSN = "host=127.0.0.1 port=5432 user=postgres dbname=test"
PG_URL = "postgresql://postgres@127.0.0.1:5432/test"
REDIS_URL = "redis://127.0.0.1:6379/0"
COMPOSE = ROOT / "docker" / "compose.yaml"


def _postgres() -> tuple[bool, str]:
    try:
        import psycopg

        with psycopg.connect(PG_DSN, connect_timeout=3):
            return True, ""
    except Exception as exc:
        return False, f"{type(exc).__name__}: {exc}"


def _redis(url: str = REDIS_URL) -> tuple[bool, str]:
    try:
        import redis

        redis.Redis.from_url(url, socket_connect_timeout=3).ping()
        return True, ""
    except Exception as exc:
        return False, f"{type(exc).__name__}: {exc}"


@pytest.fixture
def pg_url():
    ok, why = _postgres()
    require_service("PostgreSQL", ok, why)
    import psycopg

    schema = "mbd_" + secrets.token_hex(6)
    with psycopg.connect(PG_DSN, autocommit=True) as conn:
        conn.execute(f"CREATE SCHEMA {schema}")
    try:
        yield f"{PG_URL}?options=-csearch_path%3D{schema}"
    finally:
        with psycopg.connect(PG_DSN, autocommit=True) as conn:
            conn.execute(f"DROP SCHEMA {schema} CASCADE")


@pytest.fixture
def redis_ns():
    """A fresh key namespace on the machine's Redis; its keys are removed afterwards."""
    ok, why = _redis()
    require_service("Redis", ok, why)
    import redis

    ns = "mbt-" + secrets.token_hex(6)
    yield ns
    client = redis.Redis.from_url(REDIS_URL)
    keys = list(client.scan_iter(match=f"{ns}:*", count=1000))
    if keys:
        client.delete(*keys)


class RedisServer:
    """A redis-server of the test's own, on a free port: it can be restarted without touching the machine's."""

    def __init__(self, folder: Path):
        self.folder, self.port = folder, free_port()
        folder.mkdir(parents=True, exist_ok=True)

    @property
    def url(self) -> str:
        return f"redis://127.0.0.1:{self.port}/0"

    def start(self) -> "RedisServer":
        subprocess.run(["redis-server", "--daemonize", "yes", "--bind", "127.0.0.1", "--port", str(self.port),
                        "--save", "", "--appendonly", "no", "--dir", str(self.folder),
                        "--pidfile", str(self.folder / "redis.pid"), "--logfile", str(self.folder / "redis.log")],
                       check=True)
        deadline = time.monotonic() + 20
        while not _redis(self.url)[0]:
            assert time.monotonic() < deadline, "redis-server did not start"
            time.sleep(0.05)
        return self

    def stop(self) -> None:
        import redis

        try:
            redis.Redis.from_url(self.url, socket_connect_timeout=2).shutdown(nosave=True)
        except redis.ConnectionError:
            pass  # it closes the connection as it goes
        deadline = time.monotonic() + 20
        while _redis(self.url)[0]:
            assert time.monotonic() < deadline, "redis-server did not stop"
            time.sleep(0.05)


@pytest.fixture
def own_redis(tmp_path):
    if shutil.which("redis-server") is None:
        require_service("redis-server", False, "not installed")
    server = RedisServer(tmp_path / "redis").start()
    yield server
    server.stop()


@pytest.fixture(scope="session")
def s3_server():
    """moto's S3-compatible server on loopback, in this process (the services reach it over HTTP)."""
    from moto.server import ThreadedMotoServer

    port = free_port()
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
    server.start()
    yield f"http://127.0.0.1:{port}"
    server.stop()


S3_ENV = {"AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing", "AWS_DEFAULT_REGION": "us-east-1"}


@pytest.fixture
def bucket(s3_server, monkeypatch):
    import boto3

    for k, v in S3_ENV.items():
        monkeypatch.setenv(k, v)
    name = "mbt-" + secrets.token_hex(6)
    boto3.client("s3", endpoint_url=s3_server).create_bucket(Bucket=name)
    return name


def s3_client(endpoint: str):
    import boto3

    return boto3.client("s3", endpoint_url=endpoint, aws_access_key_id="testing", aws_secret_access_key="testing",
                        region_name="us-east-1")


# ---------------------------------------------------------------------- the compose services as processes
def compose_service(name: str) -> dict:
    return yaml.safe_load(COMPOSE.read_text())["services"][name]


def local_command(name: str, port: int | None = None) -> list[str]:
    """The compose service's command, run from this checkout: `meshbake` is `python -m api.cli`, and it listens
    on loopback at a free port instead of 0.0.0.0:8000."""
    argv = list(compose_service(name)["command"])
    assert argv[0] == "meshbake"
    argv = [sys.executable, "-m", "api.cli", *argv[1:]]
    if "--host" in argv:
        argv[argv.index("--host") + 1] = "127.0.0.1"
    if "--port" in argv:
        argv[argv.index("--port") + 1] = str(port)
    return argv


class Proc:
    def __init__(self, name: str, argv: list[str], env: dict, log: Path, port: int | None = None):
        self.name, self.argv, self.env, self.log_path, self.port = name, argv, env, log, port
        self.proc: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self) -> "Proc":
        self._log = open(self.log_path, "ab")
        self.proc = subprocess.Popen(self.argv, cwd=ROOT, env=self.env, stdout=self._log, stderr=subprocess.STDOUT)
        return self

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def kill(self, sig=signal.SIGKILL) -> None:
        os.kill(self.proc.pid, sig)
        self.proc.wait(60)

    def stop(self) -> None:
        if self.alive():
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        if getattr(self, "_log", None):
            self._log.close()

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def client(self, **kw) -> httpx.Client:
        return httpx.Client(base_url=self.url, timeout=60, **kw)

    def wait_for(self, path: str, timeout: float, check=lambda r: r.status_code == 200) -> httpx.Response:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if not self.alive():
                raise RuntimeError(f"{self.name} exited with {self.proc.returncode}:\n{self.log()[-4000:]}")
            try:
                r = httpx.get(self.url + path, timeout=5)
                if check(r):
                    return r
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        raise TimeoutError(f"{self.name}: {path} not as expected after {timeout} s:\n{self.log()[-4000:]}")


class Stack:
    """API and worker processes with the compose file's environment, pointed at this test's services."""

    def __init__(self, tmp: Path, *, database_url: str, queue_url: str, namespace: str, storage: str,
                 s3_endpoint: str | None = None, extra: dict | None = None):
        self.tmp = tmp
        compose_env = compose_service("api")["environment"]
        values = {
            "MESHBAKE_DATABASE_URL": database_url,
            "MESHBAKE_QUEUE": queue_url,
            "MESHBAKE_STORAGE": storage,
            "MESHBAKE_S3_ENDPOINT_URL": s3_endpoint or "",
            **S3_ENV,
            "MESHBAKE_API_KEYS": "",
            "MESHBAKE_WEBHOOK_SECRET": "",
        }
        missing = set(compose_env) - set(values)
        assert not missing, f"compose.yaml sets {missing}: tell the local stack what they are here"
        self.env = {k: v for k, v in os.environ.items() if not k.startswith("MESHBAKE_")}
        self.env.update(values)
        self.env.update({
            "PYTHONUNBUFFERED": "1",
            "MESHBAKE_QUEUE_NAMESPACE": namespace,
            # Fast failover and retries, so the tests do not sit out production's timings.
            "MESHBAKE_LEASE_SECONDS": "3",
            "MESHBAKE_RECONCILE_INTERVAL": "0.5",
            "MESHBAKE_RETRY_BACKOFF": "0.2",
            **(extra or {}),
        })
        self.procs: list[Proc] = []
        self.namespace, self.queue_url, self.database_url = namespace, queue_url, database_url
        self.storage, self.s3_endpoint = storage, s3_endpoint

    def _proc(self, name: str, service: str, env: dict | None, port: int | None = None) -> Proc:
        data = self.tmp / name
        data.mkdir(parents=True, exist_ok=True)
        p = Proc(name, local_command(service, port), {**self.env, "MESHBAKE_DATA": str(data), **(env or {})},
                 self.tmp / f"{name}.log", port)
        self.procs.append(p)
        return p.start()

    def api(self, name: str = "api", env: dict | None = None) -> Proc:
        p = self._proc(name, "api", env, free_port())
        p.wait_for("/readyz", 120)
        return p

    def worker(self, name: str, env: dict | None = None) -> Proc:
        return self._proc(name, "worker", {"MESHBAKE_THREADS": "1", **(env or {})})

    def wait_warm(self, api: Proc, n: int, timeout: float = WARM_TIMEOUT) -> None:
        api.wait_for("/readyz", timeout, lambda r: r.status_code == 200 and r.json()["workers"]["warm"] >= n)

    def store(self):
        from service.db import make_engine
        from service.jobs.store import JobStore

        return JobStore(make_engine(self.database_url))

    def queue(self):
        from service.config import ServiceConfig
        from service.queue.broker import DramatiqQueue

        return DramatiqQueue(ServiceConfig(queue=self.queue_url, queue_namespace=self.namespace))

    def stop(self) -> None:
        for p in reversed(self.procs):
            p.stop()


@pytest.fixture
def make_stack(tmp_path):
    """Request it after the services the stack uses, so that its processes stop before those go away."""
    stacks = []

    def make(**kw) -> Stack:
        s = Stack(tmp_path, **kw)
        stacks.append(s)
        return s

    yield make
    for s in stacks:
        s.stop()


@pytest.fixture(scope="session")
def spot_low() -> tuple[str, bytes]:
    return "spot_low.obj", (ROOT.parent / "shared" / "meshes" / "spot" / "spot_low.obj").read_bytes()


@pytest.fixture(scope="session")
def spot_high() -> tuple[str, bytes]:
    return "spot_high.obj", (ROOT.parent / "shared" / "meshes" / "spot" / "spot_high.obj").read_bytes()
