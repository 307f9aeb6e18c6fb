"""A warm bake daemon for the command line, like Gradle's: `meshbake daemon start`, then every `meshbake bake`.

A cold `meshbake bake` spends about a second before its first ray: importing numpy, numba and pydantic, numba's
first-dispatch set-up, and loading each cached kernel (profiled). Build farms run the command hundreds of times
in a row. The daemon pays that once; a client process imports only the standard library, sends its argument list
and working folder over a Unix socket, and streams back the output and the exit code.

- Opt-in: nothing starts a daemon but `meshbake daemon start`. `--no-daemon` or MESHBAKE_DAEMON=0 bypass one.
- One bake at a time: a client that finds the daemon busy bakes in its own process instead.
- Private: the socket lives in a 0700 folder, is 0600, and the daemon checks the peer's uid.
- Keyed by interpreter, package folder, version and sources, so an upgrade, an edit or another virtual
  environment never talks to a stale daemon. It exits after `--idle` seconds without a request (default 15 minutes).
- Canceling the client (Ctrl-C, a killed CI step) closes the socket, which cancels the bake.
- It keeps the meshes it read while their files are unchanged (`baker.io.keep_loaded_meshes`, 512 MiB): the
  next bake of the same high-poly mesh skips parsing it.
- It keeps the memory its bakes free, and faults 384 MiB of it in at start, so its first bake runs as fast as
  the next (`baker.pipeline.reserve_heap`).
"""
from __future__ import annotations

import hashlib
import json
import os
import socket
import struct
import sys
import threading
import time

PROTOCOL = 1
DEFAULT_IDLE = 900.0
MESH_CACHE_BYTES = 512 << 20  # meshes kept between bakes while their files are unchanged (baker.io)
HEAP_RESERVE_BYTES = 384 << 20  # heap faulted in at start: a Spot 2048² bake's arrays (pipeline.reserve_heap)


def socket_path() -> str:
    from . import SOURCES, __version__

    base = os.environ.get("XDG_RUNTIME_DIR") or os.path.join(os.path.expanduser("~"), ".cache")
    folder = os.path.join(base, "meshbake")
    # sys.prefix, not sys.executable: the console script starts python3, `python -m` often python, one daemon
    key = f"{sys.prefix}|{os.path.dirname(os.path.abspath(__file__))}|{__version__}|{SOURCES}|{PROTOCOL}"
    return os.path.join(folder, f"bakerd-{hashlib.sha1(key.encode()).hexdigest()[:12]}.sock")


def _send(sock: socket.socket, message: dict) -> None:
    sock.sendall((json.dumps(message) + "\n").encode())


def _lines(sock: socket.socket):
    buffer = b""
    while True:
        chunk = sock.recv(65536)
        if not chunk:
            return
        buffer += chunk
        while b"\n" in buffer:
            line, buffer = buffer.split(b"\n", 1)
            yield json.loads(line)


# ---------------------------------------------------------------------------------------------------- client


def try_bake(argv: list[str]) -> int | None:
    """Run `meshbake bake ARGV` in a running daemon. None when there is none, or it is busy: bake here instead."""
    if os.environ.get("MESHBAKE_DAEMON", "1") == "0" or "--no-daemon" in argv:
        return None
    path = socket_path()
    if not os.path.exists(path):
        return None
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        sock.settimeout(2.0)
        sock.connect(path)
        _send(sock, {"protocol": PROTOCOL, "argv": argv, "cwd": os.getcwd(), "tty": sys.stderr.isatty()})
        sock.settimeout(None)
        for message in _lines(sock):
            if message.get("busy"):
                return None
            if "out" in message:
                sys.stdout.write(message["out"])
                sys.stdout.flush()
            if "err" in message:
                sys.stderr.write(message["err"])
                sys.stderr.flush()
            if "exit" in message:
                return int(message["exit"])
        return None  # the daemon went away before answering: bake here
    except OSError:
        return None
    finally:
        sock.close()


def status() -> dict | None:
    """The running daemon's pid, start time and bakes served, or None."""
    path = socket_path()
    if not os.path.exists(path):
        return None
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
            sock.settimeout(2.0)
            sock.connect(path)
            _send(sock, {"protocol": PROTOCOL, "status": True})
            for message in _lines(sock):
                return message
    except OSError:
        return None
    return None


def stop() -> bool:
    info = status()
    if not info:
        return False
    os.kill(int(info["pid"]), 15)
    return True


