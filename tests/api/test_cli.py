"""The meshbake command: `bake` delegates to the baker's CLI without loading the web stack; `serve` reads its
options from flags and MESHBAKE_ variables."""
import os
import subprocess
import sys

from tests.conftest import MESHES, ROOT

HEAVY = ("fastapi", "uvicorn", "sqlalchemy", "starlette", "service")


def run(code: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300,
                          env={**os.environ, **(env or {})})


def test_bake_runs_the_baker_cli_without_the_web_stack(tmp_path):
    spot = MESHES / "spot"
    code = f"""
import sys
from api.cli import main
rc = main(["bake", {str(spot / 'spot_low.obj')!r}, {str(spot / 'spot_high.obj')!r}, "-o", {str(tmp_path)!r},
           "--size", "32", "--front", "0.06", "--back", "0.06"])
print("LOADED", [m for m in {HEAVY!r} if m in sys.modules])
sys.exit(rc)
"""
    p = run(code)
    assert p.returncode == 0, p.stderr
    assert "LOADED []" in p.stdout
    assert (tmp_path / "normal.png").is_file() and (tmp_path / "report.json").is_file()


def test_bad_bake_input_exits_2():
    p = run("import sys; from api.cli import main; sys.exit(main(['bake', 'missing_low.obj', 'missing_high.obj', "
            "'-o', '/tmp/x']))")
    assert p.returncode == 2, (p.stdout, p.stderr)


def test_serve_reports_a_bad_environment_variable_by_name():
    p = run("import sys; from api.cli import main; sys.exit(main(['serve']))", env={"MESHBAKE_WORKERS": "many"})
    assert p.returncode == 2
    assert "MESHBAKE_WORKERS" in p.stderr


def test_flags_win_over_the_environment(monkeypatch, tmp_path):
    from service.config import ServiceConfig

    monkeypatch.setenv("MESHBAKE_WORKERS", "3")
    monkeypatch.setenv("MESHBAKE_API_KEYS", "a, b,,c ")
    monkeypatch.setenv("MESHBAKE_MAX_MAP_SIZE", "4096")
    config = ServiceConfig(workers=2, data=tmp_path)
    assert config.workers == 2 and config.api_keys == ["a", "b", "c"] and config.max_map_size == 4096
    assert config.threads_per_worker(cores=16) == 8 and config.threads_per_worker(cores=1) == 1
    assert config.resolved_database_url == f"sqlite:///{tmp_path.resolve() / 'meshbake.db'}"


def test_only_the_commands_own_process_bakes_as_a_one_shot(monkeypatch):
    """The console script (main() reading sys.argv) tells the baker's CLI that its process exists for one bake,
    so it takes the one-shot heap settings; a caller that passes its own argv (a test, an embedding program)
    keeps its process as it is."""
    import baker.cli
    from api.cli import main

    seen = []
    monkeypatch.setattr(baker.cli, "run", lambda args, cancel=None, one_shot=False: seen.append(one_shot) or 0)
    monkeypatch.setenv("MESHBAKE_DAEMON", "0")
    argv = ["bake", "low.obj", "high.obj", "-o", "out"]
    monkeypatch.setattr(sys, "argv", ["meshbake", *argv])
    assert main() == 0
    assert main(argv) == 0
    assert seen == [True, False]
