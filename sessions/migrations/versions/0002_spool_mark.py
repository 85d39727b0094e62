"""The spool's high-water mark per session; chunk keys as 64-bit sample indices.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-21

``sessions.spool_mark``: the id of the last spool record (``sessions.spool``)
the store holds for the session, written in the same transaction as the
records, so the recorder's spool is applied exactly once. ``session_chunks.seq``
becomes the session-wide index of the chunk's first sample, which passes 2^31
after 25 days at 1 kHz: BIGINT on PostgreSQL (SQLite's INTEGER is 64-bit already).
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    bind = op.get_bind()
    if "spool_mark" not in {c["name"] for c in sa.inspect(bind).get_columns("sessions")}:
        op.add_column("sessions", sa.Column("spool_mark", sa.BigInteger, nullable=True))
    if bind.dialect.name == "postgresql":
        op.alter_column("session_chunks", "seq", type_=sa.BigInteger, existing_nullable=False)


def downgrade() -> None:
    with op.batch_alter_table("sessions") as b:
        b.drop_column("spool_mark")
    if op.get_bind().dialect.name == "postgresql":
        op.alter_column("session_chunks", "seq", type_=sa.Integer, existing_nullable=False)
