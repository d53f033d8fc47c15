"""Submissions may wait for a dataset's first released mask (status 'waiting').

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-23 18:50:00
"""

from __future__ import annotations

from alembic import op

revision = '0003'
down_revision = '0002'
branch_labels = None
depends_on = None

OLD = "status IN ('received', 'scoring', 'scored', 'failed')"
NEW = "status IN ('received', 'waiting', 'scoring', 'scored', 'failed')"


def _check(sql: str) -> None:
    with op.batch_alter_table('submissions', schema=None) as batch_op:
        batch_op.drop_constraint(op.f('ck_submissions_status'), type_='check')
        batch_op.create_check_constraint('status', sql)


def upgrade() -> None:
    _check(NEW)


def downgrade() -> None:
    # A waiting submission becomes 'received' again: it is scored when a mask is released.
    op.execute("UPDATE submissions SET status = 'received' WHERE status = 'waiting'")
    _check(OLD)
