"""Load: 100 small bakes submitted at once by 20 concurrent clients all succeed, while GET /v1/bakes/{id} is timed
(p50 and p99 are printed in the session summary and written to tests/artifacts, not asserted) and the server's
memory is sampled (asserted to stay within a bound). Loopback only; every loop is bounded in count and time."""
from __future__ import annotations

import json
import statistics
import threading
import time
from pathlib import Path

import httpx

from . import tally
from .conftest import HIGH_OBJ, KEYS, LOW_OBJ, SMALL

CLIENTS, BAKES = 20, 100
DEADLINE = 480  # seconds for the whole load, a bound on every loop below


def rss_tree(pid: int) -> dict[int, int]:
    """RSS in bytes of pid and its children (the API process and its workers)."""
    out = {}
    pids = [pid]
    try:
        pids += [int(p) for p in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        pass
    for p in pids:
        try:
            for line in Path(f"/proc/{p}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    out[p] = int(line.split()[1]) * 1024
        except OSError:
            continue
    return out


def test_100_bakes_from_20_clients(hostile_server):
    url, pid = hostile_server.url, hostile_server.proc.pid
    stop = time.monotonic() + DEADLINE
    latencies: list[float] = []
    results: dict[str, str] = {}
    errors: list[str] = []
    lock = threading.Lock()
    rss_samples: list[tuple[int, int]] = []  # (API process, workers together)
    done = threading.Event()

    def sample_memory():
        while not done.is_set() and time.monotonic() < stop:
            tree = rss_tree(pid)
            rss_samples.append((tree.get(pid, 0), sum(v for k, v in tree.items() if k != pid)))
            done.wait(0.25)

    def client(n: int):
        mine = []
        with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {KEYS[0]}"}, timeout=60) as c:
            for k in range(BAKES // CLIENTS):
                seed = 50_000 + n * 100 + k
                r = c.post("/v1/bakes", files={"low": ("low.obj", LOW_OBJ), "high": ("high.obj", HIGH_OBJ)},
                           data={"settings": json.dumps({**SMALL, "seed": seed})})
                if r.status_code != 202:
                    with lock:
                        errors.append(f"submit {r.status_code}: {r.text[:200]}")
                    continue
                mine.append(r.json()["id"])
            pending = set(mine)
            while pending and time.monotonic() < stop:
                for job_id in list(pending):
                    t0 = time.perf_counter()
                    r = c.get(f"/v1/bakes/{job_id}")
                    dt = time.perf_counter() - t0
                    with lock:
                        latencies.append(dt)
                    status = r.json().get("status") if r.status_code == 200 else f"http {r.status_code}"
                    if status in ("succeeded", "failed", "canceled") or status.startswith("http"):
                        pending.discard(job_id)
                        with lock:
                            results[job_id] = status
                time.sleep(0.2)
            with lock:
                results.update({j: "unfinished" for j in pending})

    before = rss_tree(pid)
    memory = threading.Thread(target=sample_memory, daemon=True)
    memory.start()
    t0 = time.monotonic()
    threads = [threading.Thread(target=client, args=(n,), daemon=True) for n in range(CLIENTS)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(max(1.0, stop - time.monotonic()))
    wall = time.monotonic() - t0
    done.set()
    memory.join(2)

    lat = sorted(latencies)
    p50 = statistics.median(lat) if lat else float("nan")
    p99 = lat[min(len(lat) - 1, int(0.99 * len(lat)))] if lat else float("nan")
    api_peak = max(a for a, _ in rss_samples) if rss_samples else 0
    workers_peak = max(w for _, w in rss_samples) if rss_samples else 0
    api_before = before.get(pid, 0)
    figures = {"bakes": len(results), "succeeded": sum(s == "succeeded" for s in results.values()),
               "wall_s": round(wall, 1), "gets": len(lat), "get_p50_ms": round(p50 * 1000, 1),
               "get_p99_ms": round(p99 * 1000, 1), "api_rss_before_mb": round(api_before / 2**20),
               "api_rss_peak_mb": round(api_peak / 2**20), "workers_rss_peak_mb": round(workers_peak / 2**20)}
    tally.figure("load (100 bakes, 20 clients)", figures)
    print("load:", figures)
    assert not errors, errors[:5]
    assert len(results) == BAKES and all(s == "succeeded" for s in results.values()), \
        {s: list(results.values()).count(s) for s in set(results.values())}
    for _ in range(BAKES):
        tally.record("load", "bake succeeded under load")
    # Bounded memory: the API process grows by less than 300 MB over 100 submissions and their polling.
    assert api_peak - api_before < 300 * 2**20, figures
