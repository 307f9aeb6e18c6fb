"""Stage 11: the timing profile in the style of the seed's, and the bake's report.

Each stage records its count, its own time (children excluded) and its total time [children included]. The
report is data first (JSON); `format_table` prints it the way the seed did.
"""
from __future__ import annotations

import time
from contextlib import contextmanager


class Profile:
    def __init__(self):
        self.stages: dict[str, dict] = {}  # name -> {"count", "self_s", "total_s", "depth"}
        self._stack: list[list] = []  # [name, start, child time]
        self.started = time.perf_counter()

    @contextmanager
    def stage(self, name: str, count: int = 1):
        entry = self.stages.setdefault(name, {"count": 0, "self_s": 0.0, "total_s": 0.0,
                                              "depth": len(self._stack)})
        frame = [name, time.perf_counter(), 0.0]
        self._stack.append(frame)
        try:
            yield entry
        finally:
            elapsed = time.perf_counter() - frame[1]
            self._stack.pop()
            entry["count"] += count
            entry["total_s"] += elapsed
            entry["self_s"] += elapsed - frame[2]
            if self._stack:
                self._stack[-1][2] += elapsed

    def add_count(self, name: str, count: int) -> None:
        self.stages[name]["count"] += count

    def as_list(self) -> list[dict]:
        return [{"stage": name, "count": s["count"], "self_s": round(s["self_s"], 6),
                 "total_s": round(s["total_s"], 6), "depth": s["depth"]} for name, s in self.stages.items()]

    def measured(self) -> float:
        return time.perf_counter() - self.started


def format_table(report: dict) -> str:
    """The seed's profile layout: % of total, (count), stage: self [total]."""
    lines = []
    size = report.get("size")
    if size:
        lines.append(f"Texture: {size[0]} x {size[1]}")
    for key, label in (("low", "MeshLow"), ("high", "MeshHigh")):
        mesh = report.get("meshes", {}).get(key)
        if mesh:
            lines.append(f"{label}: {mesh['triangles']} tris / {mesh['vertices']} verts")
    grid = report.get("grid")
    if grid:
        d = grid["dims"]
        lines.append(f"VoxelGrid: {d[0]} x {d[1]} x {d[2]} ({grid['records']} records)")
        lines.append(f"Avg Tris/Voxel: {grid['avg_tris_per_voxel']:.6f} (Max: {grid['max_tris_per_voxel']})")
        lines.append(f"Avg Tris/Occ: {grid['avg_tris_per_occupied']:.6f} ({grid['occupied_voxels']} voxels)")
    rays = report.get("rays")
    if rays:
        lines.append(f"Rays: {rays['cast']} cast, {rays['hits']} hits, {rays['misses']} misses")
    stages = report.get("stages", [])
    total = report.get("total_s") or sum(s["self_s"] for s in stages) or 1.0
    for s in stages:
        pct = 100.0 * s["self_s"] / total
        indent = "  " * s["depth"]
        lines.append(f"{pct:3.0f}% ({s['count']:>9}) {indent}{s['stage']}: {s['self_s']:.6f} [{s['total_s']:.6f}]")
    lines.append(f"Total: {total:.6f}")
    return "\n".join(lines)
