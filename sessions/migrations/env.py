"""Alembic's environment: migrations run on the connection :func:`sessions.migrations.upgrade` passes."""

from __future__ import annotations

from alembic import context

from sessions.tables import metadata

connection = context.config.attributes.get("connection")
if connection is None:
    raise RuntimeError("run the session store's migrations through sessions.migrations.upgrade(engine)")
context.configure(connection=connection, target_metadata=metadata,
                  render_as_batch=connection.dialect.name == "sqlite")
with context.begin_transaction():
    context.run_migrations()
