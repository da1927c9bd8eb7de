"""The SQLite database: one engine per file, every connection set up for durability.

WAL lets readers (the REST API, exports) work while a trial writes; ``synchronous=FULL`` makes
each commit durable before it returns, so that a crash loses nothing that was reported; foreign
keys are enforced and a busy writer is waited for rather than failed. The schema is made only
by the Alembic migrations in ``migrations/``, applied with :func:`upgrade`.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.orm import Session, sessionmaker

BUSY_TIMEOUT_MS = 5000
MIGRATIONS = Path(__file__).resolve().parent.parent / "migrations"
DEFAULT_DB = Path("out") / "debride.sqlite"


def _on_connect(dbapi_connection: sqlite3.Connection, _record: Any) -> None:
    cur = dbapi_connection.cursor()
    cur.execute("PRAGMA journal_mode=WAL")
    cur.execute("PRAGMA synchronous=FULL")
    cur.execute("PRAGMA foreign_keys=ON")
    cur.execute(f"PRAGMA busy_timeout={BUSY_TIMEOUT_MS}")
    cur.close()


def make_engine(path: Path | str) -> Engine:
    """An engine on the SQLite file at ``path`` (made, with its folder, if missing)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    engine = create_engine(f"sqlite:///{p}", connect_args={"check_same_thread": False})
    event.listen(engine, "connect", _on_connect)
    return engine


def sessions(engine: Engine) -> sessionmaker[Session]:
    return sessionmaker(engine, expire_on_commit=False)


def _alembic_config(engine: Engine) -> Any:
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS))
    cfg.set_main_option("sqlalchemy.url", str(engine.url))
    return cfg


def upgrade(engine: Engine, revision: str = "head") -> None:
    """Apply the migrations up to ``revision`` (all of them by default)."""
    from alembic import command

    cfg = _alembic_config(engine)
    with engine.begin() as conn:
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, revision)


def current_revision(engine: Engine) -> str | None:
    from alembic.migration import MigrationContext

    with engine.connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()


def open_db(path: Path | str | None = None) -> tuple[Engine, sessionmaker[Session]]:
    """The database at ``path`` (default ``out/debride.sqlite``), migrated to the newest schema."""
    engine = make_engine(path if path is not None else DEFAULT_DB)
    upgrade(engine)
    return engine, sessions(engine)
