"""``facadebot worker`` (run a worker, or ``status`` of a store) and ``facadebot zenoh-router``."""

from __future__ import annotations

import argparse
import asyncio
import logging
import signal
from collections.abc import Coroutine
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from facadebot.config import load_config
from facadebot.config.schema import WorkerConfig, ZenohSection
from facadebot.errors import FacadebotError, InputError
from facadebot.log import setup_logging

from .common import EXIT_OK, HelpFormatter, print_json, table

log = logging.getLogger(__name__)
S = TypeVar("S", bound=BaseModel)
LEVELS = {
    "debug": logging.DEBUG,
    "info": logging.INFO,
    "warning": logging.WARNING,
    "error": logging.ERROR,
}


def register(commands: Any) -> None:
    worker = commands.add_parser(
        "worker",
        help="run the offboard mosaic worker (or: worker status)",
        formatter_class=HelpFormatter,
        description="Subscribe to the robots' capture streams, store every frame durably (files + "
        "SQLite), acknowledge it, and build each wall's mosaic when its pass is complete. Runs "
        "until SIGTERM or Ctrl-C; under systemd it reports READY=1, STATUS= and WATCHDOG=1.",
        epilog="examples:\n"
        "  facadebot worker --config config/worker.toml\n"
        "  facadebot worker --store /tmp/store --listen tcp/127.0.0.1:7447\n"
        "  facadebot worker --config config/worker.toml --connect tcp/192.0.2.5:7447   # via a router\n"
        "  facadebot worker status --store /var/lib/facadebot/frames --json",
    )
    worker.add_argument("--config", type=Path, help="worker config (default: built-in defaults)")
    worker.add_argument("--store", type=Path, help="frame store folder (overrides [store] dir)")
    worker.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="zenoh endpoint to listen on (repeatable; overrides [zenoh] listen)",
    )
    worker.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="zenoh endpoint to connect to, e.g. a router (repeatable; overrides [zenoh] connect)",
    )
    worker.set_defaults(run=_worker)
    sub = worker.add_subparsers(dest="worker_command", metavar="[status]")
    status = sub.add_parser(
        "status",
        help="list a store's robots, walls, frames and mosaics",
        formatter_class=HelpFormatter,
        description="Read a frame store's index (while its worker runs, or not) and list each robot's "
        "walls: frames stored, and the state and folder of the latest pass's mosaic.",
        epilog="example:\n  facadebot worker status --store /var/lib/facadebot/frames --json",
    )
    status.add_argument("--store", dest="status_store", type=Path, help="the store folder")
    status.add_argument(
        "--config", dest="status_config", type=Path, help="or: a worker config naming it"
    )
    status.add_argument(
        "--json",
        action="store_true",
        help="JSON: {walls: [{robot, wall, frames, mosaic: {state, dir}}]}",
    )
    status.set_defaults(run=_status)

    router = commands.add_parser(
        "zenoh-router",
        help="run a zenoh router for robots and workers to meet at",
        formatter_class=HelpFormatter,
        description="A zenoh session in router mode: robots and workers connect to it (mode client or "
        "peer) instead of to each other. Runs until SIGTERM or Ctrl-C.",
        epilog="example:\n  facadebot zenoh-router --listen tcp/0.0.0.0:7447",
    )
    router.add_argument(
        "--listen", action="append", metavar="ENDPOINT", help="endpoint to listen on (repeatable)"
    )
    router.add_argument(
        "--config", type=Path, help="a worker config: its [zenoh] section (mode forced to router)"
    )
    router.set_defaults(run=_router)


def override(section: S, what: str, **changes: Any) -> S:
    """``section`` with ``changes`` applied and validated again (command-line overrides)."""
    changes = {k: v for k, v in changes.items() if v is not None}
    if not changes:
        return section
    try:
        return type(section).model_validate({**section.model_dump(), **changes})
    except ValidationError as err:
        first = err.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        raise InputError(f"{what}: {where + ': ' if where else ''}{first['msg']}") from None


def worker_config(args: argparse.Namespace) -> WorkerConfig:
    cfg = WorkerConfig()
    if args.config is not None:
        loaded = load_config(args.config, "worker")
        assert isinstance(loaded, WorkerConfig)
        cfg = loaded
    store = override(cfg.store, "--store", dir=args.store)
    zenoh_section = override(
        cfg.zenoh, "--listen/--connect", listen=args.listen, connect=args.connect
    )
    return cfg.model_copy(update={"store": store, "zenoh": zenoh_section})


