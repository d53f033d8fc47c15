"""The database: SQLAlchemy models (`models`), engines and sessions (`session`),
and Alembic migrations (`migrate`)."""

from .base import Base, utcnow
from .session import create_engine, dispose_engines, get_engine, session_factory, session_scope

__all__ = ["Base", "create_engine", "dispose_engines", "get_engine", "session_factory", "session_scope", "utcnow"]
