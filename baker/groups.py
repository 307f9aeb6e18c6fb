"""Bake groups matched by name (Substance's "match by mesh name", Marmoset's bake groups).

With settings.match = "name", the low mesh's parts (mesh_names) are `<name>_low` and the high mesh's `<name>_high`
(suffixes in any letter case); each low part's rays see only the high parts of its own name, so parts of an
asset that touch or intersect do not bake into each other. A high part whose name matches no low part bakes
against every low part (settings.unmatched_high = "all") or the bake is refused ("refuse"). A low part whose
name does not end in _low, or that has no high part of its name, is refused: it would bake nothing. A cage
(`<name>_cage` parts, or cage_offset) needs no matching of its own: the pipeline requires the cage to have the low
mesh's triangles in the low mesh's order, so each cage triangle is in its low triangle's group.

One voxel grid is built per group over its high triangles (and the unmatched ones); each chunk of fragments is
cast group by group against its grid, and hit triangles are mapped back to the whole high mesh, so shading and
every map sample the high mesh as in an ungrouped bake.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import MeshError

LOW, HIGH = "_low", "_high"


def _base(name: str, suffix: str) -> str | None:
    return name[: -len(suffix)] if name.lower().endswith(suffix) and len(name) > len(suffix) else None


@dataclass
class Plan:
    names: list[str]  # group base names
    low_group: np.ndarray  # (T_low,) int32 group of each low triangle
    high_sets: list[np.ndarray]  # per group, the high triangles its rays see (indices into the high mesh)
    report: dict


def plan_groups(low, high, settings) -> Plan:
    low_parts = {}
    for i, name in enumerate(low.mesh_names):
        base = _base(name, LOW)
        used = bool((low.mesh_ids == i).any())
        if not used:
            continue
        if base is None:
            raise MeshError(f"{low.source or 'the low-poly mesh'}: part {name!r} does not end in _low, so it "
                            "matches no high part by name (match: name); rename it <name>_low", field="low")
        low_parts.setdefault(base, []).append(i)
    high_parts: dict[str, list[int]] = {}
    unmatched: list[str] = []
    for i, name in enumerate(high.mesh_names):
        if not (high.mesh_ids == i).any():
            continue
        base = _base(name, HIGH)
        if base is not None and base in low_parts:
            high_parts.setdefault(base, []).append(i)
        else:
            unmatched.append(name)
    lonely = [b for b in low_parts if b not in high_parts]
    if lonely:
        have = ", ".join(repr(n) for n in high.mesh_names) or "none"
        raise MeshError(f"{low.source or 'the low-poly mesh'}: part {lonely[0] + '_low'!r} has no high part named "
                        f"{lonely[0] + '_high'!r} (the high mesh's parts: {have})", field="high")
    if unmatched and settings.unmatched_high == "refuse":
        raise MeshError(f"{high.source or 'the high-poly mesh'}: part {unmatched[0]!r} matches no low part by name "
                        "(unmatched_high: refuse); rename it <name>_high after a low part, or set unmatched_high "
                        "to all", field="high")
    names = sorted(low_parts)
    low_group = np.full(low.triangle_count, -1, np.int32)
    for g, base in enumerate(names):
        low_group[np.isin(low.mesh_ids, low_parts[base])] = g
    shared = np.isin(high.mesh_ids, [high.mesh_names.index(n) for n in unmatched]) if unmatched else None
    high_sets = []
    groups_report = []
    for g, base in enumerate(names):
        mask = np.isin(high.mesh_ids, high_parts[base])
        if shared is not None:
            mask |= shared
        high_sets.append(np.flatnonzero(mask).astype(np.int64))
        groups_report.append({"name": base, "low_parts": [low.mesh_names[i] for i in low_parts[base]],
                              "high_parts": [high.mesh_names[i] for i in high_parts[base]],
                              "low_triangles": int((low_group == g).sum()),
                              "high_triangles": int(mask.sum())})
    report = {"match": "name", "groups": groups_report, "unmatched_high": unmatched,
              "unmatched_high_rule": settings.unmatched_high}
    return Plan(names, low_group, high_sets, report)


def build_grids(plan: Plan, high, resolution):
    from .voxelize import voxelize

    return [voxelize(high.positions, high.triangles[idx], resolution) for idx in plan.high_sets]


def cast_grouped(plan: Plan, grids, rule, frags, low_corners, low_normals, cage_corners, front, back,
                 ignore_backfaces, high_corners):
    """cast_samples for each group's fragments against the group's grid; triangles mapped back to the high mesh."""
    from .fragment import Fragments
    from .raycast import cast_samples

    n = len(frags.texel)
    hit_tri = np.full(n, -1, np.int32)
    hit_bary = np.zeros((n, 2), np.float32)
    hit_dist = np.zeros(n, np.float32)
    hit_kind = np.zeros(n, np.int8)
    group = plan.low_group[frags.triangle]
    for g, idx in enumerate(plan.high_sets):
        sel = np.flatnonzero(group == g)
        if not len(sel):
            continue
        sub = Fragments(frags.texel[sel], frags.area[sel], frags.triangle[sel], frags.bary[sel])
        corners = None if high_corners is None else np.ascontiguousarray(high_corners[idx])
        t, b, d, k = cast_samples(grids[g], rule, sub, low_corners, low_normals, cage_corners, front, back,
                                  ignore_backfaces, corners)
        hit_tri[sel] = np.where(t >= 0, idx[np.maximum(t, 0)], -1)
        hit_bary[sel], hit_dist[sel], hit_kind[sel] = b, d, k
    return hit_tri, hit_bary, hit_dist, hit_kind
