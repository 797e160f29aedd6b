"""Merge datasets into one (e.g. grid, random, spider and OpenStreetMap networks for training).

Maps and shards are hard-linked where the file system allows (copied otherwise) under new shard
names, each checked first (a damaged source file stops the merge with its name); the manifest sums
the counts and records every source's settings. Resumable like every
writer: a killed merge leaves ``"complete": false`` and the same command finishes it.
"""

from __future__ import annotations

import glob
from pathlib import Path
from typing import Any

from int2planner.errors import InputError
from int2planner.store.checks import MANIFEST
from int2planner.store.dataset import Dataset, DatasetWriter, inspect_shard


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
                d.map(map_id)  # read and checked: a damaged map is not taken over
                writer.add_map_file(map_id, sorted((d.root / "maps").glob(f"{glob.escape(map_id)}.*")))
        for j in range(len(d.shard_files)):
            rec = d.shard_record(j)
            unit = f"{k}:{rec['unit']}"
            if unit in done:
                continue
            path = d.shard_path(j)
            held = inspect_shard(path, int(rec["scenarios"]), str(d.root / MANIFEST))
            inline = {m: w.split("#", 1)[1] for m, w in maps.items() if w.startswith(rec["file"] + "#")}
            writer.add_shard_file(path, int(rec["scenarios"]), unit, inline, dict(held.types))
    return writer.finish()
