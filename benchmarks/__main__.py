"""`make bench`: the project's measuring tool.

Runs whole `meshbake bake` commands (process start, imports, mesh loading and encoding included) on fixed pairs,
reports the median wall time of several runs, the peak RSS and rays per second, and the stage profile of the
last run. With --vs-blender PYTHON (a virtual environment's python that has bpy 5.0.1), Blender bakes the same
pair in the same run, as many times as ours, each of its runs right after one of ours, and the ratio of the
medians is printed. Results go to bench-results/<timestamp>.json and are compared with the previous file there.

Each case is timed twice: cold (a fresh process) and warm (the same command served by `meshbake daemon`).

usage: python -m benchmarks [--quick] [--big] [--runs N] [--only NAME ...] [--no-daemon] [--vs-blender PYTHON]
                            [--busy N]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
SPOT = SHARED / "meshes" / "spot"
RESULTS = ROOT / "bench-results"
DATA = RESULTS / "data"

# name, low, high, size, extra CLI options, Blender options (front = back = D ⇒ --extrusion D --max-ray 2D)
SPOT_RAYS = ["--front", "0.06", "--back", "0.06"]
SPHERE_RAYS = ["--front", "0.07", "--back", "0.07"]


def cases(quick: bool):
    spot = (str(SPOT / "spot_low.obj"), str(SPOT / "spot_high.obj"))
    out = [
        ("spot-1024", *spot, 1024, SPOT_RAYS, 0.06),
        ("spot-2048", *spot, 2048, SPOT_RAYS, 0.06),
        ("spot-2048-16spp", *spot, 2048, SPOT_RAYS + ["--samples", "16"], 0.06),
        ("spot-2048-nearest", *spot, 2048, SPOT_RAYS + ["--rays", "nearest"], 0.06),
        ("spot-4096", *spot, 4096, SPOT_RAYS, 0.06),
    ]
    for sub in (6,) if quick else (6, 8):
        low, high = sphere_pair(sub)
        out.append((f"sphere{sub}-2048", low, high, 2048, SPHERE_RAYS + ["--space", "object"], 0.07))
    if not quick:
        low, high = sphere_pair(8)
        out.append(("sphere8-4096", low, high, 4096, SPHERE_RAYS + ["--space", "object"], 0.07))
        # AO alone, 64 rays per texel (Blender: an AO bake at 64 samples, about 20 s at 1024² for 124k -> 3k)
        out.append(("sphere8-ao-1024", low, high, 1024,
                    SPHERE_RAYS + ["--space", "object", "--maps", "ao", "--ao-rays", "64"], 0.07))
    return out


def big_cases():
    """Memory cases, run with --big: 8192² with normal, AO and height from the 1.3M-triangle sphere."""
    low, high = sphere_pair(8)
    return [("sphere8-8192-normal-ao-height", low, high, 8192,
             SPHERE_RAYS + ["--space", "object", "--maps", "normal,ao,height", "--ao-rays", "16"], 0.07)]


def sphere_pair(sub: int) -> tuple[str, str]:
    """The bumpy sphere of shared/tools, generated once into bench-results/data."""
    folder = DATA / f"sphere{sub}"
    if not (folder / "sphere_high.obj").exists():
        folder.mkdir(parents=True, exist_ok=True)
        subprocess.run([sys.executable, str(SHARED / "tools" / "make_sphere_pair.py"), str(folder), str(sub)],
                       check=True, stdout=subprocess.DEVNULL)
    return str(folder / "sphere_low.obj"), str(folder / "sphere_high.obj")


def run_measured(cmd: list[str]) -> tuple[float, str]:
    """(wall seconds, stdout) of one child process."""
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stderr.decode()[-2000:]}")
    return wall, proc.stdout.decode()


def meshbake(low, high, outdir, size, extra) -> list[str]:
    return [sys.executable, "-m", "baker.cli", low, high, "-o", outdir, "--size", str(size), "--json", *extra]


def bench_case(name, low, high, size, extra, distance, runs, blender, daemon_env):
    """One case: `runs` rounds, each one cold run of ours, one warm run (with daemon_env) and one of Blender's, in
    that order. Interleaved, so that a neighbour's load on this shared machine falls on both sides of a ratio: run
    one after the other, all of ours then all of Blender's, one ratio once took a loaded minute on one side only
    (Spot 2048² warm: 0.615 s of ours against a quick Blender, 4.51×, and 6.67× in the next run)."""
    with tempfile.TemporaryDirectory() as tmp:
        # One run to fill numba's cache, not counted.
        run_measured(meshbake(low, high, tmp, size, extra))
        warm_cmd = [sys.executable, "-c", "import sys; from api.cli import main; sys.exit(main())", "bake",
                    *meshbake(low, high, tmp, size, extra)[3:]]
        blender_cmd = _blender_command(blender, low, high, tmp, size, extra, distance) if blender else None
        walls, warm, times, rss, report = [], [], [], 0, None
        for _ in range(runs):
            wall, out = run_measured(_isolated(meshbake(low, high, tmp, size, extra)))
            walls.append(wall)
            rss = max(rss, _peak_from(out))
            report = json.loads(out[out.index("{"):out.rindex("}") + 1])
            if daemon_env is not None:  # the same command, served by a warm `meshbake daemon`
                t0 = time.perf_counter()
                subprocess.run(warm_cmd, check=True, capture_output=True, env=daemon_env)
                warm.append(time.perf_counter() - t0)
            if blender_cmd:
                # As many runs as ours, and their median: on a shared machine one Blender run moved by up to 70%
                # (Spot 2048²: 3.13 s and 5.44 s on the same day), which a single run would put into every ratio.
                _, out = run_measured(blender_cmd)
                line = [ln for ln in out.splitlines() if ln.startswith("{")][-1]
                times.append(json.loads(line)["bake_s"])
        row = {"case": name, "size": size, "options": extra, "runs": runs,
               "median_s": round(statistics.median(walls), 4), "min_s": round(min(walls), 4),
               "runs_s": [round(w, 4) for w in walls],
               "warm_median_s": round(statistics.median(warm), 4) if warm else None,
               "warm_runs_s": [round(w, 4) for w in warm],
               "peak_rss_mib": rss, "rays": report["rays"]["cast"],
               "rays_per_s": round(report["rays"]["cast"] / max(_cast_s(report), 1e-9)),
               "stages": {s["stage"]: s["self_s"] for s in report["stages"]}}
        if times:
            row["blender_runs_s"] = times
            row["blender_bake_s"] = round(statistics.median(times), 4)
            row["speedup_vs_blender"] = round(row["blender_bake_s"] / row["median_s"], 2)
            if warm:
                row["warm_speedup_vs_blender"] = round(row["blender_bake_s"] / row["warm_median_s"], 2)
        return row


def _blender_command(blender, low, high, tmp, size, extra, distance) -> list[str]:
    """Blender's bake of the same pair, as shared/tools/blender_bake.py takes it."""
    space = "OBJECT" if "object" in extra else "TANGENT"
    cmd = [blender, str(SHARED / "tools" / "blender_bake.py"), low, high, os.path.join(tmp, "b.exr"),
           "--size", str(size), "--space", space, "--extrusion", str(distance),
           "--max-ray", str(2 * distance), "--margin", "16"]
    if "--samples" in extra:
        cmd += ["--samples", extra[extra.index("--samples") + 1]]
    if "--maps" in extra and extra[extra.index("--maps") + 1] == "ao":  # compare AO with Blender's AO
        cmd += ["--type", "AO", "--samples", extra[extra.index("--ao-rays") + 1]]
    return cmd


