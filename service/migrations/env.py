"""Alembic's environment: runs on the connection that service.migrations.upgrade hands it, or, from the
alembic command line, on MESHBAKE_DATABASE_URL."""
from __future__ import annotations

from alembic import context

from service.jobs.models import Base

target_metadata = Base.metadata


def run(connection) -> None:
    context.configure(connection=connection, target_metadata=target_metadata, compare_type=True,
                      render_as_batch=connection.dialect.name == "sqlite")  # SQLite alters tables by copying
    with context.begin_transaction():
        context.run_migrations()


connection = context.config.attributes.get("connection")
if connection is not None:
    run(connection)
else:  # the alembic command line
    from service.config import ServiceConfig
    from service.db import make_engine

    engine = make_engine(ServiceConfig().resolved_database_url)
    with engine.connect() as conn:
        run(conn)
        conn.commit()
