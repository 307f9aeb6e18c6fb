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
    outcomes = sorted({o for c in COUNTS.values() for o in c})
    head = ["category", "cases", *outcomes, "failed"]
    rows = []
    for cat in sorted(set(COUNTS) | set(FAILED)):
        c = COUNTS[cat]
        rows.append([cat, str(sum(c.values()) + FAILED[cat]), *(str(c.get(o, 0)) for o in outcomes), str(FAILED[cat])])
    total = [sum(int(r[i]) for r in rows) for i in range(1, len(head))]
    rows.append(["total", *map(str, total)])
    widths = [max(len(head[i]), *(len(r[i]) for r in rows)) for i in range(len(head))]
    fmt = lambda r: "  ".join(x.ljust(w) if i == 0 else x.rjust(w) for i, (x, w) in enumerate(zip(r, widths)))
    return [fmt(head), fmt(["-" * w for w in widths]), *map(fmt, rows)]