def _isolated(cmd):
    """Run the command under a tiny wrapper that prints its own peak RSS, so runs don't mix."""
    code = ("import resource, runpy, sys; "
            "import atexit; atexit.register(lambda: print('PEAK_RSS_KB', "
            "resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)); runpy.run_module('baker.cli', run_name='__main__')")
    return [cmd[0], "-c", code, *cmd[3:]]


def _peak_from(out: str) -> int:
    for line in out.splitlines():
        if line.startswith("PEAK_RSS_KB"):
            return int(line.split()[1]) // 1024
    return 0


def _stage(report, name):
    return sum(s["self_s"] for s in report["stages"] if s["stage"] == name)


def _cast_s(report):
    """The cast's seconds, by either backend (without building the grid or the pairs)."""
    return _stage(report, "RayCastVoxelGrid") + _stage(report, "RayCastFootprint")


COLD_START = r"""
import json, sys, time
t0 = time.perf_counter()
from numba.core import dispatcher
loads = []
plain = dispatcher.Dispatcher.compile
def timed(self, sig):  # every first call of a kernel in this process: a load from the cache (or a compile)
    start = time.perf_counter()
    try:
        return plain(self, sig)
    finally:
        loads.append(time.perf_counter() - start)
dispatcher.Dispatcher.compile = timed
from baker.pipeline import bake_files
from baker.settings import BakeSettings
imported = time.perf_counter()
low, high, out = sys.argv[1:4]
bake_files(low, high, out, BakeSettings(size=256, front=0.06, back=0.06))
first = time.perf_counter()
bake_files(low, high, out, BakeSettings(size=256, front=0.06, back=0.06))
print(json.dumps({"imports_s": imported - t0, "kernel_loads": len(loads), "kernel_load_s": sum(loads),
                  "first_bake_s": first - imported, "second_bake_s": time.perf_counter() - first}))
"""


