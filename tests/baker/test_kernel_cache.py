"""The kernel cache folder follows every source file of the package, not only a kernel's own (numba's rule)."""
import os
import subprocess
import sys

import pytest

from baker import _kernel_cache_dir


def test_cache_folder_changes_with_any_source_file(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "io").mkdir(parents=True)
    (pkg / "raycast.py").write_text("def f(): return 1\n")
    (pkg / "io" / "obj.py").write_text("x = 1\n")
    (pkg / "notes.txt").write_text("not source")
    first = _kernel_cache_dir("/cache", str(pkg))
    assert os.path.dirname(first) == "/cache" and os.path.basename(first).startswith("src-")
    (pkg / "notes.txt").write_text("changed, but not source")
    assert _kernel_cache_dir("/cache", str(pkg)) == first
    (pkg / "io" / "obj.py").write_text("x = 2\n")  # same size, other content, in a subfolder
    second = _kernel_cache_dir("/cache", str(pkg))
    assert second != first
    assert _kernel_cache_dir(second, str(pkg)) == second  # a child process keeps its parent's folder


def test_numba_uses_the_folder_and_children_keep_it(tmp_path):
    code = "import baker, numba, os; print(os.environ['NUMBA_CACHE_DIR']); print(numba.config.CACHE_DIR)"
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    folder, numba_folder = out.stdout.split()
    assert os.path.dirname(folder) == str(tmp_path) and folder == numba_folder
    env["NUMBA_CACHE_DIR"] = folder
    again = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert again.stdout.split() == [folder, folder]


def _libgomp_spincount(env: dict) -> str:
    """GOMP_SPINCOUNT as libgomp itself took it, when a baker kernel first loaded it (OMP_DISPLAY_ENV)."""
    code = ("import numpy as np; from baker.fill import pad; "
            "pad(np.zeros((64, 64, 3), np.float32), np.eye(64, dtype=bool), 2)")
    out = subprocess.run([sys.executable, "-c", code], env={**env, "OMP_DISPLAY_ENV": "VERBOSE"},
                         capture_output=True, text=True, check=True)
    lines = [ln for ln in out.stderr.splitlines() if ln.strip().startswith("GOMP_SPINCOUNT")]
    if not lines:
        pytest.skip("numba's threading layer here is not GNU OpenMP")
    return lines[0].split("=", 1)[1].strip().strip("'")


def test_openmp_threads_spin_briefly_unless_the_user_says():
    env = {k: v for k, v in os.environ.items() if k not in ("GOMP_SPINCOUNT", "OMP_WAIT_POLICY")}
    assert _libgomp_spincount(env) == "1000"  # libgomp's own default is 300000
    assert _libgomp_spincount({**env, "GOMP_SPINCOUNT": "20000"}) == "20000"
