"""Per-step cost of the feature builder in a closed loop, before and after the per-map caches.

    OMP_NUM_THREADS=1 python benchmarks/bench_features.py [--data DIR ...] [--steps 150] [--rounds 5]

For the first scenario of each dataset (default: ``runs/data/cl_grid_s9``, a SUMO grid, and
``runs/data/cl_krems_s203``, an OpenStreetMap network): one :class:`PlannerInitialization`, then
``FeatureBuilder.build`` on ``--steps`` consecutive :class:`PlannerInput` from the scenario's
present, as :meth:`Int2Planner.infer` calls it (bundled model's feature config, cpu preset).

- ``after``: :class:`FeatureBuilder` (map pieces + KD-tree and route polylines cached per map and
  route; vectorised intention sampling);
- ``before``: ``ReferenceFeatureBuilder`` of ``tests/test_features.py``, the per-step code the
  cache replaced (the map's segmentation was already cached per map object then);
- ``init``: the first call on a fresh builder (segmentation, KD-tree, route polylines);
- ``step``: a whole ``Int2Planner.compute_trajectory`` (features + model, one torch thread) with
  either builder, for scale.

The two builders run alternately on each step (the order swapped every round), ``--rounds``
times over all steps, and every output pair is checked bit for bit, so their ratio is fair on a
busy machine; medians over all rounds and steps. The floor printed is numpy's
dispatch cost: the C-level calls one step makes (counted with cProfile) times the cost of the
cheapest numpy call measured in the same run; the arrays are a few kB, so arithmetic and memory
traffic are far below it. Writes ``benchmarks/results/features.json``.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import platform
import pstats
import sys
import time
from dataclasses import fields
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from int2planner.features.builder import FeatureBuilder, PlannerFeatures  # noqa: E402
from int2planner.planners.base import (  # noqa: E402
    planner_initialization_from_scenario,
    planner_input_from_scenario,
)
from int2planner.planners.int2planner import DEFAULT_CHECKPOINT, Int2Planner  # noqa: E402
from int2planner.store import Dataset  # noqa: E402
from test_features import ReferenceFeatureBuilder  # noqa: E402  (the pre-cache builder)

DEFAULT_DATA = [ROOT / "runs" / "data" / "cl_grid_s9", ROOT / "runs" / "data" / "cl_krems_s203"]


def _same(a: PlannerFeatures, b: PlannerFeatures) -> bool:
    return all(
        np.array_equal(getattr(a, f.name), getattr(b, f.name))
        and getattr(a, f.name).dtype == getattr(b, f.name).dtype
        for f in fields(PlannerFeatures)
    )


def _numpy_call_s() -> float:
    """Seconds of the cheapest numpy call (a ufunc on two 2-element arrays into an output)."""
    x, y, z = np.ones(2), np.ones(2), np.empty(2)
    best = np.inf
    for _ in range(20):
        t = time.perf_counter()
        for _ in range(1000):
            np.add(x, y, out=z)
        best = min(best, (time.perf_counter() - t) / 1000)
    return best


def _c_calls_per_step(builder: FeatureBuilder, init, inputs) -> float:
    pr = cProfile.Profile()
    pr.enable()
    for inp in inputs:
        builder.build(init, inp)
    pr.disable()
    st = pstats.Stats(pr).stats  # type: ignore[attr-defined]
    calls = sum(nc for (file, _, _), (_, nc, _, _, _) in st.items() if file == "~")
    return calls / len(inputs)


def bench_one(data: Path, steps: int, rounds: int, planner: Int2Planner) -> dict:
    sc = next(iter(Dataset(data)))
    init = planner_initialization_from_scenario(sc)
    last = min(sc.current_index + steps, sc.agents.num_steps)
    inputs = [planner_input_from_scenario(sc, t) for t in range(sc.current_index, last)]
    cfg, intentions = planner.config.features, planner.intentions
    builders = {"before": ReferenceFeatureBuilder(cfg, intentions), "after": FeatureBuilder(cfg, intentions)}
    init_ms = {}
    for name, b in builders.items():
        t = time.perf_counter()
        b.build(init, inputs[0])
        init_ms[name] = (time.perf_counter() - t) * 1e3
    times: dict[str, list[float]] = {name: [] for name in builders}
    for r in range(rounds):  # interleaved step by step, so that both see the same load
        order = list(builders.items())[:: 1 if r % 2 == 0 else -1]
        for inp in inputs:
            for name, b in order:
                t = time.perf_counter()
                b.build(init, inp)
                times[name].append(time.perf_counter() - t)
    identical = all(
        _same(builders["before"].build(init, i), builders["after"].build(init, i)) for i in inputs
    )
    step_ms = {}
    for name, b in builders.items():  # the whole planner step with either builder
        planner.builder = b
        planner.initialize(init)
        ts = []
        for inp in inputs:
            t = time.perf_counter()
            planner.compute_trajectory(inp)
            ts.append(time.perf_counter() - t)
        step_ms[name] = float(np.median(ts) * 1e3)
    calls = _c_calls_per_step(builders["after"], init, inputs)
    floor_ms = calls * _numpy_call_s() * 1e3
    med = {k: float(np.median(v) * 1e3) for k, v in times.items()}
    return {
        "data": str(data.relative_to(ROOT) if data.is_relative_to(ROOT) else data),
        "scenario": sc.scenario_id,
        "lanes": int(sc.map.num_lanes),
        "agents": int(sc.agents.num_agents),
        "routes": 1 + len(sc.route.secondary),
        "steps": len(inputs),
        "rounds": rounds,
        "identical": bool(identical),
        "before_ms": round(med["before"], 3),
        "after_ms": round(med["after"], 3),
        "speedup": round(med["before"] / med["after"], 2),
        "after_p95_ms": round(float(np.percentile(times["after"], 95) * 1e3), 3),
        "init_before_ms": round(init_ms["before"], 1),
        "init_after_ms": round(init_ms["after"], 1),
        "planner_step_before_ms": round(step_ms["before"], 2),
        "planner_step_after_ms": round(step_ms["after"], 2),
        "numpy_c_calls_per_step": round(calls, 1),
        "dispatch_floor_ms": round(floor_ms, 3),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, nargs="+", default=DEFAULT_DATA)
    ap.add_argument("--steps", type=int, default=150)
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    planner = Int2Planner(DEFAULT_CHECKPOINT)
    rows = [bench_one(d, args.steps, args.rounds, planner) for d in args.data]
    for r in rows:
        print(
            f"{r['data']:<28} {r['lanes']:5d} lanes: features/step "
            f"{r['before_ms']:.2f} -> {r['after_ms']:.2f} ms "
            f"({r['speedup']:.1f}x, identical={r['identical']}), first call {r['init_before_ms']:.0f} -> "
            f"{r['init_after_ms']:.0f} ms, planner step {r['planner_step_before_ms']:.1f} -> "
            f"{r['planner_step_after_ms']:.1f} ms, floor {r['dispatch_floor_ms']:.2f} ms "
            f"({r['numpy_c_calls_per_step']:.0f} numpy calls)"
        )
    res = {"machine": platform.processor() or platform.machine(), "rows": rows}
    out = Path(__file__).parent / "results" / "features.json"
    out.write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
