"""Open-loop evaluation of a planner over a dataset: the ``int2planner evaluate`` JSON.

Each scenario is planned once, at its present, from the same :class:`PlannerInput` a simulator
would give. Plans are compared with the logged ego future over up to 8 s (80 steps; fewer where a
scenario's future is shorter). Metrics (all means over scenarios; ``by_type`` counts a scenario
under each of its types):

- ``plan_ade`` / ``plan_fde`` [m]: the plan's average / final displacement error;
- ``miss_rate``: fraction of scenarios whose plan FDE exceeds 2 m (the standard miss definition);
- ``ols``: nuPlan's open-loop score (:func:`int2planner.metrics.open_loop.open_loop_score`);
- ``pred_minade6`` / ``pred_minfde6`` [m]: per scenario the mean over predicted agents (not the
  ego) with a valid future of the min over the 6 modes kept by endpoint NMS, then the mean over
  scenarios; null for planners whose ``last_predictions()`` is None.

A scenario fails (listed in ``failed`` with its reason and types, as in closed loop) when the
planner raises, returns something that is not a valid :class:`Trajectory`, or returns a plan that
does not cover the evaluated horizon (the logged future's valid steps, up to 8 s): a shorter plan
is never compared over its own, easier length. A failed scenario counts as 0 in ``ols`` and as a
miss in ``miss_rate``; it has no displacement error, so ``plan_ade`` / ``plan_fde`` and the
prediction errors are means over the scored scenarios only (``scored`` says how many).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np
from tqdm import tqdm

from int2planner.errors import InputError
from int2planner.metrics.open_loop import (
    MISS_THRESHOLD_M,
    OpenLoopScoreConfig,
    open_loop_score,
    plan_errors,
    prediction_errors,
)
from int2planner.planners.base import Planner, Trajectory, initialization_for, planner_input_from_scenario
from int2planner.scenario.containers import Scenario
from int2planner.scenario.types import AgentState

FUTURE_STEPS = 80  # 8 s at 10 Hz
METRIC_KEYS = ("plan_ade", "plan_fde", "pred_minade6", "pred_minfde6", "miss_rate", "ols")


class PlanFailedError(Exception):
    """A scenario's plan cannot be scored (the reason is the message)."""


def _checked_plan(traj: object, horizon: int) -> np.ndarray:
    """(FUTURE_STEPS, 3) the plan's poses, or :class:`PlanFailedError` if ``traj`` is not a valid
    :class:`Trajectory` or has fewer than ``horizon`` steps."""
    if not isinstance(traj, Trajectory):
        raise PlanFailedError(f"planner returned {type(traj).__name__}, not a Trajectory")
    try:
        traj.validate()
    except ValueError as e:
        raise PlanFailedError(str(e)) from None
    if traj.num_steps < horizon:
        raise PlanFailedError(
            f"plan has {traj.num_steps} steps ({traj.num_steps * traj.dt:.1f} s), the evaluated "
            f"horizon is {horizon} steps ({horizon * traj.dt:.1f} s)"
        )
    plan = np.zeros((FUTURE_STEPS, 3))
    n = min(traj.num_steps, FUTURE_STEPS)
    plan[:n] = traj.poses[:n]
    return plan


