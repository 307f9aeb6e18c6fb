"""`meshbake bake LOW HIGH -o OUTDIR [options]`.

The options are generated from BakeSettings, so the CLI, the API and the dashboard cannot drift apart.
Bad input ends in a one-line message and exit code 2. Imports stay lazy: numba loads only once a bake starts.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
import typing

EXIT_BAD_INPUT = 2
EXIT_CANCELED = 130


def _field_option(parser: argparse.ArgumentParser, name: str, info) -> None:
    flag = "--" + name.replace("_", "-")
    help_text = (info.description or "").replace("%", "%%")  # argparse formats help with %
    annotation = info.annotation
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    literals = [v for a in args for v in typing.get_args(a)] if args and all(
        typing.get_origin(a) is typing.Literal for a in args) else None
    if typing.get_origin(annotation) is typing.Literal:
        literals = list(typing.get_args(annotation))
    if annotation is bool:
        parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=argparse.SUPPRESS,
                            help=help_text)
    elif literals:
        parser.add_argument(flag, choices=[str(v) for v in literals], default=argparse.SUPPRESS,
                            help=help_text)
    else:
        parser.add_argument(flag, default=argparse.SUPPRESS, metavar=name.upper(), help=help_text)


def add_settings_arguments(group) -> None:
    """One option per BakeSettings field (unset options stay out of the namespace). `meshbake bake` and
    `meshbake submit` both call this, so they take exactly the same bake options."""
    from .settings import BakeSettings

    for name, info in BakeSettings.model_fields.items():
        _field_option(group, name, info)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The `bake` subcommand's arguments: the two meshes, the output folder and every BakeSettings field."""
    parser.add_argument("low", help="low-poly mesh with UVs (OBJ, glTF, GLB, FBX, USD): the bake target")
    parser.add_argument("high", help="high-poly mesh (OBJ, glTF, GLB, FBX, USD): the detail to bake")
    parser.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="folder for the maps and report")
    parser.add_argument("--cage", metavar="CAGE", help="cage mesh: the low-poly mesh with pushed-out vertices")
    add_settings_arguments(parser.add_argument_group("bake settings"))
    parser.add_argument("--threads", type=int, metavar="N", help="numba threads (default: every core)")
    parser.add_argument("--memory-limit", metavar="BYTES", default="1.75G",
                        help="refuse a bake whose estimated peak memory passes this (e.g. 1500M, 4G; default 1.75G)")
    parser.add_argument("--json", action="store_true", help="print the report as JSON instead of a table")
    parser.add_argument("--quiet", action="store_true", help="print nothing but errors")
    parser.add_argument("--no-daemon", action="store_true",
                        help="bake in this process even when `meshbake daemon start` has a warm daemon running")


def settings_from_args(args: argparse.Namespace):
    """The BakeSettings of the options add_settings_arguments added; raises pydantic's ValidationError
    (validation_message turns it into the CLI's one line)."""
    from .settings import BakeSettings

    values = {}
    for name, info in BakeSettings.model_fields.items():
        if hasattr(args, name):
            value = getattr(args, name)
            if isinstance(value, str) and info.annotation is not str:
                value = _coerce(value)
            values[name] = value
    return BakeSettings.model_validate(values)


def _coerce(text: str):
    """CLI strings to JSON-like values; pydantic then checks them against the field's type."""
    try:
        return json.loads(text)
    except ValueError:
        return text


def validation_message(error) -> str:
    parts = []
    for e in error.errors():
        where = ".".join(str(p) for p in e.get("loc", ())) or "settings"
        parts.append(f"--{where.replace('_', '-')}: {e.get('msg', 'invalid value')}")
    return "; ".join(parts)


def parse_bytes(text: str) -> int | None:
    """'1500M', '4G', '1.75G', '2000000' to bytes (binary units); None when it is not a size."""
    units = {"": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}
    text = str(text).strip().upper().removesuffix("IB").removesuffix("B")
    unit = text[-1:] if text[-1:] in units else ""
    try:
        value = float(text[:-1] if unit else text)
    except ValueError:
        return None
    return int(value * units[unit]) if value > 0 else None


class _ProgressBar:
    """A one-line bar on a terminal's stderr; silent when stderr is not a terminal."""

    def __init__(self, enabled: bool):
        self.enabled = enabled and sys.stderr.isatty()
        self.last = -1

    def __call__(self, stage: str, fraction: float) -> None:
        if not self.enabled:
            return
        percent = int(fraction * 100)
        if percent == self.last:
            return
        self.last = percent
        filled = percent * 30 // 100
        sys.stderr.write(f"\r[{'#' * filled}{' ' * (30 - filled)}] {percent:3d}% {stage:<10}")
        if fraction >= 1.0:
            sys.stderr.write("\n")
        sys.stderr.flush()


def run(args: argparse.Namespace, cancel=None, one_shot: bool = False) -> int:
    """Run a bake from parsed arguments. Returns the exit code.

    one_shot: this process exists for this one bake (the command line's own process, not the daemon's or a
    test's), so it takes pipeline.reuse_freed_memory's heap settings."""
    from pydantic import ValidationError

    from .errors import BakeError, Canceled

    def fail(message: str) -> int:
        print(f"meshbake: error: {message}", file=sys.stderr)
        return EXIT_BAD_INPUT

    try:
        settings = settings_from_args(args)
    except ValidationError as error:
        return fail(validation_message(error))
    if args.threads is not None and not args.threads >= 1:
        return fail("--threads must be at least 1")
    limit = parse_bytes(args.memory_limit)
    if limit is None:
        return fail(f"--memory-limit: {args.memory_limit!r} is not a size such as 1500M or 4G")
    threads = None
    try:
        from .pipeline import bake_files, reuse_freed_memory

        if one_shot:
            reuse_freed_memory()
        if args.threads:
            import numba

            threads = numba.get_num_threads()  # restored after: a daemon serves the next bake too
            numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))
        started = time.perf_counter()
        report, outputs = bake_files(args.low, args.high, args.output, settings, cage=args.cage,
                                     progress=_ProgressBar(not args.quiet), cancel=cancel, memory_limit=limit)
    except BakeError as error:
        return fail(error.detail)
    except (KeyboardInterrupt, Canceled):
        print("meshbake: canceled", file=sys.stderr)
        return EXIT_CANCELED
    except OSError as error:  # e.g. the output folder can't be written
        return fail(f"{error.strerror or error}: {error.filename or args.output}")
    finally:
        if threads is not None:
            import numba

            numba.set_num_threads(threads)
    if args.json:
        print(json.dumps(report, indent=2))
    elif not args.quiet:
        from .report import format_table

        print(format_table(report))
        print("wrote " + ", ".join(str(o.path) for o in outputs))
        print(f"measured: {time.perf_counter() - started:.3f} s")
    return 0


def main(argv: list[str] | None = None, cancel=None, one_shot: bool = False) -> int:
    parser = argparse.ArgumentParser(prog="meshbake bake", description="Bake maps from a high-poly mesh onto a "
                                     "low-poly mesh's UV layout.")
    add_arguments(parser)
    return run(parser.parse_args(argv), cancel=cancel, one_shot=one_shot)


if __name__ == "__main__":
    sys.exit(main(one_shot=True))