def start(idle: float = DEFAULT_IDLE, wait: float = 120.0) -> dict:
    """Start a daemon in the background unless one answers; return its status once it is warm."""
    import subprocess

    info = status()
    if info:
        return info
    subprocess.Popen([sys.executable, "-m", "baker.daemon", "--idle", str(idle)], stdin=subprocess.DEVNULL,
                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
                     close_fds=True)
    deadline = time.monotonic() + wait
    while time.monotonic() < deadline:
        info = status()
        if info:
            return info
        time.sleep(0.1)
    raise RuntimeError("the bake daemon did not start")


# ---------------------------------------------------------------------------------------------------- server


class _Stream:
    """A text stream that forwards writes to the client as one kind of message."""

    def __init__(self, sock: socket.socket, kind: str, tty: bool):
        self.sock, self.kind, self.tty = sock, kind, tty

    def write(self, text: str) -> int:
        if text:
            try:
                _send(self.sock, {self.kind: text})
            except OSError:
                pass  # the client left; the cancel check ends the bake
        return len(text)

    def flush(self) -> None:
        pass

    def isatty(self) -> bool:
        return self.tty


class Daemon:
    def __init__(self, idle: float):
        self.idle = idle
        self.lock = threading.Lock()
        self.last = time.monotonic()
        self.started = time.time()
        self.served = 0

    def serve(self) -> None:
        from .io import keep_loaded_meshes
        from .pipeline import keep_freed_memory, reserve_heap, warm_up

        keep_freed_memory()
        keep_loaded_meshes(MESH_CACHE_BYTES)
        warm_up()  # compile or load every kernel before the socket exists: a client never waits for it
        reserve_heap(HEAP_RESERVE_BYTES)  # nor for the first bake's pages
        path = socket_path()
        os.makedirs(os.path.dirname(path), mode=0o700, exist_ok=True)
        tmp = f"{path}.{os.getpid()}"
        server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        old = os.umask(0o177)
        try:
            server.bind(tmp)
        finally:
            os.umask(old)
        server.listen(8)
        os.replace(tmp, path)  # atomic: a client sees no socket, or a warm one
        server.settimeout(1.0)
        try:
            while time.monotonic() - self.last < self.idle or self.lock.locked():
                try:
                    conn, _ = server.accept()
                except socket.timeout:
                    continue
                threading.Thread(target=self._handle, args=(conn,), daemon=True).start()
        finally:
            server.close()
            try:
                os.unlink(path)
            except OSError:
                pass

    def _handle(self, conn: socket.socket) -> None:
        with conn:
            uid = struct.unpack("3i", conn.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, 12))[1]
            if uid != os.getuid():
                return
            request = next(_lines(conn), None)
            if not request or request.get("protocol") != PROTOCOL:
                return
            if request.get("status"):
                _send(conn, {"pid": os.getpid(), "started": self.started, "served": self.served,
                             "busy": False, "idle_s": self.idle})
                return
            if not self.lock.acquire(blocking=False):
                _send(conn, {"busy": True})
                return
            try:
                _send(conn, {"exit": self._bake(conn, request)})
            except OSError:
                pass
            finally:
                self.served += 1
                self.last = time.monotonic()
                self.lock.release()

    def _bake(self, conn: socket.socket, request: dict) -> int:
        from contextlib import redirect_stderr, redirect_stdout

        from . import cli

        gone = threading.Event()

        def watch():  # the client sends nothing more: readable means it closed
            try:
                conn.recv(1)
            except OSError:
                pass
            gone.set()

        threading.Thread(target=watch, daemon=True).start()
        out, err = _Stream(conn, "out", False), _Stream(conn, "err", bool(request.get("tty")))
        here = os.getcwd()
        try:
            os.chdir(request["cwd"])
            with redirect_stdout(out), redirect_stderr(err):
                try:
                    return cli.main(list(request["argv"]), cancel=gone.is_set)
                except SystemExit as exit_:  # argparse's errors and --help
                    return int(exit_.code or 0) if not isinstance(exit_.code, str) else 2
        finally:
            os.chdir(here)


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m baker.daemon")
    ap.add_argument("--idle", type=float, default=DEFAULT_IDLE, help="exit after this many idle seconds")
    args = ap.parse_args(argv)
    Daemon(args.idle).serve()
    return 0


if __name__ == "__main__":
    sys.exit(main())
