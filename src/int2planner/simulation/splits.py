"""Benchmark splits built the way nuPlan's were (DESIGN §5).

- ``val``: up to ``per_type`` (100) scenarios per scenario type, drawn with a fixed seed
  (nuPlan's Val14); a scenario with several types can be drawn for each of them;
- ``hard``: per type, the ``per_type`` (20) scenarios on which a reference planner (PDM-Closed)
  scored worst in a ``simulate`` result (nuPlan's Test14-hard); failed scenarios count as 0,
  under their types (looked up in the dataset where the result lists none).

A split file is JSON: ``{"kind", "data", "scenarios": [ids], "by_type": {type: [ids]}, ...}``
and ``simulate --split`` runs only its scenarios.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from int2planner.errors import InputError
from int2planner.scenario.types import ScenarioType

SPLIT_KINDS = ("val", "hard")


def scenario_types(data: Path, split: str | None = None) -> dict[str, tuple[str, ...]]:
    """Scenario id -> its types, for the dataset's ``split`` (all when None); reads only the
    id, split and type columns of the shards, not the scenarios."""
    from int2planner.store import Dataset

    return Dataset(data).scenario_types(split)


def val_split(
    types_of: dict[str, tuple[str, ...]], per_type: int = 100, seed: int = 0
) -> dict[str, list[str]]:
    """Per type, up to ``per_type`` ids drawn at random (``seed``), in a fixed order."""
    rng = np.random.default_rng(seed)
    out: dict[str, list[str]] = {}
    for t in ScenarioType:
        ids = sorted(i for i, ts in types_of.items() if str(t) in ts)
        if not ids:
            continue
        pick = rng.permutation(len(ids))[:per_type]
        out[str(t)] = sorted(ids[k] for k in pick)
    return out


def hard_split(
    result: dict[str, Any], per_type: int = 20, types_of: dict[str, tuple[str, ...]] | None = None
) -> dict[str, list[str]]:
    """Per type, the ``per_type`` lowest-scoring scenarios of a ``simulate`` result (ties by id).

    A failed scenario scores 0 (so it is among the hardest) under its types: those its ``failed``
    entry lists, else those of ``types_of`` (the dataset's id -> types; older results wrote
    failures without types)."""
    types_of = types_of or {}
    score: dict[str, float] = {}
    types: dict[str, list[str]] = {}
    for e in result.get("per_scenario", []):
        score[e["id"]] = float(e["score"])
        types[e["id"]] = list(e.get("types", []))
    for e in result.get("failed", []):
        score[e["id"]] = 0.0
        types[e["id"]] = list(e.get("types") or types_of.get(e["id"], ()))
    out: dict[str, list[str]] = {}
    for t in ScenarioType:
        ids = sorted(i for i, ts in types.items() if str(t) in ts)
        if ids:
            out[str(t)] = sorted(ids, key=lambda i: (score[i], i))[:per_type]
    return out


def write_split(
    kind: str,
    data: Path,
    out: Path,
    result_path: Path | None = None,
    per_type: int | None = None,
    seed: int = 0,
    from_split: str | None = "val",
) -> dict[str, Any]:
    """Build a split of ``kind`` and write it to ``out``; returns the JSON written."""
    if kind not in SPLIT_KINDS:
        raise InputError(f"--kind {kind}: expected one of {', '.join(SPLIT_KINDS)}")
    extra: dict[str, Any] = {}
    if kind == "val":
        types_of = scenario_types(data, from_split)
        if not types_of:
            raise InputError(f"--from-split {from_split}: no scenarios of that split in {data}")
        by_type = val_split(types_of, per_type or 100, seed)
        extra = {"seed": seed, "from_split": from_split}
    else:
        if result_path is None:
            raise InputError("--result: required for --kind hard (a simulate JSON of pdm_closed)")
        try:
            result = json.loads(Path(result_path).read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise InputError(f"--result {result_path}: unreadable simulate result ({e})") from None
        if "per_scenario" not in result:
            raise InputError(f"--result {result_path}: not a simulate result (no per_scenario)")
        missing = any(not e.get("types") for e in result.get("failed", []))
        by_type = hard_split(result, per_type or 20, scenario_types(data) if missing else None)
        extra = {"reference_planner": result.get("planner"), "mode": result.get("mode")}
    ids = sorted({i for v in by_type.values() for i in v})
    split = {
        "kind": kind,
        "data": str(Path(data).resolve()),
        "per_type": per_type or (100 if kind == "val" else 20),
    }
    split |= {**extra, "scenarios": ids, "by_type": by_type}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(split, indent=1))
    return split


def read_split(path: Path) -> tuple[str, ...]:
    """Scenario ids of a split file."""
    try:
        ids = json.loads(Path(path).read_text())["scenarios"]
    except (OSError, json.JSONDecodeError, KeyError, TypeError) as e:
        raise InputError(f"--split {path}: not a split file ({e})") from None
    return tuple(str(i) for i in ids)
