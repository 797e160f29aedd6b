"""Closed-loop results per network: a markdown table from ``simulate`` JSON files.

Reads ``DIR/<data>_<planner>_<mode>.json`` (as runs/eval_B.sh in scripts/reproduce.sh writes
them) and prints, per data set, every planner's NR and R score, the share of scenarios that
leave the drivable area, making-progress and progress (non-reactive), and failures.

    python scripts/network_table.py runs/cl cl_grid_s9 cl_random_s201 cl_spider_s202 cl_krems_s203
    python scripts/network_table.py runs/cl --open-loop grid_s7 real_av2 real_nuscenes

``--open-loop``: the ``evaluate`` JSON files ``DIR/eval_<data>_<planner>[_<variant>].json``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

FIRST = ["log_replay", "idm", "pdm_closed", "int2planner"]  # then any other label found


def _planners(root: Path, data: str) -> list[str]:
    found = {f.stem[len(data) + 1 :].rsplit("_", 1)[0] for f in root.glob(f"{data}_*_*reactive.json")}
    return [p for p in FIRST if p in found] + sorted(found - set(FIRST))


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
    for p in _planners(root, data):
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


def open_loop(root: Path, data: str) -> list[str]:
    rows = [
        f"**{data}**",
        "",
        "| planner | scenarios | plan ADE [m] | plan FDE [m] | miss rate | OLS "
        "| pred minADE6 / minFDE6 [m] |",
        "|---|---|---|---|---|---|---|",
    ]
    for f in sorted(root.glob(f"eval_{data}_*.json")):
        r = json.loads(f.read_text())
        m = r.get("metrics", r)
        pred = "-"
        if m.get("pred_minade6") is not None:
            pred = f"{m['pred_minade6']:.3f} / {m['pred_minfde6']:.3f}"
        name = f.stem[len(f"eval_{data}_") :]
        rows.append(
            f"| {name} | {r.get('scenarios', '-')} | {_f(m.get('plan_ade'))} | {_f(m.get('plan_fde'))} "
            f"| {_f(m.get('miss_rate'))} | {_f(m.get('ols'))} | {pred} |"
        )
    return [*rows, ""]


def main() -> None:
    root = Path(sys.argv[1])
    if len(sys.argv) > 2 and sys.argv[2] == "--open-loop":
        for data in sys.argv[3:]:
            print("\n".join(open_loop(root, data)))
        return
    for data in sys.argv[2:]:
        print("\n".join(table(root, data)))


if __name__ == "__main__":
    main()
