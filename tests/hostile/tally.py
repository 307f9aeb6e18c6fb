"""What the hostile suite tried, counted per category and outcome, for the session summary (conftest.py) and for
tests/artifacts/hostile-cases.json. Every case records exactly once, after its checks passed or failed."""
from __future__ import annotations

import collections
import threading

COUNTS: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
FAILED: collections.Counter = collections.Counter()
FIGURES: dict[str, dict] = {}  # named measurements (the load test's latencies and memory)
_lock = threading.Lock()


def record(category: str, outcome: str) -> None:
    with _lock:
        COUNTS[category][outcome] += 1


def failed(category: str) -> None:
    with _lock:
        FAILED[category] += 1


def figure(name: str, values: dict) -> None:
    with _lock:
        FIGURES[name] = values


def table() -> list[str]:
    """One row per category: the cases tried, how many failed, and how the others ended."""
    rows = []
    for cat in sorted(set(COUNTS) | set(FAILED)):
        c = COUNTS[cat]
        ends = ", ".join(f"{o} {n}" for o, n in sorted(c.items(), key=lambda kv: (-kv[1], kv[0])))
        rows.append((cat, sum(c.values()) + FAILED[cat], FAILED[cat], ends))
    width = max([len("category")] + [len(r[0]) for r in rows])
    out = [f"{'category'.ljust(width)}  {'cases':>6}  {'failed':>6}  outcomes", "-" * (width + 26)]
    out += [f"{cat.ljust(width)}  {n:>6}  {f:>6}  {ends}" for cat, n, f, ends in rows]
    out.append(f"{'total'.ljust(width)}  {sum(r[1] for r in rows):>6}  {sum(r[2] for r in rows):>6}")
    return out