def cold_start(runs: int) -> dict:
    """A fresh process with a populated kernel cache: imports, loading the kernels (numba's first-dispatch
    set-up included), and a 256² Spot bake, first and second in the process (the second is warm)."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-c", COLD_START, str(SPOT / "spot_low.obj"), str(SPOT / "spot_high.obj"), tmp]
        run_measured(cmd)  # fills the cache, not counted
        for _ in range(runs):
            rows.append(json.loads(run_measured(cmd)[1].strip().splitlines()[-1]))
    return {k: round(statistics.median(r[k] for r in rows), 4) for k in rows[0]}


# The performance issue's acceptance bounds: (case, at least this many times faster than Blender's bake call).
SPEED_TARGETS = [("spot-2048", 5), ("spot-4096", 10), ("sphere8-2048", 5)]
SAMPLES_BOUND = 4  # 16 samples per texel cost at most this many times one sample
MEMORY_TARGETS = [("sphere8-4096", 2048)]  # peak RSS below this many MiB


def acceptance(by_case: dict) -> list[str]:
    """One line per acceptance bound whose cases ran: the measured ratios, cold and warm, against the bound."""
    def verdict(ok):
        return "met" if ok else "not met"

    lines = []
    for case, bound in SPEED_TARGETS:
        row = by_case.get(case)
        if row and row.get("speedup_vs_blender"):
            cold, warm = row["speedup_vs_blender"], row.get("warm_speedup_vs_blender")
            met = [name for name, ratio in (("cold", cold), ("warm", warm)) if ratio and ratio >= bound]
            lines.append(f"target {case}: at least {bound}x Blender: cold {cold}x" + (f", warm {warm}x" if warm else "")
                         + (f" (met {' and '.join(met)})" if met else " (not met)"))
    one, sixteen = by_case.get("spot-2048"), by_case.get("spot-2048-16spp")
    if one and sixteen:
        cold = sixteen["median_s"] / one["median_s"]
        warm = (sixteen["warm_median_s"] / one["warm_median_s"] if one["warm_median_s"] and sixteen["warm_median_s"]
                else None)
        met = [name for name, ratio in (("cold", cold), ("warm", warm)) if ratio and ratio <= SAMPLES_BOUND]
        lines.append(f"target 16 samples: at most {SAMPLES_BOUND}x one sample: cold {cold:.2f}x"
                     + (f", warm {warm:.2f}x" if warm else "") + (f" (met {' and '.join(met)})" if met else " (not met)"))
    for case, mib in MEMORY_TARGETS:
        row = by_case.get(case)
        if row:
            lines.append(f"target {case}: peak below {mib} MiB: {row['peak_rss_mib']} MiB "
                         f"({verdict(row['peak_rss_mib'] < mib)})")
    return lines


def cpu_model() -> str:
    """The CPU's model name: this machine kind has run on Intel Xeons and AMD EPYCs, and their figures differ
    more than most changes do, so each result file says which one measured it."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    import platform

    return platform.processor() or platform.machine() or "unknown"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks")
    ap.add_argument("--quick", action="store_true", help="skip the 1.3M-triangle sphere")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--only", nargs="*", help="case names to run")
    ap.add_argument("--vs-blender", metavar="PYTHON", help="python of a virtual environment with bpy 5.0.1")
    ap.add_argument("--no-daemon", action="store_true", help="skip the runs served by a warm bake daemon")
    ap.add_argument("--big", action="store_true", help="also run the 8192² memory case")
    ap.add_argument("--busy", type=int, default=0, metavar="N",
                    help="run N busy processes beside the whole benchmark (ours and Blender's runs alike): a shared "
                         "machine's neighbours, on purpose")
    args = ap.parse_args(argv)
    if args.busy < 0:
        ap.error("--busy must be 0 or more")
    # Byte-code for our own modules, as `pip install` writes it: where PYTHONDONTWRITEBYTECODE is set, each cold
    # command would otherwise compile 26 modules from source (measured: 0.1 s), which no installed copy does.
    import compileall
    import re

    for package in ("baker", "api", "service"):
        compileall.compile_dir(str(ROOT / package), quiet=1, rx=re.compile("node_modules"))
    cpu = cpu_model()
    print(f"cpu: {cpu}, {os.cpu_count()} threads" + (f", busy processes beside: {args.busy}" if args.busy else ""),
          flush=True)
    # Runs that missed the 5x bound came on a loaded machine (our warm Spot 2048² 0.62 s against 0.42 quiet,
    # Blender's 2.50 against 2.43). One busy process on 2 cores reproduces such a load: see baker/__init__.py.
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.busy)]
    try:
        return _run(args, cpu)
    finally:
        for proc in busy:
            proc.kill()
            proc.wait()