def apply_logging(args: argparse.Namespace, level: str, json_lines: bool) -> None:
    """The config's ``[logging]`` unless -v / -q on the command line chose a level."""
    if args.verbose or args.quiet:
        return
    setup_logging(LEVELS[level], json_lines=json_lines or args.log_json)


T = TypeVar("T")


def run_until_signalled(main: Coroutine[Any, Any, T]) -> int:
    """Run ``main`` until it ends or SIGTERM / SIGINT cancels it (then exit 0)."""

    async def serve() -> int:
        loop = asyncio.get_running_loop()
        task = asyncio.current_task()
        assert task is not None
        stopping = False

        def stop() -> None:
            nonlocal stopping
            stopping = True
            task.cancel()

        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, stop)
        try:
            await main
        except asyncio.CancelledError:
            if not stopping:
                raise
            log.info("stopped by a signal")
        except BaseExceptionGroup as group:
            # A task of the process failed: report its error as the CLI reports any other.
            first = _first_leaf(group)
            if isinstance(first, FacadebotError):
                raise first from group
            raise
        return EXIT_OK

    return asyncio.run(serve())


def _first_leaf(group: BaseExceptionGroup[BaseException]) -> BaseException:
    inner = group.exceptions[0]
    return _first_leaf(inner) if isinstance(inner, BaseExceptionGroup) else inner


def _worker(args: argparse.Namespace) -> int:
    from facadebot.worker.notify import Notifier
    from facadebot.worker.service import Worker

    cfg = worker_config(args)
    apply_logging(args, cfg.logging.level, cfg.logging.json_lines)
    notifier = Notifier.from_env()
    try:
        return run_until_signalled(Worker(cfg, notifier=notifier).run())
    finally:
        notifier.close()


def _status(args: argparse.Namespace) -> int:
    from facadebot.worker.store import read_walls

    store_dir = args.status_store
    if store_dir is None and args.status_config is not None:
        loaded = load_config(args.status_config, "worker")
        assert isinstance(loaded, WorkerConfig)
        store_dir = loaded.store.dir
    if store_dir is None:
        raise InputError("worker status: name the store with --store DIR (or --config worker.toml)")
    walls = read_walls(store_dir)
    doc: dict[str, Any] = {
        "store": str(store_dir),
        "walls": [
            {
                "robot": w.robot_id,
                "wall": w.wall_id,
                "frames": w.frames,
                "mosaic": {
                    "state": w.mosaic.state,
                    "dir": w.mosaic.dir,
                    "pass": w.mosaic.pass_seq,
                    "detail": w.mosaic.detail,
                },
            }
            for w in walls
        ],
    }
    if args.json:
        print_json(doc)
        return EXIT_OK
    if not walls:
        print(f"{store_dir}: no frames stored yet")
        return EXIT_OK
    rows = [
        [
            w["robot"],
            str(w["wall"]),
            str(w["frames"]),
            w["mosaic"]["state"],
            w["mosaic"]["dir"] or w["mosaic"]["detail"] or "-",
        ]
        for w in doc["walls"]
    ]
    print(table(rows, ["robot", "wall", "frames", "mosaic", "folder / detail"], right={1, 2}))
    return EXIT_OK


def _router(args: argparse.Namespace) -> int:
    from facadebot.worker.notify import Notifier
    from facadebot.worker.router import run_router

    section = ZenohSection()
    level, json_lines = "info", False
    if args.config is not None:
        loaded = load_config(args.config, "worker")
        assert isinstance(loaded, WorkerConfig)
        section, level, json_lines = loaded.zenoh, loaded.logging.level, loaded.logging.json_lines
    section = override(section, "--listen", mode="router", listen=args.listen)
    if not section.listen:
        raise InputError("zenoh-router: give --listen ENDPOINT (or [zenoh] listen in --config)")
    apply_logging(args, level, json_lines)
    notifier = Notifier.from_env()
    try:
        return run_until_signalled(run_router(section, notifier))
    finally:
        notifier.close()
