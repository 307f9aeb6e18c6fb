"""`meshbake submit | status | cancel | fetch`: the build farm's side of the service.

Exit codes, for scripts to branch on: 0 the bake succeeded (or the command did what it was asked); 1 the bake
failed or was canceled, or the server could not be reached (after the retries) or failed itself (5xx); 2 the
request was refused (4xx: a bad file, a bad setting, a limit, a bad key, an unknown id; the server's problem
detail is printed), or a local input is wrong (a missing file, a bad option, a bad manifest); 130 interrupted.
api/cli.py wires these in, importing this module only when one of them runs.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from ._common import TERMINAL, RetryPolicy
from .aio import AsyncClient
from .errors import BakeFailed, MeshbakeError, ProblemError, Unreachable
from .sync import Client, resolve_server

COMMANDS = ("submit", "status", "cancel", "fetch")
EXIT_OK, EXIT_FAILED, EXIT_REFUSED, EXIT_INTERRUPTED = 0, 1, 2, 130


class _Usage(Exception):
    """A local mistake (an option, a file, the manifest): exit 2 before anything is sent."""


# ---------------------------------------------------------------------------------------------- arguments
def _add_connection(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("server")
    group.add_argument("--server", metavar="URL", default=os.environ.get("MESHBAKE_SERVER"),
                       help="the meshbake service (MESHBAKE_SERVER, default http://127.0.0.1:8000)")
    group.add_argument("--api-key", metavar="KEY", default=os.environ.get("MESHBAKE_API_KEY"),
                       help="bearer key, when the server has MESHBAKE_API_KEYS (MESHBAKE_API_KEY)")
    group.add_argument("--retries", type=int, default=5, metavar="N",
                       help="times a request is sent again after a connection error, a timeout, 429 or 503, "
                            "with exponential backoff (default 5)")
    group.add_argument("--timeout", type=float, default=60.0, metavar="S",
                       help="seconds to wait for the server on each read or write (default 60)")


def _add_output(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print the result as JSON on stdout")
    parser.add_argument("--quiet", action="store_true", help="print nothing but errors (and the result)")


def add_arguments(command: str, parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-h", "--help", action="help", help="show this help message and exit")
    if command == "submit":
        from baker.cli import add_settings_arguments

        parser.description = ("Upload a low/high pair to a meshbake server, follow the bake, and download every "
                              "output into OUTDIR. Takes the options of `meshbake bake`. With --manifest, bakes "
                              "every pair of a TOML or JSON manifest, --parallel at once, into OUTDIR/<name>/.")
        parser.add_argument("low", nargs="?", metavar="LOW",
                            help="low-poly mesh with UVs (OBJ, glTF, GLB, FBX, USD): the bake target")
        parser.add_argument("high", nargs="?", metavar="HIGH",
                            help="high-poly mesh (OBJ, glTF, GLB, FBX, USD): the detail to bake; with --match name it "
                                 "may be left out when LOW holds both the _low and the _high parts")
        parser.add_argument("-o", "--output", metavar="OUTDIR", help="folder for the maps and report "
                            "(required unless --no-wait)")
        parser.add_argument("--cage", metavar="CAGE", help="cage mesh: the low-poly mesh with pushed-out vertices")
        add_settings_arguments(parser.add_argument_group("bake settings (as meshbake bake)"))
        job = parser.add_argument_group("job")
        job.add_argument("--manifest", metavar="FILE", help="bake every pair listed in this .toml or .json file "
                         "(the options above are defaults under the manifest's own)")
        job.add_argument("--parallel", type=int, default=2, metavar="N",
                         help="with --manifest: bakes in flight at once (default 2)")
        job.add_argument("--no-wait", action="store_true", help="print the job id and exit once it is queued")
        job.add_argument("--idempotency-key", metavar="KEY",
                         help="send this Idempotency-Key (default: a new random one, kept across this command's "
                              "retries); reuse it, e.g. with the CI build's id, and a rerun of the step gets the "
                              "same job instead of a second bake. With --manifest: KEY-<name> per bake")
        job.add_argument("--webhook-url", metavar="URL", help="the server POSTs a signed webhook here when the "
                         "bake ends")
    elif command == "status":
        parser.description = "Show a bake's status, progress, outputs and error; without ID, list the newest bakes."
        parser.add_argument("id", nargs="?", metavar="ID", help="the bake's id (as submit printed it)")
        parser.add_argument("--limit", type=int, default=20, metavar="N", help="bakes to list without ID (1-200)")
        parser.add_argument("--filter", dest="status_filter", metavar="STATUS",
                            choices=["queued", "running", "succeeded", "failed", "canceled"],
                            help="list only bakes in this state")
    elif command == "cancel":
        parser.description = "Cancel a queued or running bake."
        parser.add_argument("id", metavar="ID", help="the bake's id")
    elif command == "fetch":
        parser.description = ("Download every output of a bake into OUTDIR; waits (with progress) while it is "
                              "still queued or running.")
        parser.add_argument("id", metavar="ID", help="the bake's id")
        parser.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="folder for the outputs")
    else:
        raise ValueError(command)
    _add_connection(parser)
    _add_output(parser)


# ---------------------------------------------------------------------------------------------- output
def _err(prog: str, message: str) -> None:
    print(f"{prog}: {message}", file=sys.stderr, flush=True)


def _problem_line(error: ProblemError) -> str:
    kind = "refused" if error.refused else "server error"
    return f"{kind} ({error.status} {error.problem.title}): {error.problem.detail}"


def _bake_failed_line(error: BakeFailed) -> str:
    bake = error.bake
    if bake.status == "canceled":
        return f"bake {bake.id} was canceled"
    if error.problem is not None:
        return f"bake {bake.id} failed ({error.problem.title}): {error.problem.detail}"
    return f"bake {bake.id} {bake.status}"


class ProgressDisplay:
    """A bake's events on stderr: a bar redrawn in place on a terminal; plain lines otherwise (for CI logs):
    each status, and the progress at every quarter."""

    WIDTH = 30

    def __init__(self, label: str, *, enabled: bool = True, stream=None):
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = enabled and self.stream.isatty()
        self.label = label
        self.status = "queued"
        self.quarter = -1
        self.drawn = False

    def __call__(self, event) -> None:
        if not self.enabled:
            return
        if event.type == "status":
            self.status = event.status
            self.quarter = -1
            if self.tty:
                self._draw(1.0 if event.status == "succeeded" else 0.0, event.stage or "")
                if event.status in TERMINAL:
                    self.stream.write("\n")
                    self.drawn = False
            else:
                self._line(event.status)
            return
        fraction = max(0.0, min(1.0, event.fraction or 0.0))
        if self.tty:
            self._draw(fraction, event.stage or "")
        elif int(fraction * 4) > self.quarter:
            self.quarter = int(fraction * 4)
            self._line(f"{int(fraction * 100):3d}% {event.stage or ''}".rstrip())

    def _line(self, text: str) -> None:
        self.stream.write(f"{self.label}: {text}\n")
        self.stream.flush()

    def _draw(self, fraction: float, stage: str) -> None:
        filled = int(fraction * self.WIDTH)
        self.stream.write(f"\r{self.label} [{'#' * filled}{' ' * (self.WIDTH - filled)}] {int(fraction * 100):3d}% "
                          f"{self.status:<9} {stage:<12}")
        self.stream.flush()
        self.drawn = True

    def done(self) -> None:
        if self.drawn:
            self.stream.write("\n")
            self.stream.flush()
            self.drawn = False


def _connection(args, prog: str) -> dict:
    def on_retry(attempt: int, delay: float, why: str) -> None:
        if not args.quiet:
            _err(prog, f"{why}; retrying in {delay:.1f} s (retry {attempt} of {args.retries})")

    try:
        server = resolve_server(args.server)
    except ValueError as exc:
        raise _Usage(f"--server: {exc}") from None
    return {"server": server, "api_key": args.api_key or None, "timeout": args.timeout,
            "retry": RetryPolicy(retries=args.retries), "on_retry": on_retry}


def _wrote(paths) -> str:
    return "wrote " + ", ".join(str(p) for p in paths)


# ---------------------------------------------------------------------------------------------- commands
def run(args: argparse.Namespace) -> int:
    prog = f"meshbake {args.command}"
    try:
        if args.retries < 0:
            raise _Usage("--retries must be 0 or more")
        if not args.timeout > 0:
            raise _Usage("--timeout must be more than 0")
        if args.command == "submit":
            return _submit(args, prog)
        with Client(**_connection(args, prog)) as client:
            return {"status": _status, "cancel": _cancel, "fetch": _fetch}[args.command](client, args, prog)
    except _Usage as exc:
        _err(prog, f"error: {exc}")
        return EXIT_REFUSED
    except ProblemError as exc:
        _err(prog, _problem_line(exc))
        return EXIT_REFUSED if exc.refused else EXIT_FAILED
    except BakeFailed as exc:
        _err(prog, _bake_failed_line(exc))
        return EXIT_FAILED
    except Unreachable as exc:
        _err(prog, f"error: {exc}")
        return EXIT_FAILED
    except MeshbakeError as exc:
        _err(prog, f"error: {exc}")
        return EXIT_FAILED
    except OSError as exc:
        _err(prog, f"error: {exc.strerror or exc}: {exc.filename or ''}".rstrip(": "))
        return EXIT_REFUSED
    except KeyboardInterrupt:
        _err(prog, "interrupted (the server goes on with any bake already submitted; see meshbake cancel)")
        return EXIT_INTERRUPTED


def _settings(args):
    from pydantic import ValidationError

    from baker.cli import settings_from_args, validation_message

    try:
        return settings_from_args(args)
    except ValidationError as exc:
        raise _Usage(validation_message(exc)) from None


def _submit(args, prog: str) -> int:
    settings = _settings(args)
    if args.manifest:
        if args.low or args.high:
            raise _Usage("give LOW HIGH or --manifest, not both")
        return _submit_manifest(args, prog, settings)
    if not args.low:
        raise _Usage("give LOW and HIGH (or --manifest FILE)")
    if not args.high and settings.match != "name":
        raise _Usage("give LOW and HIGH; HIGH may be left out only with --match name, when LOW holds both the _low "
                     "and the _high parts")
    if not args.no_wait and not args.output:
        raise _Usage("-o/--output OUTDIR is required (or --no-wait)")
    with Client(**_connection(args, prog)) as client:
        bake = client.submit(args.low, args.high, cage=args.cage, settings=settings, webhook_url=args.webhook_url,
                             idempotency_key=args.idempotency_key)
        if args.no_wait:
            print(bake.model_dump_json(indent=2) if args.json else bake.id, flush=True)
            return EXIT_OK
        display = ProgressDisplay(f"bake {bake.id}", enabled=not args.quiet)
        if not args.quiet:
            _err(prog, f"bake {bake.id} submitted to {client.server}")
        try:
            bake = client.wait(bake.id, progress=display, check=False)
        finally:
            display.done()
        return _finish(client, bake, args, prog)


def _finish(client: Client, bake, args, prog: str) -> int:
    if bake.status != "succeeded":
        _err(prog, _bake_failed_line(BakeFailed(bake)))
        if args.json:
            print(bake.model_dump_json(indent=2))
        return EXIT_FAILED
    paths = client.download(bake, args.output)
    if args.json:
        print(bake.model_dump_json(indent=2))
    elif not args.quiet:
        print(_wrote(paths))
    return EXIT_OK


def _status(client: Client, args, prog: str) -> int:
    if args.id is None:
        if not 1 <= args.limit <= 200:
            raise _Usage("--limit must be 1 to 200")
        page = client.list(status=args.status_filter, limit=args.limit)
        if args.json:
            print(page.model_dump_json(indent=2))
            return EXIT_OK
        rows = [(b.id, b.status, _progress_text(b), b.created_at.strftime("%Y-%m-%d %H:%M:%S"),
                 ",".join(b.settings.maps), "x".join(map(str, b.settings.size))) for b in page.items]
        print(_table(("id", "status", "progress", "created", "maps", "size"), rows))
        return EXIT_OK
    bake = client.get(args.id)
    if args.json:
        print(bake.model_dump_json(indent=2))
        return EXIT_OK
    lines = [("bake", bake.id), ("status", bake.status + (" (cancel requested)" if bake.cancel_requested and
                                                        bake.status not in TERMINAL else "")),
             ("progress", _progress_text(bake)), ("created", bake.created_at.isoformat())]
    if bake.finished_at:
        lines.append(("finished", bake.finished_at.isoformat()))
    lines.append(("inputs", ", ".join(f"{role} {f.filename} ({f.triangles:,} triangles)"
                                      for role, f in bake.inputs.items())))
    for role, f in bake.inputs.items():
        lines.extend(("warning", f"{role}: {w}") for w in f.warnings)
    if bake.outputs:
        lines.append(("outputs", ", ".join(o.filename for o in bake.outputs)))
    if bake.expired:
        lines.append(("outputs", "expired"))
    if bake.error is not None:
        lines.append(("error", f"{bake.error.title}: {bake.error.detail}"))
    width = max(len(k) for k, _ in lines)
    print("\n".join(f"{k:<{width}}  {v}" for k, v in lines))
    return EXIT_OK


def _progress_text(bake) -> str:
    stage = bake.progress.stage or ""
    return f"{int(bake.progress.fraction * 100)}% {stage}".strip()


def _cancel(client: Client, args, prog: str) -> int:
    bake = client.cancel(args.id)
    if args.json:
        print(bake.model_dump_json(indent=2))
    elif bake.status in TERMINAL:
        print(f"bake {bake.id}: {bake.status}")
    else:
        print(f"bake {bake.id}: {bake.status}, cancel requested (it stops at its next check)")
    return EXIT_OK


def _fetch(client: Client, args, prog: str) -> int:
    bake = client.get(args.id)
    if bake.status not in TERMINAL:
        display = ProgressDisplay(f"bake {bake.id}", enabled=not args.quiet)
        try:
            bake = client.wait(bake.id, progress=display, check=False)
        finally:
            display.done()
    return _finish(client, bake, args, prog)


# ---------------------------------------------------------------------------------------------- manifests
@dataclass
class Result:
    name: str
    status: str  # succeeded, failed, canceled, refused, unreachable, error
    id: str | None = None
    seconds: float = 0.0
    files: list[Path] = field(default_factory=list)
    detail: str = ""

    def to_json(self) -> dict:
        return {"name": self.name, "status": self.status, "id": self.id, "seconds": round(self.seconds, 3),
                "files": [str(p) for p in self.files], "detail": self.detail}


class BatchDisplay:
    """Many bakes' progress on stderr: one line redrawn on a terminal (done, running, queued, mean progress);
    plain lines of each bake's status changes otherwise."""

    def __init__(self, names: list[str], *, enabled: bool = True, stream=None):
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = enabled and self.stream.isatty()
        self.state = {n: ("waiting", 0.0) for n in names}

    def update(self, name: str, status: str, fraction: float | None = None, line: str | None = None) -> None:
        """A bake's new state; plain mode prints `line`, else the status when it changed (not a terminal one:
        the bake's result line follows it)."""
        old_status, old_fraction = self.state[name]
        self.state[name] = (status, old_fraction if fraction is None else fraction)
        if not self.enabled:
            return
        if self.tty:
            self._draw()
        elif line or (status != old_status and status not in TERMINAL):
            self.stream.write(f"{name}: {line or status}\n")
            self.stream.flush()

    def callback(self, name: str):
        def on_event(event) -> None:
            if event.type == "status":
                self.update(name, event.status, 1.0 if event.status == "succeeded" else 0.0)
            else:
                self.update(name, self.state[name][0], event.fraction or 0.0)
        return on_event

    def _draw(self) -> None:
        counts: dict[str, int] = {}
        for status, _ in self.state.values():
            counts[status] = counts.get(status, 0) + 1
        done = sum(counts.get(s, 0) for s in ("succeeded", "failed", "canceled", "refused", "unreachable", "error"))
        mean = sum(1.0 if s in TERMINAL or s in ("refused", "unreachable", "error") else f
                   for s, f in self.state.values()) / max(1, len(self.state))
        filled = int(mean * 30)
        parts = ", ".join(f"{counts[s]} {s}" for s in ("running", "queued", "uploading", "waiting") if counts.get(s))
        self.stream.write(f"\r[{'#' * filled}{' ' * (30 - filled)}] {done}/{len(self.state)} done"
                          f"{', ' + parts if parts else ''}\x1b[K")
        self.stream.flush()

    def done(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


async def _bake_entry(client: AsyncClient, entry, outdir: Path, display: BatchDisplay, key: str | None) -> Result:
    started = time.monotonic()
    result = Result(entry.name, "error")
    try:
        display.update(entry.name, "uploading")
        bake = await client.submit(entry.low, entry.high, cage=entry.cage, settings=entry.settings,
                                   webhook_url=entry.webhook_url, idempotency_key=key)
        result.id = bake.id
        display.update(entry.name, bake.status, line=f"{bake.status} as bake {bake.id}")
        bake = await client.wait(bake.id, progress=display.callback(entry.name), check=False)
        result.status = bake.status
        if bake.status == "succeeded":
            result.files = await client.download(bake, outdir / entry.name)
        elif bake.error is not None:
            result.detail = f"{bake.error.title}: {bake.error.detail}"
    except ProblemError as exc:
        result.status = "refused" if exc.refused else "error"
        result.detail = f"{exc.status} {exc.problem.title}: {exc.problem.detail}"
    except Unreachable as exc:
        result.status, result.detail = "unreachable", str(exc)
    except (MeshbakeError, OSError) as exc:
        result.status, result.detail = "error", str(exc)
    result.seconds = time.monotonic() - started
    line = f"{result.status}, {len(result.files)} files in {outdir / entry.name}" if result.status == "succeeded" \
        else result.status + (f": {result.detail}" if result.detail else "")
    display.update(entry.name, result.status, line=line)
    return result


async def run_manifest(entries, outdir: Path, *, parallel: int, connection: dict, display: BatchDisplay,
                       idempotency_key: str | None = None) -> list[Result]:
    """Bake every entry, `parallel` at once (upload, wait and download each count against the limit)."""
    gate = asyncio.Semaphore(parallel)

    async with AsyncClient(**connection) as client:
        async def one(entry) -> Result:
            async with gate:
                key = f"{idempotency_key}-{entry.name}" if idempotency_key else None
                return await _bake_entry(client, entry, outdir, display, key)

        return list(await asyncio.gather(*(one(e) for e in entries)))


def _submit_manifest(args, prog: str, cli_settings) -> int:
    from . import manifest

    if not args.output:
        raise _Usage("-o/--output OUTDIR is required with --manifest (each bake goes to OUTDIR/<name>/)")
    if args.no_wait:
        raise _Usage("--no-wait does not go with --manifest")
    if args.cage:
        raise _Usage("--cage does not go with --manifest (give each bake its cage in the manifest)")
    if args.parallel < 1:
        raise _Usage("--parallel must be at least 1")
    try:
        entries = manifest.load(args.manifest, cli_settings.model_dump(mode="json", exclude_unset=True),
                                webhook_url=args.webhook_url)
    except manifest.ManifestError as exc:
        raise _Usage(str(exc)) from None
    display = BatchDisplay([e.name for e in entries], enabled=not args.quiet)
    try:
        results = asyncio.run(run_manifest(entries, Path(args.output), parallel=args.parallel,
                                           connection=_connection(args, prog), display=display,
                                           idempotency_key=args.idempotency_key))
    finally:
        display.done()
    if args.json:
        print(json.dumps([r.to_json() for r in results], indent=2))
    else:
        print(summary_table(results))
    failed = [r for r in results if r.status != "succeeded"]
    if not failed:
        return EXIT_OK
    return EXIT_REFUSED if all(r.status == "refused" for r in failed) else EXIT_FAILED


def summary_table(results: list[Result]) -> str:
    rows = [(r.name, r.status, r.id or "-", f"{r.seconds:.1f} s", str(len(r.files)), r.detail)
            for r in results]
    counts: dict[str, int] = {}
    for r in results:
        counts[r.status] = counts.get(r.status, 0) + 1
    ok = counts.pop("succeeded", 0)
    tail = f"{ok} of {len(results)} succeeded" + "".join(f", {n} {s}" for s, n in sorted(counts.items()))
    return _table(("bake", "status", "id", "time", "files", "detail"), rows) + "\n" + tail


def _table(header: tuple, rows: list[tuple]) -> str:
    widths = [max(len(str(c)) for c in col) for col in zip(header, *rows)]
    lines = ["  ".join(str(c).ljust(w) for c, w in zip(row, widths)).rstrip() for row in (header, *rows)]
    return "\n".join(lines)
