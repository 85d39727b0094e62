"""The session store's tables as they were before Alembic (adopts an older database).

Revision ID: 0001
Revises:
Create Date: 2026-12-21

A frozen copy of the schema (not an import of ``sessions.tables``, which moves
on with later revisions). Idempotent: tables that exist are kept and only
their missing nullable columns are added, which is what the store did at
every start before Alembic; so a database made by any earlier armlab,
without an ``alembic_version`` table, is brought to this revision and stamped.
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None


def tables() -> sa.MetaData:
    md = sa.MetaData()
    sa.Table(
        "sessions", md,
        sa.Column("id", sa.String(32), primary_key=True),
        sa.Column("kind", sa.String(16), nullable=False, index=True),
        sa.Column("rig", sa.String(200), index=True),
        sa.Column("rig_kind", sa.String(32)),
        sa.Column("rig_digest", sa.String(64)),
        sa.Column("rig_toml", sa.Text),
        sa.Column("driver", sa.String(100)),
        sa.Column("driver_options", sa.JSON),
        sa.Column("controller", sa.String(100)),
        sa.Column("gains", sa.JSON),
        sa.Column("user", sa.String(200)),
        sa.Column("software_version", sa.String(100)),
        sa.Column("started_at", sa.DateTime, nullable=False, index=True),
        sa.Column("ended_at", sa.DateTime),
        sa.Column("end_reason", sa.String(200)),
        sa.Column("channels", sa.JSON),
        sa.Column("rate_hz", sa.Float),
        sa.Column("n_samples", sa.BigInteger, nullable=False, default=0),
        sa.Column("t_first", sa.Float),
        sa.Column("t_last", sa.Float),
        sa.Column("nonfinite", sa.JSON),
        sa.Column("meta", sa.JSON),
    )
    sa.Table(
        "session_chunks", md,
        sa.Column("session_id", sa.String(32), sa.ForeignKey("sessions.id", ondelete="CASCADE"), primary_key=True),
        sa.Column("seq", sa.Integer, primary_key=True, autoincrement=False),
        sa.Column("t0", sa.Float, nullable=False),
        sa.Column("t1", sa.Float, nullable=False),
        sa.Column("n", sa.Integer, nullable=False),
        sa.Column("ncols", sa.Integer, nullable=False),
        sa.Column("codec", sa.String(16), nullable=False),
        sa.Column("crc32", sa.BigInteger, nullable=False),
        sa.Column("data", sa.LargeBinary, nullable=False),
        sa.Index("ix_session_chunks_t0", "session_id", "t0"),
    )
    for name, cols in (
        ("session_gaps", [sa.Column("t_from", sa.Float), sa.Column("t_to", sa.Float),
                          sa.Column("cycle_from", sa.BigInteger), sa.Column("cycle_to", sa.BigInteger),
                          sa.Column("samples_lost", sa.BigInteger, nullable=False),
                          sa.Column("reason", sa.String(200), nullable=False)]),
        ("session_events", [sa.Column("t", sa.Float), sa.Column("kind", sa.String(100), nullable=False),
                            sa.Column("payload", sa.JSON)]),
        ("session_analyses", [sa.Column("created_at", sa.DateTime, nullable=False), sa.Column("result", sa.JSON)]),
    ):
        sa.Table(name, md,
                 sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
                 sa.Column("session_id", sa.String(32), sa.ForeignKey("sessions.id", ondelete="CASCADE"),
                           index=True, nullable=False),
                 *cols)
    return md


def upgrade() -> None:
    bind = op.get_bind()
    md = tables()
    md.create_all(bind, checkfirst=True)
    insp = sa.inspect(bind)
    for table in md.sorted_tables:
        have = {c["name"] for c in insp.get_columns(table.name)}
        for col in table.columns:
            if col.name not in have and col.nullable:
                op.add_column(table.name, sa.Column(col.name, col.type, nullable=True))


def downgrade() -> None:
    tables().drop_all(op.get_bind(), checkfirst=True)
