"""``debride serve`` and ``db``: the console and REST API, and the trial database's schema."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def cmd_serve(args: argparse.Namespace) -> int:
    """The REST API on the simulated robot (127.0.0.1 unless told otherwise)."""
    import uvicorn

    from server.api import Settings, create_app

    db = Path(args.db)
    if not (args.watchdog_ms > 0 and args.deadman_ms >= 0):
        print("error: --watchdog-ms must be > 0 and --deadman-ms >= 0 (0: no deadman)", file=sys.stderr)
        return 2
    viser_port = None if args.no_console else args.viser_port
    for port, flag, host in ((args.port, "--port", args.host), (viser_port, "--viser-port", "127.0.0.1")):
        if port and not _free(host, port):
            print(f"error: port {port} on {host} is taken: choose another with {flag}", file=sys.stderr)
            return 2
    busy = _robot_holder(db)
    if busy is not None:
        print(f"error: another server (pid {busy}) runs the robot of {db}: stop it first", file=sys.stderr)
        return 2
    hosts = None if args.host in ("0.0.0.0", "::") and not args.allowed_host else _hosts(args.host, args.allowed_host)
    settings = Settings(
        db=db,
        tokens=db.parent / "tokens.json",
        calibration=args.calibration,
        viser_port=viser_port,
        hosts=hosts,
        scene_viewers=args.scene_viewers,
        watchdog_s=args.watchdog_ms / 1e3,
        deadman_s=args.deadman_ms / 1e3,
    )
    print(
        f"debride: the console at http://{args.host}:{args.port}/ (API docs at /docs), database {db}", file=sys.stderr
    )
    if viser_port is not None:
        print(
            f"debride: the 3D scene in the console (for {args.scene_viewers}), at /scene/ with a ticket",
            file=sys.stderr,
        )
    from server.api.guard import MAX_HEAD

    # h11 reads 16 KiB of head by default and, past it, answers 400 and closes with the rest unread,
    # which the client sees as a reset: a long URL gets the door's 414 instead
    uvicorn.run(
        create_app(settings),
        host=args.host,
        port=args.port,
        workers=1,
        log_level=args.log_level,
        h11_max_incomplete_event_size=MAX_HEAD,
    )
    return 0


def _free(host: str, port: int) -> bool:
    """Whether ``port`` can be bound on ``host`` now (checked before anything is printed)."""
    import socket

    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def _robot_holder(db: Path) -> str | None:
    """The pid of the server that holds the robot of ``db`` (its lock beside it), or None."""
    import fcntl
    import os

    lock = Path(f"{db}.server.lock")
    if not lock.exists():
        return None
    fd = os.open(lock, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
    finally:
        os.close(fd)
    return None


def _hosts(host: str, extra: list[str] | None) -> tuple[str, ...]:
    """The Host names the server answers to: its address, this machine's loopback names, and more."""
    names = {host.lower(), "127.0.0.1", "localhost", "[::1]"} if host in ("127.0.0.1", "localhost", "::1") else {host}
    return tuple(sorted(names | {h.lower() for h in extra or ()}))


def cmd_db(args: argparse.Namespace) -> int:
    """Apply the database migrations (the server does this at start-up too)."""
    from server.db import current_revision, make_engine, upgrade

    engine = make_engine(args.db)
    before = current_revision(engine)
    upgrade(engine)
    print(f"{args.db}: schema {before or 'none'} -> {current_revision(engine)}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add this module's commands to the ``debride`` parser."""
    v = sub.add_parser("serve", help="serve the REST API: trials, supervision, e-stop and exports")
    v.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    v.add_argument("--port", type=int, default=8000, help="port (default 8000)")
    v.add_argument("--db", default="out/debride.sqlite", help="SQLite file (default out/debride.sqlite)")
    v.add_argument("--calibration", help="calibration file (default out/calibration.json; made if missing)")
    v.add_argument(
        "--viser-port",
        type=int,
        default=0,
        help="viser's own port, on 127.0.0.1 and behind the API (default 0: any free one)",
    )
    v.add_argument(
        "--scene-viewers",
        choices=("operator", "researcher", "anyone"),
        default="operator",
        help="who may watch the 3D scene (default operator)",
    )
    v.add_argument("--no-console", action="store_true", help="serve the API and page without the 3D console")
    v.add_argument(
        "--allowed-host",
        action="append",
        metavar="NAME",
        help="another Host name the server answers to (repeatable; with --host 0.0.0.0 and none given: any)",
    )
    v.add_argument(
        "--watchdog-ms",
        type=float,
        default=100.0,
        help="a trial holds its arms after this long without the server's heartbeat (default 100)",
    )
    v.add_argument(
        "--deadman-ms",
        type=float,
        default=500.0,
        help="a manual arm holds after this long without a word from its driver (default 500; 0: never)",
    )
    v.add_argument("--log-level", default="warning", choices=("debug", "info", "warning", "error"))
    v.set_defaults(func=cmd_serve)
    d = sub.add_parser("db", help="the trial database")
    d.add_argument("action", choices=("upgrade",), help="upgrade: apply the migrations")
    d.add_argument("--db", default="out/debride.sqlite", help="SQLite file (default out/debride.sqlite)")
    d.set_defaults(func=cmd_db)