def _run(args, cpu: str) -> int:
    rows = []
    daemon_env = None
    if not args.no_daemon:
        daemon_env = dict(os.environ, XDG_RUNTIME_DIR=tempfile.mkdtemp(prefix="meshbake-bench-"),
                          MESHBAKE_DAEMON="1")
        subprocess.run([sys.executable, "-c", "import sys; from api.cli import main; sys.exit(main())", "daemon",
                        "start", "--idle", "600"], check=True, env=daemon_env, capture_output=True)
    cold = None if args.only else cold_start(args.runs)
    if cold:
        print(f"cold start (fresh process, kernels cached): imports {cold['imports_s']:.3f} s, "
              f"{cold['kernel_loads']:.0f} kernel loads {cold['kernel_load_s']:.3f} s, first 256² bake "
              f"{cold['first_bake_s']:.3f} s, second {cold['second_bake_s']:.3f} s", flush=True)
    try:
        for case in cases(args.quick) + (big_cases() if args.big else []):
            if args.only and case[0] not in args.only:
                continue
            row = bench_case(*case, args.runs, args.vs_blender, daemon_env)
            rows.append(row)
            ratio = ""
            if args.vs_blender:
                warm_ratio = f", warm {row['warm_speedup_vs_blender']}x" if row.get("warm_speedup_vs_blender") else ""
                ratio = f"  {row['speedup_vs_blender']}x{warm_ratio} vs Blender {row['blender_bake_s']} s"
            warm = f"  warm {row['warm_median_s']:6.3f} s" if row["warm_median_s"] else ""
            print(f"{row['case']:<30} {row['median_s']:8.3f} s{warm}  peak {row['peak_rss_mib']:5d} MiB  "
                  f"{row['rays_per_s'] / 1e6:6.1f} Mrays/s{ratio}", flush=True)
            print("    " + "  ".join(f"{k} {v:.3f}" for k, v in row["stages"].items()), flush=True)
    finally:
        if daemon_env is not None:
            subprocess.run([sys.executable, "-c", "import sys; from api.cli import main; sys.exit(main())",
                            "daemon", "stop"], env=daemon_env, capture_output=True)
    by_case = {r["case"]: r for r in rows}
    for line in acceptance(by_case):
        print(line)
    RESULTS.mkdir(exist_ok=True)
    previous = sorted(RESULTS.glob("bench-*.json"))
    path = RESULTS / time.strftime("bench-%Y%m%d-%H%M%S.json")
    path.write_text(json.dumps({"machine": os.uname().nodename, "cpu": cpu, "cpus": os.cpu_count(),
                                "busy": args.busy, "cold_start": cold, "rows": rows}, indent=2))
    if previous:
        last = json.loads(previous[-1].read_text())
        old = {r["case"]: r for r in last["rows"]}
        if last.get("cpu") != cpu:
            which = f"came from another CPU ({last['cpu']})" if "cpu" in last else "do not name their CPU"
            print(f"the last results ({previous[-1].name}) {which}: compare ratios against Blender, not times")
        if last.get("busy", 0) != args.busy:
            print(f"the last results ({previous[-1].name}) ran beside {last.get('busy', 0)} busy processes, these "
                  f"beside {args.busy}: compare ratios against Blender, not times")
        for r in rows:
            if r["case"] in old:
                print(f"{r['case']:<20} {old[r['case']]['median_s']:.3f} s → {r['median_s']:.3f} s "
                      f"({previous[-1].name})")
    print(f"results: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
