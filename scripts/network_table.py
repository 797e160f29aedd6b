"""Closed-loop results per network: a markdown table from ``simulate`` JSON files.

Reads ``DIR/<data>_<planner>_<mode>.json`` (as runs/eval_B.sh in scripts/reproduce.sh writes
them) and prints, per data set, every planner's NR and R score, the share of scenarios that
leave the drivable area, making-progress and progress (non-reactive), and failures.

    python scripts/network_table.py runs/cl cl_grid_s9 cl_random_s201 cl_spider_s202 cl_krems_s203
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

PLANNERS = ["log_replay", "idm", "pdm_closed", "int2planner"]


def _load(root: Path, data: str, planner: str, mode: str) -> dict | None:
    f = root / f"{data}_{planner}_{mode}.json"
    return json.loads(f.read_text()) if f.is_file() else None


def _f(x: float | None) -> str:
    return "-" if x is None else f"{x:.3f}"


def table(root: Path, data: str) -> list[str]:
    rows = [
        f"**{data}**",
        "",
        "| planner | NR-CLS | R-CLS | off drivable area (NR) | making progress (NR) | progress (NR) "
        "| at-fault coll. free (NR) | failed NR / R | scenarios |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for p in PLANNERS:
        nr, r = _load(root, data, p, "nonreactive"), _load(root, data, p, "reactive")
        if nr is None and r is None:
            continue
        ok = nr["per_scenario"] if nr else []
        off = sum(e["drivable_area_compliance"] < 1.0 for e in ok) / len(ok) if ok else None
        m = nr["metrics"] if nr else {}
        rows.append(
            f"| {p} | {_f(nr['score'] if nr else None)} | {_f(r['score'] if r else None)} | {_f(off)} "
            f"| {_f(m.get('ego_is_making_progress'))} | {_f(m.get('ego_progress'))} "
            f"| {_f(m.get('no_ego_at_fault_collisions'))} "
            f"| {len(nr['failed']) if nr else '-'} / {len(r['failed']) if r else '-'} "
            f"| {nr['scenarios'] if nr else r['scenarios']} |"
        )
    return [*rows, ""]


def main() -> None:
    root = Path(sys.argv[1])
    for data in sys.argv[2:]:
        print("\n".join(table(root, data)))


if __name__ == "__main__":
    main()
