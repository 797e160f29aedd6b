"""Does the benchmark score the expert as nuPlan does? Log replay's closed-loop score per network
type, and for every scenario where the expert fails a metric, which one and why
(docs/benchmark.md, "The expert's score on every network type").

- ``log DATA [DATA ...]``: scores the *recorded* expert of every scenario directly with the
  closed-loop metrics (no SUMO, no tracker: the ego and every agent as logged from t0). Fast; the
  metrics' view of the data alone.
- ``results RESULT.json [...]``: summarises ``simulate`` results (log replay, non-reactive) per
  network type (grid / random / spider / osm, from the scenario ids): the score and, per failing
  scenario, the metrics below 1 (the saved episode's failure events when ``--episodes DIR`` names
  the ``--save-episodes`` folder's ``log_replay_nonreactive``; ``--split FILE``: only its
  scenarios).
- ``table --data DIR [--split FILE] --out DIR``: runs ``int2planner simulate --planner log_replay
  --mode nonreactive`` (once; the result is kept in ``--out``) and prints the same per network
  type, ending with the markdown table of docs/benchmark.md.

    python scripts/log_replay_fidelity.py log runs/data/cl_krems_s203
    python scripts/log_replay_fidelity.py table --data runs/data/bench_mixed \\
        --split benchmarks/splits/val.json --out runs/fidelity_val
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from int2planner.metrics.closed_loop import EpisodeLog, MetricName, score_episode
from int2planner.scenario.containers import AgentTracks, Scenario
from int2planner.simulation.recording import episode_file_name, failure_events, load_episode
from int2planner.simulation.splits import network_type, read_split
from int2planner.store import Dataset


def expert_log(sc: Scenario) -> EpisodeLog:
    """The scenario's recorded ego and agents from t0 as an :class:`EpisodeLog`."""
    a, c, e = sc.agents, sc.current_index, sc.ego_index
    others = np.array([i for i in range(a.num_agents) if i != e], np.int64)
    agents = AgentTracks(
        ids=a.ids[others],
        types=a.types[others],
        length=a.length[others],
        width=a.width[others],
        states=a.states[others, c:],
        valid=a.valid[others, c:],
    )
    return EpisodeLog(
        ego=a.states[e, c:],
        ego_length=float(a.length[e]),
        ego_width=float(a.width[e]),
        agents=agents,
        expert=a.states[e, c:],
        route=sc.route.primary,
        map=sc.map,
        dt=sc.dt,
    )


def _fails(metrics: dict[str, float]) -> list[str]:
    return [str(k) for k in MetricName if metrics[str(k)] < 1.0 and k != MetricName.EGO_PROGRESS]


def cmd_log(args: argparse.Namespace) -> None:
    only = set(read_split(args.split)) if args.split else None
    for data in args.data:
        ds = Dataset(Path(data))
        scores, failing = [], {}
        for sc in ds.iter():
            if only is not None and sc.scenario_id not in only:
                continue
            log = expert_log(sc)
            r = score_episode(log)
            scores.append(r.score)
            bad = _fails(r.metrics)
            if bad:
                ev = failure_events(log, r.metrics)
                failing[sc.scenario_id] = {k: ev.get(k, {}).get("what", "") for k in bad}
        print(
            f"{data}: expert log CLS {np.mean(scores):.4f} over {len(scores)} scenarios, "
            f"{len(failing)} fail a metric"
        )
        for sid, ev in failing.items():
            for k, what in ev.items():
                print(f"  {sid}  {k}: {what}")


def summarise(per: list[dict], failed: list[dict], episodes: Path | None) -> dict:
    """Score and failing metrics of some ``simulate`` per-scenario entries (failed runs count 0)."""
    counts: dict[str, int] = {}
    lines = []
    for e in per:
        bad = _fails(e)
        for k in bad:
            counts[k] = counts.get(k, 0) + 1
        if not bad:
            continue
        why = {}
        if episodes is not None:
            p = episodes / episode_file_name(e["id"])
            if p.exists():
                ev = load_episode(p).events
                why = {k: ev.get(k, {}).get("what", "") for k in bad}
        lines.append((e["id"], bad, why))
    n = len(per) + len(failed)
    return {
        "score": sum(e["score"] for e in per) / n if n else float("nan"),
        "scenarios": n,
        "failed_runs": len(failed),
        "metric_failures": counts,
        "lines": lines,
    }