def _expert_future(scenario: Scenario, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """(steps, 3) logged ego poses after the present and (steps,) validity."""
    t0 = scenario.current_index
    ego = scenario.ego_states[t0 + 1 : t0 + 1 + steps]
    valid_ego = scenario.agents.valid[scenario.ego_index, t0 + 1 : t0 + 1 + steps]
    poses = np.zeros((steps, 3))
    valid = np.zeros(steps, bool)
    poses[: len(ego)] = ego[:, [AgentState.X, AgentState.Y, AgentState.HEADING]]
    valid[: len(ego)] = valid_ego
    return poses, valid


def _scenario_prediction_errors(planner: Planner, scenario: Scenario) -> tuple[float, float] | None:
    preds = planner.last_predictions()
    if preds is None:
        return None
    a = scenario.agents
    row = {aid: i for i, aid in enumerate(a.ids.tolist())}
    ego_id = str(a.ids[scenario.ego_index])
    keep = [k for k, aid in enumerate(preds.agent_ids.tolist()) if aid in row and aid != ego_id]
    if not keep:
        return (np.nan, np.nan)
    rows = np.array([row[preds.agent_ids[k]] for k in keep])
    t0 = scenario.current_index
    steps = preds.trajectories.shape[2]
    gt = np.zeros((len(rows), steps, 2))
    gt_valid = np.zeros((len(rows), steps), bool)
    fut = a.xy[rows, t0 + 1 : t0 + 1 + steps]
    gt[:, : fut.shape[1]] = fut
    gt_valid[:, : fut.shape[1]] = a.valid[rows, t0 + 1 : t0 + 1 + steps]
    ade, fde = prediction_errors(preds.trajectories[keep], preds.scores[keep], gt, gt_valid)
    has = np.isfinite(ade)
    if not has.any():
        return (np.nan, np.nan)
    return float(ade[has].mean()), float(fde[has].mean())


def _mean(x: np.ndarray) -> float | None:
    x = x[np.isfinite(x)]
    return float(x.mean()) if x.size else None


def _summary(idx: np.ndarray, cols: dict[str, np.ndarray], failed: np.ndarray) -> dict[str, Any]:
    out: dict[str, Any] = {"scenarios": len(idx), "scored": int((~failed[idx]).sum())}
    for k in METRIC_KEYS:
        out[k] = _mean(cols[k][idx])
    return out


def evaluate_planner(
    scenarios: Iterable[Scenario],
    planner: Planner,
    planner_name: str,
    total: int | None = None,
    progress: bool = True,
    score_config: OpenLoopScoreConfig | None = None,
) -> dict[str, Any]:
    """The ``evaluate`` JSON for ``planner`` over ``scenarios`` (streamed; one plan each)."""
    plans: list[np.ndarray] = []
    experts: list[np.ndarray] = []
    valids: list[np.ndarray] = []
    preds: list[tuple[float, float] | None] = []
    types: list[tuple[str, ...]] = []
    failures: list[dict[str, Any]] = []
    failed_rows: list[bool] = []
    for sc in tqdm(scenarios, total=total, disable=not progress, desc=f"evaluate {planner_name}", unit="scn"):
        if planner.needs_route and len(sc.route.primary) == 0:
            raise InputError(
                f"--data: scenario {sc.scenario_id} has no route; planner {planner_name} needs routes"
            )
        expert, valid = _expert_future(sc, FUTURE_STEPS)
        horizon = int(np.flatnonzero(valid)[-1]) + 1 if valid.any() else 0
        pred: tuple[float, float] | None = None
        ok = True
        try:
            try:
                planner.initialize(initialization_for(planner, sc))
                traj = planner.compute_trajectory(planner_input_from_scenario(sc))
            except Exception as e:  # the planner's own error: this scenario fails, the run goes on
                raise PlanFailedError(f"planner raised {type(e).__name__}: {e}") from None
            plan = _checked_plan(traj, horizon)
            pred = _scenario_prediction_errors(planner, sc)
        except PlanFailedError as e:
            ok = False
            failures.append({"id": sc.scenario_id, "types": list(sc.types), "error": str(e)})
            plan, valid = np.zeros((FUTURE_STEPS, 3)), np.zeros(FUTURE_STEPS, bool)
        failed_rows.append(not ok)
        plans.append(plan)
        experts.append(expert)
        valids.append(valid)
        preds.append(pred)
        types.append(tuple(sc.types))
    if not plans:
        raise InputError("--data: no scenarios to evaluate (empty dataset or split)")
    plan_a, expert_a, valid_a = np.stack(plans), np.stack(experts), np.stack(valids)  # (S, 80, 3)
    failed = np.array(failed_rows, bool)  # (S,)
    ade, fde = plan_errors(plan_a, expert_a, valid_a)
    ols = open_loop_score(plan_a, expert_a, valid_a, score_config or OpenLoopScoreConfig())["ols"]
    ade[failed], fde[failed] = np.nan, np.nan
    has_pred = any(p is not None for p in preds)
    pred_a = np.array([p if p is not None else (np.nan, np.nan) for p in preds], float).reshape(-1, 2)
    miss = np.where(np.isfinite(fde), (fde > MISS_THRESHOLD_M).astype(float), np.nan)
    cols = {
        "plan_ade": ade,
        "plan_fde": fde,
        "miss_rate": np.where(failed, 1.0, miss),
        "ols": np.where(failed, 0.0, ols),
        "pred_minade6": pred_a[:, 0] if has_pred else np.full(len(plans), np.nan),
        "pred_minfde6": pred_a[:, 1] if has_pred else np.full(len(plans), np.nan),
    }
    result: dict[str, Any] = {"planner": planner_name}
    result.update(_summary(np.arange(len(plans)), cols, failed))
    by_type: dict[str, Any] = {}
    for name in sorted({t for ts in types for t in ts}):
        idx = np.array([i for i, ts in enumerate(types) if name in ts])
        by_type[name] = _summary(idx, cols, failed)
    result["by_type"] = by_type
    result["failed"] = failures
    return result
