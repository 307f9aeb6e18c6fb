"""Throughput of distributed mode, in bakes per minute, with 1 and with 2 `meshbake worker` processes.

    python benchmarks/distributed_bench.py [--bakes 16] [--size 256] [--workers 1 2]

For each worker count, starts the compose commands as local processes (tests/distributed's harness): one API and
N workers (their cores split: MESHBAKE_THREADS = cores / N) on this machine's PostgreSQL (a fresh schema) and
Redis (a fresh namespace), with files in S3 on loopback (moto's server). Waits until every worker is warm, bakes
one job to settle, then submits BAKES bakes of the Spot pair at once (each with its own seed, so none is a cache
hit) and times from the first POST until the last one has succeeded. Prints bakes per minute and writes
bench-results/distributed_bench.json. Needs PostgreSQL and Redis running, and the dev extra installed.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import secrets
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.api.server import free_port, submit, wait_status  # noqa: E402  (the tests' harness)
from tests.distributed.conftest import PG_DSN, PG_URL, REDIS_URL, S3_ENV, Stack  # noqa: E402

SPOT = ROOT.parent / "shared" / "meshes" / "spot"


def run(workers: int, bakes: int, size: int, tmp: Path, endpoint: str) -> dict:
    import boto3
    import psycopg
    import redis

    schema, namespace, bucket = ("mbb_" + secrets.token_hex(5), "mbb-" + secrets.token_hex(5),
                                 "mbb-" + secrets.token_hex(5))
    boto3.client("s3", endpoint_url=endpoint, **{k.lower(): v for k, v in S3_ENV.items()
                                                  if k != "AWS_DEFAULT_REGION"},
                 region_name="us-east-1").create_bucket(Bucket=bucket)
    with psycopg.connect(PG_DSN, autocommit=True) as conn:
        conn.execute(f"CREATE SCHEMA {schema}")
    cores = len(os.sched_getaffinity(0))
    stack = Stack(tmp / f"w{workers}", database_url=f"{PG_URL}?options=-csearch_path%3D{schema}",
                  queue_url=REDIS_URL, namespace=namespace, storage=f"s3://{bucket}/bench", s3_endpoint=endpoint,
                  extra={"MESHBAKE_LEASE_SECONDS": "30", "MESHBAKE_RECONCILE_INTERVAL": "5"})
    low = ("spot_low.obj", (SPOT / "spot_low.obj").read_bytes())
    high = ("spot_high.obj", (SPOT / "spot_high.obj").read_bytes())
    settings = {"size": size, "front": 0.06, "back": 0.06}
    try:
        (tmp / f"w{workers}").mkdir(parents=True, exist_ok=True)
        api = stack.api()
        for i in range(workers):
            stack.worker(f"worker-{i}", env={"MESHBAKE_THREADS": str(max(1, cores // workers))})
        stack.wait_warm(api, workers)
        with api.client() as c:
            first = submit(c, low, high, {**settings, "seed": 10_000}).json()
            assert wait_status(c, first["id"])["status"] == "succeeded"
            t0 = time.perf_counter()
            ids = [submit(c, low, high, {**settings, "seed": i}).json()["id"] for i in range(bakes)]
            done = [wait_status(c, i, timeout=3600) for i in ids]
            seconds = time.perf_counter() - t0
        assert all(j["status"] == "succeeded" for j in done), [j["status"] for j in done]
        per_bake = sorted(j["report"]["service_seconds"] for j in done)
        return {"workers": workers, "threads_per_worker": max(1, cores // workers), "bakes": bakes, "size": size,
                "seconds": round(seconds, 2), "bakes_per_minute": round(bakes / seconds * 60, 1),
                "median_bake_seconds": per_bake[len(per_bake) // 2]}
    finally:
        stack.stop()
        with psycopg.connect(PG_DSN, autocommit=True) as conn:
            conn.execute(f"DROP SCHEMA {schema} CASCADE")
        client = redis.Redis.from_url(REDIS_URL)
        keys = list(client.scan_iter(match=f"{namespace}:*"))
        if keys:
            client.delete(*keys)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python benchmarks/distributed_bench.py")
    ap.add_argument("--bakes", type=int, default=16)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = ap.parse_args(argv)
    os.environ.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".numba-cache"))
    for k, v in S3_ENV.items():
        os.environ.setdefault(k, v)
    from moto.server import ThreadedMotoServer

    port = free_port()
    s3 = ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
    s3.start()
    results = []
    try:
        with tempfile.TemporaryDirectory(prefix="meshbake-dbench-") as tmp:
            for n in args.workers:
                r = run(n, args.bakes, args.size, Path(tmp), f"http://127.0.0.1:{port}")
                results.append(r)
                print(f"{n} worker(s) x {r['threads_per_worker']} thread(s): {r['bakes']} bakes at {args.size}px in "
                      f"{r['seconds']:.1f} s = {r['bakes_per_minute']:.1f} bakes/min "
                      f"(median bake {r['median_bake_seconds']:.2f} s)", flush=True)
    finally:
        s3.stop()
    out = ROOT / "bench-results" / "distributed_bench.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps({"machine": {"cores": len(os.sched_getaffinity(0)), "python": platform.python_version(),
                                           "processor": platform.processor() or platform.machine()},
                               "results": results}, indent=2))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