def by_network(result: dict, episodes: Path | None) -> dict[str, dict]:
    """:func:`summarise` per network type (``splits.network_type``) and over all (``all``)."""
    groups: dict[str, tuple[list, list]] = {}
    for key in ("per_scenario", "failed"):
        for e in result.get(key, []):
            g = groups.setdefault(network_type(e["id"]), ([], []))
            g[0 if key == "per_scenario" else 1].append(e)
    out = {k: summarise(*groups[k], episodes) for k in sorted(groups)}
    out["all"] = summarise(result["per_scenario"], result.get("failed", []), None)
    return out


def _print_summary(name: str, s: dict) -> None:
    fails = ", ".join(f"{k} {n}" for k, n in sorted(s["metric_failures"].items())) or "none"
    print(
        f"{name}: NR-CLS {s['score']:.4f} over {s['scenarios']} ({s['failed_runs']} runs failed); "
        f"scenarios failing a metric: {fails}"
    )
    for sid, bad, why in s["lines"]:
        for k in bad:
            print(f"  {sid}  {k}: {why.get(k, '')}")


def _print_table(groups: dict[str, dict]) -> None:
    print("\n| network | scenarios | NR-CLS | scenarios failing a metric |")
    print("|---|---|---|---|")
    for name, s in groups.items():
        fails = ", ".join(f"{k} {n}" for k, n in sorted(s["metric_failures"].items())) or "none"
        print(f"| {name} | {s['scenarios']} | {s['score']:.4f} | {fails} |")


def cmd_results(args: argparse.Namespace) -> None:
    only = set(read_split(args.split)) if args.split else None
    for r in args.result:
        result = json.loads(Path(r).read_text())
        if only is not None:
            for key in ("per_scenario", "failed"):
                result[key] = [e for e in result.get(key, []) if e["id"] in only]
        groups = by_network(result, Path(args.episodes) if args.episodes else None)
        for name, s in groups.items():
            if name != "all":
                _print_summary(f"{r} [{name}]", s)
        _print_table(groups)


def cmd_table(args: argparse.Namespace) -> None:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    res = out / "log_replay_nonreactive.json"
    ep = out / "episodes"
    cmd = [sys.executable, "-m", "int2planner.cli", "simulate", "--data", args.data]
    cmd += ["--planner", "log_replay", "--mode", "nonreactive", "--out", str(res)]
    cmd += ["--save-episodes", str(ep), "--quiet", "--step-budget-s", str(args.step_budget_s)]
    if args.split:
        cmd += ["--split", args.split]
    if not res.exists():
        subprocess.run(cmd, check=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    groups = by_network(json.loads(res.read_text()), ep / "log_replay_nonreactive")
    for name, s in groups.items():
        if name != "all":
            _print_summary(name, s)
    _print_table(groups)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("log")
    a.add_argument("data", nargs="+")
    a.add_argument("--split", default=None)
    a.set_defaults(func=cmd_log)
    b = sub.add_parser("results")
    b.add_argument("result", nargs="+")
    b.add_argument("--episodes", default=None)
    b.add_argument("--split", default=None, help="only the scenarios of this split file")
    b.set_defaults(func=cmd_results)
    c = sub.add_parser("table")
    c.add_argument("--data", required=True)
    c.add_argument("--out", required=True)
    c.add_argument("--split", default=None)
    c.add_argument("--step-budget-s", type=float, default=5.0)
    c.set_defaults(func=cmd_table)
    args = p.parse_args()
    args.func(args)


if __name__ == "__main__":
    main()
