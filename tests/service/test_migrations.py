"""The job store's Alembic migrations on SQLite and PostgreSQL: a new database at head matches the models exactly,
a database made before migrations (create_all, no alembic_version) is adopted at the baseline, and running them
again changes nothing."""
from sqlalchemy import inspect

from service.db import make_engine
from service.jobs.models import Base
from service.migrations import BASELINE, current, upgrade


def differences(engine) -> list:
    from alembic.autogenerate import compare_metadata
    from alembic.migration import MigrationContext

    with engine.connect() as conn:
        return compare_metadata(MigrationContext.configure(conn, opts={"compare_type": True}), Base.metadata)


def heads() -> set[str]:
    from alembic.script import ScriptDirectory

    from service.migrations import config

    return set(ScriptDirectory.from_config(config()).get_heads())


def test_a_new_database_at_head_matches_the_models(db_url):
    engine = make_engine(db_url)
    try:
        upgrade(engine)
        assert current(engine) in heads() and len(heads()) == 1
        assert differences(engine) == []
        upgrade(engine)  # again: nothing to do
        assert differences(engine) == []
    finally:
        engine.dispose()


def test_a_database_from_before_migrations_is_adopted(db_url):
    engine = make_engine(db_url)
    try:
        Base.metadata.create_all(engine)  # what create_schema did before Alembic
        assert "alembic_version" not in inspect(engine).get_table_names()
        upgrade(engine)
        assert current(engine) in heads()
        assert differences(engine) == []
        assert BASELINE == "0001"
    finally:
        engine.dispose()


def test_the_store_migrates_itself(store):
    assert current(store.engine) in heads()


def test_processes_starting_together_migrate_once(db_url):
    """API replicas and workers all migrate at start: the lock lets one run them while the others wait."""
    import threading

    engines = [make_engine(db_url) for _ in range(3)]
    errors = []

    def go(engine):
        try:
            upgrade(engine)
        except Exception as exc:  # noqa: BLE001 - asserted on below
            errors.append(exc)

    threads = [threading.Thread(target=go, args=(e,)) for e in engines]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    try:
        assert errors == []
        assert current(engines[0]) in heads() and differences(engines[0]) == []
    finally:
        for e in engines:
            e.dispose()


def test_a_new_sqlite_file_held_by_another_process_is_waited_for(tmp_path):
    """Switching a new file to WAL needs it alone, and SQLite refuses at once, busy timeout or not, while another
    connection holds it: the engine waits for the holder instead of failing its first connection."""
    import sqlite3
    import threading

    from sqlalchemy import text

    path = tmp_path / "jobs.db"
    holder = sqlite3.connect(path, isolation_level=None, check_same_thread=False)
    holder.execute("BEGIN IMMEDIATE")  # a writer in rollback mode: the case SQLite refuses at once
    holder.execute("CREATE TABLE t (x)")
    release = threading.Timer(0.5, holder.commit)
    release.start()
    engine = make_engine(f"sqlite:///{path}")
    try:
        with engine.connect() as conn:
            assert conn.execute(text("PRAGMA journal_mode")).scalar() == "wal"
            assert conn.execute(text("SELECT count(*) FROM t")).scalar() == 0
    finally:
        engine.dispose()
        release.join()
        holder.close()
