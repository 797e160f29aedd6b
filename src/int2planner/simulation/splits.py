"""Benchmark splits built the way nuPlan's were (DESIGN §5).

- ``val``: up to ``per_type`` (100) scenarios per scenario type, drawn with a fixed seed
  (nuPlan's Val14); a scenario with several types can be drawn for each of them;
- ``hard``: per type, the ``per_type`` (20) scenarios on which a reference planner (PDM-Closed)
  scored worst in a ``simulate`` result (nuPlan's Test14-hard); failed scenarios count as 0,
  under their types (looked up in the dataset where the result lists none).

Both group by scenario type (``by="scenario_type"``, nuPlan's way) or by network type
(``by="network"``: grid / random / spider for generated SUMO networks, osm for any other SUMO
network, told from the scenario id, which begins with the map id; see :func:`network_type`), so
that a benchmark mixes network types in fixed proportions (benchmarks/splits/).

A split file is JSON: ``{"kind", "data", "by", "scenarios": [ids], "by_type": {group: [ids]},
...}`` and ``simulate --split`` runs only its scenarios.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np

from int2planner.errors import InputError
from int2planner.scenario.types import ScenarioType

SPLIT_KINDS = ("val", "hard")
GROUPINGS = ("scenario_type", "network")
GENERATED_NETWORKS = ("grid", "random", "spider")
_GENERATED_ID = re.compile(rf"^({'|'.join(GENERATED_NETWORKS)})-s\d+-r\d+_")


def network_type(scenario_id: str) -> str:
    """The network type of a SUMO scenario: grid / random / spider when its id begins with a
    generated map's id (``grid-s9-r000_car_1_00020``), else osm (a network read from a file)."""
    m = _GENERATED_ID.match(scenario_id)
    return m.group(1) if m else "osm"


def by_network(types_of: dict[str, tuple[str, ...]]) -> dict[str, tuple[str, ...]]:
    """``types_of`` (id -> scenario types) regrouped: id -> (its network type,)."""
    return {i: (network_type(i),) for i in types_of}


def _groups(types_of: dict[str, tuple[str, ...]]) -> list[str]:
    """The groups present, scenario types in :class:`ScenarioType` order, then any others sorted."""
    present = {t for ts in types_of.values() for t in ts}
    known = [str(t) for t in ScenarioType if str(t) in present]
    return known + sorted(present - set(known))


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
    for t in _groups(types_of):
        ids = sorted(i for i, ts in types_of.items() if t in ts)
        pick = rng.permutation(len(ids))[:per_type]
        out[t] = sorted(ids[k] for k in pick)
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
    for t in _groups({i: tuple(ts) for i, ts in types.items()}):
        ids = sorted(i for i, ts in types.items() if t in ts)
        out[t] = sorted(ids, key=lambda i: (score[i], i))[:per_type]
    return out


def write_split(
    kind: str,
    data: Path,
    out: Path,
    result_path: Path | None = None,
    per_type: int | None = None,
    seed: int = 0,
    from_split: str | None = "val",
    by: str = "scenario_type",
) -> dict[str, Any]:
    """Build a split of ``kind`` grouped ``by`` scenario type or network and write it to ``out``;
    returns the JSON written."""
    if kind not in SPLIT_KINDS:
        raise InputError(f"--kind {kind}: expected one of {', '.join(SPLIT_KINDS)}")
    if by not in GROUPINGS:
        raise InputError(f"--by {by}: expected one of {', '.join(GROUPINGS)}")
    extra: dict[str, Any] = {}
    if kind == "val":
        types_of = scenario_types(data, from_split)
        if not types_of:
            raise InputError(f"--from-split {from_split}: no scenarios of that split in {data}")
        if by == "network":
            types_of = by_network(types_of)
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
        if by == "network":
            result = {
                "per_scenario": [{**e, "types": [network_type(e["id"])]} for e in result["per_scenario"]],
                "failed": [{**e, "types": [network_type(e["id"])]} for e in result.get("failed", [])],
            } | {k: v for k, v in result.items() if k not in ("per_scenario", "failed")}
        missing = any(not e.get("types") for e in result.get("failed", []))
        by_type = hard_split(result, per_type or 20, scenario_types(data) if missing else None)
        extra = {"reference_planner": result.get("planner"), "mode": result.get("mode")}
    ids = sorted({i for v in by_type.values() for i in v})
    split = {
        "kind": kind,
        "data": str(Path(data).resolve()),
        "per_type": per_type or (100 if kind == "val" else 20),
        "by": by,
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
