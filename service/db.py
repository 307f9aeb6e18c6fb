"""Engines for the job store: SQLite (WAL, busy timeout, write transactions that take the lock up front) or PostgreSQL.

The same models run on both. On SQLite every write transaction begins with BEGIN IMMEDIATE, so that two processes
that read and then write never deadlock on a lock upgrade (which the busy timeout cannot resolve).
"""
from __future__ import annotations

from pathlib import Path

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import make_url

WRITE = {"meshbake_write": True}  # execution option that marks a write transaction


def make_engine(url: str, *, busy_timeout_ms: int = 30_000) -> Engine:
    parsed = make_url(url)
    if parsed.get_backend_name() == "sqlite":
        if parsed.database and parsed.database != ":memory:":
            Path(parsed.database).parent.mkdir(parents=True, exist_ok=True)
        # The API's thread pool (40 threads) may all read at once: let the pool grow rather than time out.
        engine = create_engine(url, connect_args={"timeout": busy_timeout_ms / 1000, "check_same_thread": False},
                               pool_size=8, max_overflow=48)

        @event.listens_for(engine, "connect")
        def _on_connect(dbapi_connection, _record):
            # Let SQLAlchemy, not the driver, decide where transactions begin.
            dbapi_connection.isolation_level = None
            cursor = dbapi_connection.cursor()
            cursor.execute(f"PRAGMA busy_timeout={int(busy_timeout_ms)}")
            _enter_wal(cursor, busy_timeout_ms / 1000)
            cursor.execute("PRAGMA synchronous=NORMAL")
            cursor.execute("PRAGMA foreign_keys=ON")
            cursor.close()

        @event.listens_for(engine, "begin")
        def _on_begin(conn):
            write = conn.get_execution_options().get("meshbake_write", False)
            conn.exec_driver_sql("BEGIN IMMEDIATE" if write else "BEGIN")

        return engine
    if parsed.drivername == "postgresql":
        # A bare postgresql:// means psycopg 3, the driver this project installs.
        parsed = parsed.set(drivername="postgresql+psycopg")
    return create_engine(parsed, pool_pre_ping=True)


def _enter_wal(cursor, timeout_s: float) -> None:
    """Switch a database to WAL. The switch needs the file to itself, and SQLite answers "database is locked" at once,
    without its busy handler, while another connection writes to it in rollback mode: as when several processes
    open a new database together. WAL persists in the file, so a retry often finds it switched already."""
    import sqlite3
    import time

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            cursor.execute("PRAGMA journal_mode=WAL")  # an in-memory database answers "memory", and stays so
            return
        except sqlite3.OperationalError as exc:
            if "locked" not in str(exc) or time.monotonic() > deadline:
                raise
        if cursor.execute("PRAGMA journal_mode").fetchone()[0].lower() == "wal":
            return
        time.sleep(0.02)


def is_postgres(engine: Engine) -> bool:
    return engine.dialect.name == "postgresql"
