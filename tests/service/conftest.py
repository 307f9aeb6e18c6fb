"""Job stores on SQLite and PostgreSQL: the same tests run on both (PostgreSQL skips, or fails under
MESHBAKE_REQUIRE_SERVICES=1, when no server answers)."""
import secrets

import pytest

from tests.conftest import require_service

PG_URL = "postgresql+psycopg://postgres@127.0.0.1:5432/test"


def _postgres_available() -> tuple[bool, str]:
    try:
        import psycopg

        with psycopg.connect("host=127.0.0.1 port=5432 user=postgres dbname=test", connect_timeout=3):
            return True, ""
    except Exception as exc:  # not installed, not running, no such database
        return False, f"{type(exc).__name__}: {exc}"


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def db_url(request, tmp_path):
    """A fresh, empty database URL for each test."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'jobs.db'}"
        return
    ok, why = _postgres_available()
    require_service("PostgreSQL", ok, why)
    import psycopg

    schema = "mb_" + secrets.token_hex(6)
    with psycopg.connect("host=127.0.0.1 port=5432 user=postgres dbname=test", autocommit=True) as conn:
        conn.execute(f"CREATE SCHEMA {schema}")
    try:
        yield f"{PG_URL}?options=-csearch_path%3D{schema}"
    finally:
        with psycopg.connect("host=127.0.0.1 port=5432 user=postgres dbname=test", autocommit=True) as conn:
            conn.execute(f"DROP SCHEMA {schema} CASCADE")


@pytest.fixture
def store(db_url):
    from service.db import make_engine
    from service.jobs.store import JobStore

    engine = make_engine(db_url)
    s = JobStore(engine, retention_seconds=3600)
    s.create_schema()
    yield s
    engine.dispose()


@pytest.fixture(scope="session")
def spot_low(meshes) -> tuple[str, bytes]:
    return "spot_low.obj", (meshes / "spot" / "spot_low.obj").read_bytes()


@pytest.fixture(scope="session")
def spot_high(meshes) -> tuple[str, bytes]:
    return "spot_high.obj", (meshes / "spot" / "spot_high.obj").read_bytes()
