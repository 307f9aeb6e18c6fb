"""Alembic migrations of the job store, for SQLite and PostgreSQL alike. `service.migrations.upgrade(engine)`
(what the service, the workers and `meshbake migrate` run) brings a database to the newest revision.

A new revision: `alembic -c service/migrations/alembic.ini revision --autogenerate -m "…"` with
MESHBAKE_DATABASE_URL pointing at a database at head, then review the file (it runs on both databases)."""
from __future__ import annotations

from pathlib import Path

from sqlalchemy import Engine, inspect, text

HERE = Path(__file__).resolve().parent
BASELINE = "0001"  # the schema as create_all made it before there were migrations
_PG_LOCK = 0x6D62616B  # "mbak": one migrating process at a time per database


def config(connection=None):
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(HERE))
    cfg.attributes["connection"] = connection
    return cfg


def upgrade(engine: Engine, revision: str = "head") -> None:
    """Migrate to `revision`, one process at a time (an advisory lock on PostgreSQL, the write lock on SQLite).
    A database made before migrations existed (tables, no alembic_version) is stamped at the baseline first."""
    import logging

    from alembic import command

    from ..db import WRITE

    logging.getLogger("alembic.runtime.plugins").setLevel(logging.WARNING)  # a line per plugin at every start

    with engine.execution_options(**WRITE).connect() as conn:
        if conn.dialect.name == "postgresql":
            conn.execute(text("SELECT pg_advisory_xact_lock(:k)"), {"k": _PG_LOCK})
        else:
            conn.execute(text("SELECT 1"))  # opens the transaction: BEGIN IMMEDIATE takes SQLite's write lock
        tables = set(inspect(conn).get_table_names())
        cfg = config(conn)
        if "jobs" in tables and "alembic_version" not in tables:
            command.stamp(cfg, BASELINE)
        command.upgrade(cfg, revision)
        conn.commit()


def current(engine: Engine) -> str | None:
    from alembic.runtime.migration import MigrationContext

    with engine.connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()
