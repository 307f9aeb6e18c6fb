"""Time from POST to succeeded for the Spot pair at 1024² on a warm service, against the same bake through the CLI.

    python benchmarks/service_bench.py [--runs 5] [--size 1024]

Starts `meshbake serve` (one worker, all cores) on a free port with a fresh data folder, waits until it is warm,
bakes once to settle, then times RUNS submissions (each with its own seed, so none is a cache hit: the seed only
changes the cache key of a normal-only bake) from the POST until the SSE stream says succeeded. Then times RUNS
runs of `meshbake bake` on the same pair as whole processes (start, imports, kernel cache load, bake, encode).
Prints medians and writes bench-results/service_bench.json.
"""
from __future__ import annotations

import argparse
import io
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SPOT = ROOT.parent / "shared" / "meshes" / "spot"
sys.path.insert(0, str(ROOT))

from tests.api.server import Server, sse_events, submit  # noqa: E402  (the same harness the tests use)


def spot_zip() -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for name in ("spot_high.obj", "spot_high.mtl", "spot_texture.png"):
            zf.write(SPOT / name, name)
    return buf.getvalue()


def bench_service(runs: int, size: int, tmp: Path) -> dict:
    os.environ.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".numba-cache"))
    server = Server(tmp / "data")
    t0 = time.perf_counter()
    server.start()
    ready_s = time.perf_counter() - t0
    low = ("spot_low.obj", (SPOT / "spot_low.obj").read_bytes())
    high = ("spot_high.zip", spot_zip())
    settings = {"size": size, "space": "tangent", "front": 0.06, "back": 0.06}
    times, bake_s = [], []
    try:
        with server.client() as c:
            for seed in range(runs + 1):
                t = time.perf_counter()
                job = submit(c, low, high, {**settings, "seed": seed}).json()
                events = sse_events(c, job["id"])
                elapsed = time.perf_counter() - t
                assert events[-1]["data"]["status"] == "succeeded", events[-1]
                if seed:  # the first bake settles the worker
                    times.append(elapsed)
                    bake_s.append(c.get(f"/v1/bakes/{job['id']}").json()["report"]["total_s"])
            t = time.perf_counter()
            hit = submit(c, low, high, {**settings, "seed": 1}).json()
            cache_s = time.perf_counter() - t
            assert hit["report"]["cache_hit"] is True
    finally:
        server.stop()
    return {"post_to_succeeded_s": times, "median_s": statistics.median(times), "baker_total_s": bake_s,
            "cache_hit_post_s": cache_s, "start_to_ready_s": ready_s}


def bench_cli(runs: int, size: int, tmp: Path) -> dict:
    cmd = [sys.executable, "-m", "api.cli", "bake", str(SPOT / "spot_low.obj"), str(SPOT / "spot_high.obj"),
           "-o", str(tmp / "cli-out"), "--size", str(size), "--space", "tangent", "--front", "0.06",
           "--back", "0.06"]
    env = {**os.environ, "NUMBA_CACHE_DIR": os.environ.get("NUMBA_CACHE_DIR", str(ROOT / ".numba-cache"))}
    subprocess.run(cmd, cwd=ROOT, env=env, check=True, capture_output=True)  # fills the kernel cache
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        subprocess.run(cmd, cwd=ROOT, env=env, check=True, capture_output=True)
        times.append(time.perf_counter() - t)
    return {"wall_s": times, "median_s": statistics.median(times)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--size", type=int, default=1024)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        service = bench_service(args.runs, args.size, tmp)
        cli = bench_cli(args.runs, args.size, tmp)
    result = {"machine": {"cpu_count": len(os.sched_getaffinity(0)), "platform": platform.platform(),
                          "python": platform.python_version()},
              "size": args.size, "runs": args.runs, "service": service, "cli": cli,
              "ratio_cli_over_service": cli["median_s"] / service["median_s"]}
    out = ROOT / "bench-results"
    out.mkdir(exist_ok=True)
    (out / "service_bench.json").write_text(json.dumps(result, indent=2))
    print(f"Spot {args.size}² tangent, {args.runs} runs, {result['machine']['cpu_count']} cores")
    print(f"  service, warm: POST -> succeeded  median {service['median_s']:.3f} s "
          f"(baker's own total {statistics.median(service['baker_total_s']):.3f} s)")
    print(f"  service, cache hit: POST -> 202 succeeded  {service['cache_hit_post_s']:.3f} s")
    print(f"  CLI (meshbake bake, whole process)   median {cli['median_s']:.3f} s")
    print(f"  service start to ready: {service['start_to_ready_s']:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
