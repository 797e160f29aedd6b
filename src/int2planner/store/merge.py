"""Merge datasets into one (e.g. grid, random, spider and OpenStreetMap networks for training).

Maps and shards are hard-linked where the file system allows (copied otherwise) under new shard
names; the manifest sums the counts and records every source's settings. Resumable like every
writer: a killed merge leaves ``"complete": false`` and the same command finishes it.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from int2planner.errors import InputError
from int2planner.store.dataset import Dataset, DatasetWriter


def merge_datasets(sources: list[Path], out: Path, overwrite: bool = False) -> dict[str, Any]:
    """Write the union of complete datasets ``sources`` to ``out``; returns the manifest.

    Raises :class:`InputError` for fewer than two sources, an incomplete source, sources of
    different kinds (``source`` field) or a scenario id present in two sources."""
    if len(sources) < 2:
        raise InputError(f"merge: {len(sources)} source dataset(s), expected at least 2")
    datasets = [Dataset(p) for p in sources]
    kinds = {d.source for d in datasets}
    if len(kinds) != 1:
        raise InputError(f"merge: sources of different kinds {sorted(kinds)}; merge one kind at a time")
    seen: dict[str, Path] = {}
    for d in datasets:
        for sid in d.ids():
            if sid in seen:
                raise InputError(f"merge: scenario {sid} is in both {seen[sid]} and {d.root}")
            seen[sid] = d.root
    settings = {"merged": [{"dataset": str(d.root), "settings": d.manifest["settings"]} for d in datasets]}
    writer = DatasetWriter(out, datasets[0].source, settings, overwrite=overwrite)
    done = writer.done_units
    for k, d in enumerate(datasets):
        maps: dict[str, str] = d.manifest["maps"]
        for map_id, rel in maps.items():
            if "#" not in rel:  # maps inside shards follow their shard
                writer.add_map_file(map_id, sorted((d.root / "maps").glob(f"{map_id}.*")))
        for rec in d.manifest["shards"]:
            unit = f"{k}:{rec['unit']}"
            if unit in done or not rec["file"]:
                continue
            inline = {m: w.split("#", 1)[1] for m, w in maps.items() if w.startswith(rec["file"] + "#")}
            with np.load(d.root / rec["file"], allow_pickle=False) as z:
                types = Counter(t for row in _types(z) for t in row)
            writer.add_shard_file(d.root / rec["file"], int(rec["scenarios"]), unit, inline, dict(types))
    return writer.finish()


def _types(z: Any) -> list[list[str]]:
    """Scenario types per scenario of an open shard (the comma-joined ``types`` column)."""
    return [[t for t in str(x).split(",") if t] for x in z["types"]]
