"""What a planner proposes for one recorded scenario, ready to draw (the paper's Fig. 4).

:func:`plan_scenario` runs a planner at the scenario's present exactly as ``int2planner evaluate``
does (:func:`~int2planner.planners.base.initialization_for`, then
:func:`~int2planner.planners.base.planner_input_from_scenario`) and returns a
:class:`ScenarioPlan`: for the learned planner every mode with its confidence, the route intention
points with the route each was sampled from, and the other agents' predicted modes; for planners
that return one trajectory, that trajectory alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from int2planner.errors import InputError
from int2planner.features.config import EgoIntention, FeatureConfig
from int2planner.features.intentions import RoutePath, route_intention_points
from int2planner.geometry import arc_length, project_to_polyline
from int2planner.planners.base import Planner, initialization_for, planner_input_from_scenario
from int2planner.scenario.containers import Route, Scenario
from int2planner.scenario.lanegraph import route_polyline

#: :attr:`ScenarioPlan.intention_route` of a cluster intention point (not sampled from a route)
#: and of a padded (invalid) one.
CLUSTER_ROUTE = -1
NO_ROUTE = -2
INTENTION_MATCH_M = 0.05  # recomputed intention points must lie this close to the model's


@dataclass(frozen=True)
class ScenarioPlan:
    """One planner step on a recorded scenario, global frame [m].

    - ``planner``: the planner's name;
    - ``plans``: (K, T, 2) the ego's plans (K = 1 for planners that return one trajectory, else
      one per intention point, padded ones included); ``scores``: (K,) their confidences (softmax,
      0 on padded modes) or None for a single plan;
    - ``intention_points``: (K, 2) the intention point of each mode, or None;
      ``intention_route``: (K,) int, the route it was sampled from (0 primary, k >= 1 the k-th
      non-empty secondary route), :data:`CLUSTER_ROUTE` or :data:`NO_ROUTE` (padding), or None;
    - ``predictions``: (N, M, Tf, 2) other agents' modes or None; ``prediction_scores``: (N, M);
      ``prediction_agents``: (N,) their rows in ``scenario.agents``.
    """

    planner: str
    plans: np.ndarray
    scores: np.ndarray | None = None
    intention_points: np.ndarray | None = None
    intention_route: np.ndarray | None = None
    predictions: np.ndarray | None = None
    prediction_scores: np.ndarray | None = None
    prediction_agents: np.ndarray | None = None

    @property
    def is_multimodal(self) -> bool:
        return self.scores is not None

    def ranked(self, k: int) -> np.ndarray:
        """Indices of the ``k`` most confident valid modes, most confident first (``[0]`` for a
        single plan)."""
        if self.scores is None:
            return np.arange(min(k, len(self.plans)))
        order = np.argsort(-self.scores, kind="stable")
        if self.intention_route is not None:
            order = order[self.intention_route[order] != NO_ROUTE]
        return order[:k]


def _route_paths(route: Route, map_data, origin_xy: np.ndarray) -> list[RoutePath]:
    """The route polylines the feature builder samples intention points from (global frame)."""
    lanes = [np.asarray(route.primary)] + [
        np.asarray(route.secondary[i]) for i in range(len(route.secondary))
    ]
    paths = []
    for r in lanes:
        if not len(r):
            continue
        pts = route_polyline(map_data, r)
        if len(pts) < 2:
            pts = np.concatenate([pts, pts + 1e-3])
        s = arc_length(pts)
        s0, _ = project_to_polyline(pts, s, origin_xy)
        paths.append(RoutePath(points=pts, s=s, s0=s0))
    return paths


def intention_routes(
    scenario: Scenario, config: FeatureConfig, points: np.ndarray, valid: np.ndarray
) -> np.ndarray:
    """(Nq,) the route each intention point (``points`` (Nq, 2) global, ``valid`` (Nq,)) of the ego
    at the scenario's present was sampled from: 0 primary, k >= 1 the k-th non-empty secondary
    route; :data:`NO_ROUTE` for invalid points, :data:`CLUSTER_ROUTE` for cluster points.

    Replays :func:`~int2planner.features.intentions.route_intention_points` route by route (it
    takes the routes in order, so the first ``n_j`` points come from the first ``j`` routes); where
    the replay does not reproduce the model's points, each point goes to the nearest route.
    """
    out = np.full(len(points), NO_ROUTE, np.int64)
    if config.ego_intention == EgoIntention.CLUSTER:
        out[valid] = CLUSTER_ROUTE
        return out
    origin = scenario.agents.xy[scenario.ego_index, scenario.current_index].astype(np.float64)
    paths = _route_paths(scenario.route, scenario.map, origin)
    if config.ego_intention == EgoIntention.ROUTE_PRIMARY:
        paths = paths[:1]
    args = (config.intention_spacing_m, config.intention_range_m, config.num_ego_intentions)
    replay = np.zeros((0, 2))
    ends = []
    for j in range(1, len(paths) + 1):
        replay, v = route_intention_points(paths[:j], *args)
        ends.append(int(v.sum()))
    n = int(valid.sum())
    if not ends or not np.all(valid[:n]):
        matches = False
    else:
        matches = ends[-1] == n and bool(
            np.all(np.linalg.norm(replay[:n] - points[:n], axis=1) < INTENTION_MATCH_M)
        )
    if matches:
        start = 0
        for r, end in enumerate(ends):
            out[start:end] = r
            start = end
        return out
    for i in np.flatnonzero(valid):  # fallback: the nearest route (e.g. the builder's fallback point)
        d = [project_to_polyline(p.points, p.s, points[i])[1] for p in paths]
        out[i] = int(np.argmin(d)) if d else 0
    return out


def _rows_of(scenario: Scenario, ids: np.ndarray) -> np.ndarray:
    index = {str(k): i for i, k in enumerate(scenario.agents.ids.tolist())}
    return np.array([index.get(str(k), -1) for k in ids.tolist()], np.int64)


def plan_scenario(planner: Planner, scenario: Scenario, name: str | None = None) -> ScenarioPlan:
    """Run ``planner`` at ``scenario``'s present and collect what it proposes.

    Raises :class:`InputError` when the planner needs a route and the scenario has none.
    """
    from int2planner.planners.int2planner import Int2Planner

    name = name or planner.name
    if planner.needs_route and len(scenario.route.primary) == 0:
        raise InputError(f"--planner {name}: scenario {scenario.scenario_id} has no route to plan along")
    planner.initialize(initialization_for(planner, scenario))
    planner_input = planner_input_from_scenario(scenario)
    if isinstance(planner, Int2Planner):
        out = planner.infer(planner_input)
        routes = intention_routes(
            scenario, planner.config.features, out.ego_intention, out.ego_intention_valid
        )
        return ScenarioPlan(
            planner=name,
            plans=out.plans,
            scores=np.asarray(out.plan_scores, np.float64),
            intention_points=out.ego_intention,
            intention_route=routes,
            predictions=out.predictions,
            prediction_scores=out.prediction_scores,
            prediction_agents=None if out.predictions is None else np.asarray(out.prediction_agents),
        )
    traj = planner.compute_trajectory(planner_input)
    preds = planner.last_predictions()
    rows = None if preds is None else _rows_of(scenario, preds.agent_ids)
    keep = None if rows is None else rows >= 0
    return ScenarioPlan(
        planner=name,
        plans=traj.xy[None].astype(np.float64),
        predictions=None if preds is None else np.asarray(preds.trajectories)[keep],
        prediction_scores=None if preds is None else np.asarray(preds.scores)[keep],
        prediction_agents=None if rows is None else rows[keep],
    )


__all__ = ["CLUSTER_ROUTE", "NO_ROUTE", "ScenarioPlan", "intention_routes", "plan_scenario"]
