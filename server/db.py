"""The store: a SQLite file (the default) or a PostgreSQL server (a lab's, from one URL), with the
same models and the same Alembic migrations (``migrations/``, applied with :func:`upgrade`).

SQLite: WAL lets readers (the REST API, exports) work while a trial writes; ``synchronous=FULL``
makes each commit durable before it returns, so that a crash loses nothing that was reported;
foreign keys are enforced and a busy writer is waited for rather than failed. PostgreSQL does all
of that itself. Recordings live beside a SQLite file; for a server's store, in the folder
``DEBRIDE_RECORDINGS`` names (default ``out/<database>@<host>-<port>``).
"""

from __future__ import annotations

import os
import sqlite3
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event, make_url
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


def is_url(target: Path | str) -> bool:
    """Whether a ``--db`` names a server (``postgresql://...``) rather than a SQLite file."""
    return "://" in str(target)


def make_engine(target: Path | str) -> Engine:
    """An engine on the SQLite file at ``target`` (made, with its folder, if missing), or on the
    PostgreSQL server a ``postgresql://user@host:port/database`` URL names."""
    if is_url(target):
        url = make_url(str(target))
        if url.get_backend_name() != "postgresql":
            raise ValueError(f"--db takes a SQLite file or a postgresql:// URL, not {url.get_backend_name()}://")
        if url.drivername == "postgresql":
            url = url.set(drivername="postgresql+psycopg")  # psycopg 3, a dependency
        return create_engine(url, pool_pre_ping=True)
    p = Path(target)
    p.parent.mkdir(parents=True, exist_ok=True)
    engine = create_engine(f"sqlite:///{p}", connect_args={"check_same_thread": False})
    event.listen(engine, "connect", _on_connect)
    return engine


def db_folder(factory: sessionmaker[Session]) -> Path | None:
    """Where a store keeps its recordings: the folder of its SQLite file (None: in memory), or for
    a server's store the folder ``DEBRIDE_RECORDINGS`` names (default ``out``)."""
    engine = factory.kw.get("bind")
    url = getattr(engine, "url", None)
    return None if url is None else recordings_folder(url)


def recordings_folder(target: Any) -> Path | None:
    """Where the store at ``target`` (a SQLite path, a URL or an engine's URL) keeps its
    recordings: beside a SQLite file (None: in memory); for a server's store, ``DEBRIDE_RECORDINGS``
    or, by default, ``out/<database>@<host>-<port>`` (its own: never another store's trial N)."""
    if isinstance(target, (str, Path)) and not is_url(target):
        return Path(target).resolve().parent
    url = make_url(str(target)) if isinstance(target, (str, Path)) else target
    if url.get_backend_name() == "sqlite":
        database = url.database
        return Path(database).resolve().parent if database and database != ":memory:" else None
    if os.environ.get("DEBRIDE_RECORDINGS"):
        return Path(os.environ["DEBRIDE_RECORDINGS"]).resolve()
    return (Path("out") / f"{url.database}@{url.host or 'localhost'}-{url.port or 5432}").resolve()


def sessions(engine: Engine) -> sessionmaker[Session]:
    return sessionmaker(engine, expire_on_commit=False)


def _alembic_config(engine: Engine) -> Any:
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS))
    cfg.set_main_option("sqlalchemy.url", engine.url.render_as_string(hide_password=False).replace("%", "%%"))
    return cfg


def upgrade(engine: Engine, revision: str = "head") -> None:
    """Apply the migrations up to ``revision`` (all of them by default)."""
    from alembic import command

    cfg = _alembic_config(engine)
    if engine.dialect.name != "sqlite":  # a server alters its tables in place, keys and all
        with engine.begin() as conn:
            cfg.attributes["connection"] = conn
            command.upgrade(cfg, revision)
        return
    with engine.connect() as conn:
        # Batch mode copies a table and drops the old one: with foreign keys on, that drop would
        # cascade to every row that refers to it. Keys are off while migrating (the pragma has
        # effect only outside a transaction), checked after, and on again.
        conn.exec_driver_sql("PRAGMA foreign_keys=OFF")
        conn.commit()  # ends the autobegun transaction (no BEGIN was sent for a pragma)
        with conn.begin():
            cfg.attributes["connection"] = conn
            command.upgrade(cfg, revision)
            broken = conn.exec_driver_sql("PRAGMA foreign_key_check").fetchall()
            if broken:
                raise RuntimeError(f"the migration left rows whose foreign keys point nowhere: {broken[:5]}")
        conn.exec_driver_sql("PRAGMA foreign_keys=ON")
        conn.commit()


def current_revision(engine: Engine) -> str | None:
    from alembic.migration import MigrationContext

    with engine.connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()


def open_db(path: Path | str | None = None) -> tuple[Engine, sessionmaker[Session]]:
    """The store at ``path``, a SQLite file (default ``out/debride.sqlite``) or a PostgreSQL URL,
    migrated to the newest schema."""
    engine = make_engine(path if path is not None else DEFAULT_DB)
    upgrade(engine)
    return engine, sessions(engine)
