"""Batch manifests for `meshbake submit --manifest FILE`: many low/high pairs, each with its own settings.

TOML (or the same shape in JSON):

    [defaults]                 # optional: settings every bake starts from
    front = 0.06
    back = 0.06

    [[bakes]]
    name = "spot"              # optional: the low file's stem; the bake's outputs go to OUTDIR/<name>/
    low = "spot/spot_low.obj"  # paths are relative to the manifest's folder
    high = "spot/spot_high.obj"  # optional with match = "name": then low holds the _low and _high parts
    cage = "spot/spot_cage.obj"  # optional
    settings = { size = 2048, maps = ["normal", "ao"] }

A setting comes from, first to last: the command line's options, [defaults], the bake's own settings (the last
one given wins). Every bake is checked (files exist, settings valid) before anything is uploaded.
"""
from __future__ import annotations

import json
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from pydantic import ValidationError

from baker.settings import BakeSettings

ENTRY_KEYS = ("name", "low", "high", "cage", "settings")
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$")


class ManifestError(ValueError):
    """A manifest that can't be run; the message names the file and the entry."""


@dataclass
class Entry:
    name: str
    low: Path
    high: Path | None  # None: low holds both sides (match name)
    cage: Path | None
    settings: BakeSettings
    webhook_url: str | None = None
    raw: dict = field(default_factory=dict, repr=False)


def _read(path: Path) -> dict:
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ManifestError(f"{path}: {exc.strerror or exc}") from None
    suffix = path.suffix.lower()
    try:
        if suffix == ".toml":
            doc = tomllib.loads(data.decode("utf-8"))
        elif suffix == ".json":
            doc = json.loads(data)
        else:
            raise ManifestError(f"{path}: a manifest is a .toml or a .json file")
    except (tomllib.TOMLDecodeError, UnicodeDecodeError, ValueError) as exc:
        if isinstance(exc, ManifestError):
            raise
        raise ManifestError(f"{path}: not valid {suffix[1:].upper()}: {exc}") from None
    if not isinstance(doc, dict):
        raise ManifestError(f"{path}: the manifest must be a table (an object) with a list of bakes")
    return doc


def _settings_errors(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors():
        where = ".".join(str(p) for p in err.get("loc", ())) or "settings"
        parts.append(f"{where}: {err.get('msg', 'invalid value')}")
    return "; ".join(parts)


def load(path: str | Path, base: dict | None = None, webhook_url: str | None = None) -> list[Entry]:
    """The manifest's bakes, checked. base: settings from the command line, under the manifest's own."""
    path = Path(path)
    doc = _read(path)
    unknown = sorted(set(doc) - {"defaults", "bakes"})
    if unknown:
        raise ManifestError(f"{path}: unknown key {unknown[0]!r} (a manifest has [defaults] and [[bakes]])")
    defaults = doc.get("defaults", {})
    if not isinstance(defaults, dict):
        raise ManifestError(f"{path}: defaults must be a table of settings")
    bakes = doc.get("bakes")
    if not isinstance(bakes, list) or not bakes:
        raise ManifestError(f"{path}: no bakes: list them as [[bakes]] tables (a \"bakes\" array in JSON)")
    folder = path.parent
    entries, names = [], {}
    for i, item in enumerate(bakes):
        where = f"{path}: bakes[{i}]"
        if not isinstance(item, dict):
            raise ManifestError(f"{where}: must be a table with low and high")
        unknown = sorted(set(item) - set(ENTRY_KEYS))
        if unknown:
            raise ManifestError(f"{where}: unknown key {unknown[0]!r} (known: {', '.join(ENTRY_KEYS)}; "
                                "settings go in its settings table)")
        files = {}
        for role in ("low", "high", "cage"):
            value = item.get(role)
            if value is None:
                if role == "low":
                    raise ManifestError(f"{where}: low is required: a mesh file")
                files[role] = None  # high may be left out with match = "name": checked with the settings below
                continue
            if not isinstance(value, str) or not value:
                raise ManifestError(f"{where}: {role} must be a file path")
            file = folder / value
            if not file.is_file():
                raise ManifestError(f"{where}: {role}: no such file: {file}")
            files[role] = file
        name = item.get("name")
        if name is None:
            name = re.sub(r"[^A-Za-z0-9._-]+", "_", files["low"].stem).lstrip("._-") or f"bake{i + 1}"
            if name in names:
                name = f"{name}-{i + 1}"
        elif not isinstance(name, str) or not _NAME.match(name):
            raise ManifestError(f"{where}: name {name!r} must be letters, digits, '.', '_' or '-' (it names the "
                                "output folder)")
        if name in names:
            raise ManifestError(f"{where}: name {name!r} is used by bakes[{names[name]}] too; names must differ")
        names[name] = i
        own = item.get("settings", {})
        if not isinstance(own, dict):
            raise ManifestError(f"{where}: settings must be a table")
        values = {**(base or {}), **defaults, **own}
        hook = values.pop("webhook_url", webhook_url)
        try:
            settings = BakeSettings.model_validate(values)
        except ValidationError as exc:
            raise ManifestError(f"{where} ({name}): {_settings_errors(exc)}") from None
        if files["high"] is None and settings.match != "name":
            raise ManifestError(f"{where} ({name}): high is required: a mesh file (it may be left out only with "
                                'match = "name", when low holds both the _low and the _high parts)')
        entries.append(Entry(name, files["low"], files["high"], files["cage"], settings, hook, item))
    return entries
