"""The `meshbake` command. Kept import-light: `serve` imports FastAPI, uvicorn and SQLAlchemy when it runs, and
`bake` imports only the baker's CLI, so neither pays for the other."""
from __future__ import annotations

import argparse
import sys


def _add_serve(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("serve", help="run the HTTP service with its worker pool (embedded mode)",
                       description="Run the REST service and its workers. Every option can also be set by its "
                                   "environment variable (MESHBAKE_HOST, MESHBAKE_PORT, …); a flag wins over the "
                                   "environment. See README.md, Configuration.")
    p.add_argument("--host", help="address to listen on (MESHBAKE_HOST, default 127.0.0.1)")
    p.add_argument("--port", type=int, help="port to listen on (MESHBAKE_PORT, default 8000)")
    p.add_argument("--workers", type=int, metavar="N",
                   help="worker processes; the cores are split between them (MESHBAKE_WORKERS, default 1)")
    p.add_argument("--threads", type=int, metavar="N",
                   help="numba threads per worker (MESHBAKE_THREADS, default cores / workers)")
    p.add_argument("--data", metavar="DIR",
                   help="folder for the job database, uploads and results (MESHBAKE_DATA, default ./meshbake-data)")
    p.add_argument("--database-url", help="SQLAlchemy URL of the job store (MESHBAKE_DATABASE_URL, default SQLite "
                                          "in DATA)")
    p.add_argument("--log-level", default="info", choices=["critical", "error", "warning", "info", "debug"])
    return p


def _config(command: str, flags: dict):
    """The configuration from the environment and the flags given, or None after printing what is wrong."""
    from pydantic import ValidationError

    from service.config import ServiceConfig

    try:
        return ServiceConfig(**{k: v for k, v in flags.items() if v is not None})
    except ValidationError as exc:
        for err in exc.errors():
            name = "MESHBAKE_" + "_".join(str(p) for p in err["loc"]).upper()
            print(f"meshbake {command}: {name}: {err['msg']}", file=sys.stderr)
        return None


def serve(args) -> int:
    import logging

    flags = {"host": args.host, "port": args.port, "workers": args.workers, "threads": args.threads,
             "data": args.data, "database_url": args.database_url}
    config = _config("serve", flags)
    if config is None:
        return 2

    import uvicorn

    from api.app import create_app

    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s")
    uvicorn.run(create_app(config), host=config.host, port=config.port, log_level=args.log_level,
                timeout_graceful_shutdown=5)
    return 0


def _add_worker(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("worker", help="run bake workers for distributed mode (Dramatiq on MESHBAKE_QUEUE)",
                       description="Bake the jobs that `meshbake serve` queues on MESHBAKE_QUEUE (a Redis URL), "
                                   "from the job store at MESHBAKE_DATABASE_URL and the files at MESHBAKE_STORAGE. "
                                   "Run one on each machine (or container); each process bakes one job at a time "
                                   "with all its threads. See README.md, Deploying.")
    p.add_argument("--processes", type=int, default=1, metavar="N",
                   help="worker processes on this machine, splitting its cores (default 1: one bake at a time with "
                        "every core)")
    p.add_argument("--threads", type=int, metavar="N",
                   help="numba threads per process (MESHBAKE_THREADS, default cores / processes)")
    p.add_argument("--data", metavar="DIR", help="local folder for scratch files, and the files when MESHBAKE_STORAGE "
                                                 "is unset (MESHBAKE_DATA)")
    p.add_argument("--database-url", help="SQLAlchemy URL of the job store (MESHBAKE_DATABASE_URL)")
    p.add_argument("--queue", metavar="URL", help="Redis URL of the queue (MESHBAKE_QUEUE)")
    p.add_argument("--log-level", default="info", choices=["critical", "error", "warning", "info", "debug"])
    return p


def worker(args) -> int:
    import logging

    if args.processes < 1:
        print("meshbake worker: --processes must be at least 1", file=sys.stderr)
        return 2
    config = _config("worker", {"threads": args.threads, "data": args.data, "database_url": args.database_url,
                                "queue": args.queue})
    if config is None:
        return 2
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s")
    from service.workers.distributed import main as worker_main

    return worker_main(config, processes=args.processes)


def migrate(args) -> int:
    config = _config("migrate", {"data": args.data, "database_url": args.database_url})
    if config is None:
        return 2
    from service.db import make_engine
    from service.migrations import current, upgrade

    engine = make_engine(config.resolved_database_url)
    try:
        upgrade(engine)
        print(f"job store at revision {current(engine)}")
    finally:
        engine.dispose()
    return 0


def daemon(args) -> int:
    from baker import daemon as bakerd

    if args.action == "start":
        info = bakerd.start(idle=args.idle)
        print(f"bake daemon running: pid {info['pid']}, {info['served']} bakes served")
    elif args.action == "stop":
        print("bake daemon stopped" if bakerd.stop() else "no bake daemon is running")
    else:
        info = bakerd.status()
        print(f"bake daemon running: pid {info['pid']}, {info['served']} bakes served" if info
              else "no bake daemon is running")
    return 0


CLIENT_COMMANDS = {
    "submit": "bake on a meshbake server: upload, follow the progress, download the maps (or --manifest FILE)",
    "status": "show a bake on a meshbake server (or list the newest)",
    "cancel": "cancel a bake on a meshbake server",
    "fetch": "download a bake's outputs from a meshbake server",
}


def main(argv: list[str] | None = None) -> int:
    own_process = argv is None  # the console script's call: this process exists for this one command
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["bake"]:
        from baker.daemon import try_bake  # standard library only: a warm daemon's client stays light

        code = try_bake(argv[1:])
        if code is not None:
            return code
    parser = argparse.ArgumentParser(prog="meshbake", description="Bake normal maps and other maps from a "
                                     "high-poly mesh onto a low-poly mesh's UV layout.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    _add_serve(sub)
    _add_worker(sub)
    m = sub.add_parser("migrate", help="bring the job store's schema to the newest revision (Alembic)",
                       description="Run the job store's migrations (the server and the workers also run them when "
                                   "they start).")
    m.add_argument("--data", metavar="DIR", help="MESHBAKE_DATA (for the default SQLite store)")
    m.add_argument("--database-url", help="SQLAlchemy URL of the job store (MESHBAKE_DATABASE_URL)")
    d = sub.add_parser("daemon", help="a warm bake daemon that `meshbake bake` uses when it is running",
                       description="Start, stop or query the bake daemon: it keeps the kernels warm so each "
                                   "`meshbake bake` skips about a second of start-up.")
    d.add_argument("action", choices=["start", "stop", "status"])
    d.add_argument("--idle", type=float, default=900.0, help="seconds without a bake before it exits")
    bake = sub.add_parser("bake", help="bake maps from the command line", add_help=False)
    # Only a `bake` command line imports the baker's CLI (and builds its options).
    baker_cli = None
    if argv[:1] == ["bake"]:
        try:
            from baker import cli as baker_cli
        except ImportError as exc:
            print(f"meshbake bake is not available: {exc}", file=sys.stderr)
            return 2
        bake.add_argument("-h", "--help", action="help", help="show this help message and exit")
        baker_cli.add_arguments(bake)
    # The build farm's commands (api/client/cli.py): httpx and the client load only when one of them runs.
    client_cli = None
    for name, text in CLIENT_COMMANDS.items():
        client_parser = sub.add_parser(name, help=text, add_help=False)
        if argv[:1] == [name]:
            from api.client import cli as client_cli

            client_cli.add_arguments(name, client_parser)
    args = parser.parse_args(argv)
    if args.command == "serve":
        return serve(args)
    if args.command == "worker":
        return worker(args)
    if args.command == "migrate":
        return migrate(args)
    if args.command == "daemon":
        return daemon(args)
    if args.command == "bake":
        return int(baker_cli.run(args, one_shot=own_process) or 0)
    if args.command in CLIENT_COMMANDS:
        return client_cli.run(args)
    parser.error(f"unknown command {args.command!r}")
    return 2


if __name__ == "__main__":
    sys.exit(main())
