"""Alembic migrations of the server's SQLite schema (applied by ``server.db.upgrade``)."""
