"""The warm bake daemon gives the same files and exit codes as an in-process bake."""
import os
import subprocess
import sys

import pytest

CMD = [sys.executable, "-c", "import sys; from api.cli import main; sys.exit(main())"]


@pytest.fixture
def env(tmp_path):
    env = dict(os.environ, XDG_RUNTIME_DIR=str(tmp_path / "run"), MESHBAKE_DAEMON="1")
    yield env
    subprocess.run([*CMD, "daemon", "stop"], env=env, capture_output=True, timeout=60)


def run(env, *args):
    return subprocess.run([*CMD, *map(str, args)], env=env, capture_output=True, text=True, timeout=300)


def test_daemon_bakes_the_same_files_and_reports_errors(env, meshes, tmp_path):
    spot = meshes / "spot"
    assert "no bake daemon" in run(env, "daemon", "status").stdout
    started = run(env, "daemon", "start", "--idle", "120")
    assert started.returncode == 0 and "running" in started.stdout, started.stderr
    args = [spot / "spot_low.obj", spot / "spot_high.obj", "--size", "128", "--front", "0.06", "--back", "0.06"]
    warm = run(env, "bake", *args, "-o", tmp_path / "warm")
    cold = run(env, "bake", *args, "-o", tmp_path / "cold", "--no-daemon")
    assert warm.returncode == 0 and cold.returncode == 0, warm.stderr + cold.stderr
    assert (tmp_path / "warm" / "normal.png").read_bytes() == (tmp_path / "cold" / "normal.png").read_bytes()
    assert "1 bakes served" in run(env, "daemon", "status").stdout  # the --no-daemon bake did not use it
    bad = run(env, "bake", spot / "spot_low.obj", tmp_path / "missing.obj", "-o", tmp_path / "bad")
    assert bad.returncode == 2 and "missing.obj" in bad.stderr and "Traceback" not in bad.stderr
    relative = run(env, "bake", "spot_low.obj", "spot_high.obj", "-o", tmp_path / "rel", "--size", "32")
    assert relative.returncode == 2  # relative paths resolve against the client's folder, not the daemon's
    inside = subprocess.run([*CMD, "bake", "spot_low.obj", "spot_high.obj", "-o", str(tmp_path / "rel"),
                             "--size", "32"], env=env, cwd=spot, capture_output=True, text=True, timeout=300)
    assert inside.returncode == 0, inside.stderr
    assert run(env, "daemon", "stop").stdout.strip() == "bake daemon stopped"


@pytest.mark.parametrize("how", ["keep", "reuse"])
@pytest.mark.parametrize("where", ["main", "new-thread"])
def test_keep_freed_memory_stops_refaulting_big_arrays(where, how):
    """In a fresh process, after keep_freed_memory a freed 64 MiB array's pages serve the next one: the second
    allocation and write takes (almost) no page faults, where plain glibc unmaps and faults every page again.
    The same when each allocation happens on a thread of its own, as the daemon's bakes do: glibc would give
    each new thread an arena whose heap starts empty. reuse_freed_memory (a one-shot bake's process) does the
    same, but leaves the bands small: it does not mark the heap as kept for a next bake."""
    import subprocess
    import sys

    code = """
import resource, sys, threading
import numpy as np
import baker.pipeline as pipeline
if sys.argv[1] == "keep":
    assert pipeline.keep_freed_memory() and pipeline._heap_kept
elif sys.argv[1] == "reuse":
    assert pipeline.reuse_freed_memory() and not pipeline._heap_kept
faults = []
def once():
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    a = np.empty(64 << 20, np.uint8)
    a.fill(1)
    del a
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
for _ in range(3):
    if sys.argv[2] == "main":
        once()
    else:
        t = threading.Thread(target=once)
        t.start()
        t.join()
print(faults[-1])
"""
    plain, kept = (int(subprocess.run([sys.executable, "-c", code, mode, where], capture_output=True, text=True,
                                      check=True).stdout) for mode in ("plain", how))
    assert kept < 100 and plain > 10 * max(kept, 1), (plain, kept)


def test_every_name_of_the_interpreter_finds_the_same_daemon(tmp_path):
    """The console script starts python3 and `python -m` often python: both must reach one daemon."""
    folder = os.path.join(sys.prefix, "bin")
    names = [os.path.join(folder, n) for n in ("python", "python3", f"python3.{sys.version_info.minor}")]
    names = [n for n in names if os.path.exists(n)]
    if len(names) < 2:
        pytest.skip(f"{folder} holds one name of the interpreter")
    env = dict(os.environ, XDG_RUNTIME_DIR=str(tmp_path))
    code = "from baker.daemon import socket_path; print(socket_path())"
    paths = {subprocess.run([n, "-c", code], env=env, capture_output=True, text=True, check=True).stdout for n in names}
    assert len(paths) == 1, paths


def test_a_reserved_heap_serves_the_first_big_arrays_without_faults():
    """reserve_heap faults the pages in at once: a later 48 MiB array written whole takes (almost) no faults,
    where without the reserve it takes one per page. Where the heap is not kept, it does nothing. (Transparent
    huge pages off, so that a fault is one 4 KiB page: numpy asks for huge pages on big arrays, numba does not.)"""
    code = """
import ctypes, resource, sys
import numpy as np
import baker.pipeline as pipeline
ctypes.CDLL("libc.so.6").prctl(41, 1, 0, 0, 0)  # PR_SET_THP_DISABLE
assert not pipeline.reserve_heap(64 << 20)  # heap not kept yet
assert pipeline.keep_freed_memory()
if sys.argv[1] == "reserve":
    assert pipeline.reserve_heap(64 << 20)
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
a = np.empty(48 << 20, np.uint8)
a.fill(1)
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""
    plain, reserved = (int(subprocess.run([sys.executable, "-c", code, mode], capture_output=True, text=True,
                                          check=True).stdout) for mode in ("plain", "reserve"))
    assert reserved < 100 and plain > (48 << 20) // 4096 // 2, (plain, reserved)
