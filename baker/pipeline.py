"""The bake, stage by stage. (Being written: signatures are the contract other layers build on.)"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from .mesh import Mesh
from .settings import BakeSettings

Progress = Callable[[str, float], None]  # (stage name, fraction of the whole bake 0..1)
CancelCheck = Callable[[], bool]  # returns True when the bake should stop; bake raises baker.errors.Canceled


@dataclass
class OutputFile:
    map: str  # "normal", "ao", ...
    format: str  # "png8" | "png16" | "exr"
    path: Path  # OUTDIR/<map>.<ext>, or report.json (map "report")


@dataclass
class BakeResult:
    images: dict[str, np.ndarray]  # map name -> float32 (H, W, C), values as encoded, row 0 = top
    report: dict = field(default_factory=dict)  # JSON-able: stages, grid, rays, settings, versions


def bake(low: Mesh, high: Mesh, settings: BakeSettings, *, cage: Mesh | None = None,
         progress: Progress | None = None, cancel: CancelCheck | None = None) -> BakeResult:
    raise NotImplementedError


def bake_files(low: str | Path, high: str | Path, outdir: str | Path, settings: BakeSettings, *,
               cage: str | Path | None = None, progress: Progress | None = None,
               cancel: CancelCheck | None = None) -> tuple[dict, list[OutputFile]]:
    """Load, bake, write every map and report.json into outdir. Returns (report, outputs)."""
    raise NotImplementedError


def warm_up() -> None:
    """Compile or load every kernel from the cache with a tiny bake, so the first real job starts at once."""
    raise NotImplementedError
