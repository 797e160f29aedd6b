"""Int2Planner*: the learned plan, post-processed by rules (the paper's appendix, "Post-Processing").

The paper says only: "a reference line is generated from the route path to constrain the lateral
displacement of the planning trajectory. Then, collision detection is performed between the
prediction trajectory and the planning trajectory. The final planned trajectory is generated
through iterative optimization based on these constrains." The rest is our design
(docs/hybrid.md, with every parameter of :class:`HybridConfig`). Each step, for the plausible
ego modes of the model (among the ``candidates`` most confident, those at least
``plausible_ratio`` x as confident as the best), furthest-reaching first:

1. **reference line**: PDM-Closed's route centreline (:meth:`PDMClosedPlanner.reference_line`);
   the plan's points are projected onto it: arc length ``s*(t)`` and lateral offset ``d*(t)``;
2. **lateral constraint**: ``d*`` clipped to ``+-lateral_limit_m``, fitted smooth from the ego's
   present offset (least squares with penalties on its second and third differences), and changed
   by at most ``max_lateral_slope`` per metre of progress (a car cannot move sideways standing);
3. **collision detection against the model's own predictions** (not the logged future): every
   predicted mode of an agent with confidence >= ``min_prediction_score`` (the most likely one
   always), and agents the model did not predict at constant velocity, give at each time the
   interval of reference arc length where the ego's box would overlap theirs. An agent that
   enters the ego's corridor going its way (within ``aligned_angle_rad`` of the path: a leader or
   a merger) bounds it, unless the learned plan is past that interval by then (it goes first):
   the ego stays ``hard_gap_m`` behind it (an upper bound ``ub(t)`` on ``s(t)``, kept monotone),
   and the fit's target ``gap_m`` + ``headway_s`` x the agent's speed along the path (a soft cap,
   so that a follower that is too close falls back smoothly instead of braking at once).
   Crossing and oncoming agents are left to the exact check of step 5. Red-light stop lines the
   ego can still stop at bound it too;
4. **longitudinal optimisation**: ``s(t)`` fitted to ``s*(t)`` by bounded linear least squares
   (an active-set quadratic program) with acceleration and jerk penalties, from the present speed
   and acceleration, within ``[s_ego, ub(t)]``;
5. **check and iterate**: the trajectory's boxes are tested against the predicted boxes in 2-D at
   every 0.1 s, every mode of confidence >= ``mode_floor``; an agent counts where its modes that
   hit the ego are together ``collision_mass`` likely (agents behind the ego and those
   overlapping it now are not its to avoid); a collision at step k caps ``s`` from step k on
   further behind where it collided; a corner outside the drivable area (the metric's geometry)
   halves the lateral limit. At most ``max_iterations`` rounds.

A standing ego's plan that waits before it drives off is first shifted to drive off now
(``remove_start_delay``: the learned plans copy the logged drivers' start-up delay, which,
replanned every 0.1 s, never ends; measured in docs/closed_loop.md).

Of the candidates that end free of predicted collisions and inside the drivable area, the one
that gets furthest along the reference line is returned (``selection="progress"``, PDM-Closed's
preference for progress among safe proposals, applied to the model's own plausible modes; a
plan that reaches less than a clean result already made is not post-processed at all);
``selection="confidence"`` returns the most confident clean one instead. If none is clean, the
one whose first predicted collision is latest. The model's plan
is always the starting point: without obstacles, red lights or lateral excursions the result is
the plan, smoothed.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from int2planner.dynamics import VehicleParams
from int2planner.geometry import box_corners, boxes_overlap, relative_angle, wrap_angle
from int2planner.metrics.closed_loop.episode import REAR_AXLE_TO_CENTER_FRACTION
from int2planner.metrics.closed_loop.ttc import BEHIND_ANGLE_RAD
from int2planner.planners.base import (
    DT_S,
    Planner,
    PlannerInitialization,
    PlannerInput,
    Predictions,
    Trajectory,
)
from int2planner.planners.common import Path, RoutePath, ego_accel, ego_kinematics, red_light_stops
from int2planner.planners.int2planner import Int2Planner, Int2PlannerOutputs
from int2planner.planners.pdm_closed import PDMClosedPlanner
from int2planner.scenario.types import AgentState

SELECTIONS = ("confidence", "progress")
_REACH_SLACK_M = 1.0  # a learned plan this much short of a clean result's progress is still made


@dataclass(frozen=True)
class HybridConfig:
    """Int2Planner*'s post-processing settings. Units: m, s, m/s, m/s^2."""

    candidates: int = 6  # the most confident ego modes post-processed
    # which clean candidate is returned: "confidence" (the most confident) or "progress" (the one
    # that gets furthest along the reference line in the horizon, among the modes at least
    # ``plausible_ratio`` x as confident as the most confident one)
    selection: str = "progress"
    plausible_ratio: float = 0.5
    lateral_limit_m: float = 0.5  # |offset| from the reference line a plan may keep
    lateral_accel_weight: float = 4.0  # penalties of the lateral fit (per 0.1 s step, squared)
    lateral_jerk_weight: float = 1.0
    max_lateral_slope: float = 0.25  # lateral change per metre of progress
    accel_weight: float = 1.0  # longitudinal fit: acceleration penalty [1/(m/s^2)^2 per m^2]
    jerk_weight: float = 0.3  # and jerk penalty [1/(m/s^3)^2 per m^2]
    min_prediction_score: float = 0.3  # agent modes this likely bound the ego along the reference
    mode_floor: float = 0.05  # modes below this are ignored (each agent's most likely one never)
    collision_mass: float = 0.3  # an agent's modes that hit the ego must be this likely together
    gap_m: float = 2.0  # the fit's target keeps this to a predicted agent ahead, bumper to bumper
    hard_gap_m: float = 0.5  # and the ego never comes closer than this (a hard bound)
    headway_s: float = 1.0  # plus this times the agent's speed along the path (soft)
    corridor_margin_m: float = 0.3  # lateral margin of the ego's swept corridor
    aligned_angle_rad: float = float(np.deg2rad(60.0))  # agents this close to the path's heading are followed
    respect_red_lights: bool = True
    stop_decel: float = 4.0  # a red light is obeyed where the ego can stop at this deceleration
    # a standing ego's plan that waits and then drives off starts driving now (the learned plans
    # copy the logged drivers' start-up delay, which replanned every 0.1 s never ends:
    # docs/closed_loop.md); the checks above still hold it where something is in the way
    remove_start_delay: bool = True
    start_speed: float = 0.5  # below this present speed the ego stands
    start_move_m: float = 0.1  # the plan drives off where it has moved this far
    start_min_go_m: float = 2.0  # and only plans that move this far within their horizon
    max_iterations: int = 5
    backoff_m: float = 1.5  # a 2-D collision at step k caps s at (s_k - backoff x round) from k on
    drivable_tolerance_m: float = 0.2  # corners this far outside the drivable area fail a candidate
    st_every_steps: int = 5  # the reference-line interval check every 0.5 s (2-D check: every step)
    vehicle: VehicleParams = field(default_factory=VehicleParams)

    def __post_init__(self) -> None:
        if self.candidates < 1 or self.max_iterations < 1 or self.st_every_steps < 1:
            raise ValueError("HybridConfig: candidates, max_iterations and st_every_steps must be >= 1")
        if self.selection not in SELECTIONS:
            raise ValueError(f"HybridConfig: selection must be one of {SELECTIONS}, not {self.selection!r}")
        if not 0.0 <= self.plausible_ratio <= 1.0:
            raise ValueError("HybridConfig: plausible_ratio must be in [0, 1]")
        if self.lateral_limit_m < 0 or self.gap_m < 0 or self.headway_s < 0:
            raise ValueError("HybridConfig: lateral_limit_m, gap_m and headway_s must be >= 0")


@dataclass(frozen=True)
class AgentModes:
    """The other agents' futures the post-processing checks, one row per agent mode:
    ``boxes`` (K, T, 5) x, y, heading, half length, half width [m, rad] at 0.1 s steps from 0.1 s;
    ``owner`` (K,) the agent's row in the history; ``prob`` (K,) the mode's confidence;
    ``in_interval`` (K,) bool: likely enough (``min_prediction_score``) to bound the ego along
    the reference line."""

    boxes: np.ndarray
    owner: np.ndarray
    prob: np.ndarray
    in_interval: np.ndarray


@dataclass(frozen=True)
class CandidateResult:
    """One post-processed mode: ``poses`` (T, 3), the model's ``mode`` and ``confidence``, whether
    it ended ``collision_free`` (against the predictions) and ``inside`` the drivable area, the time
    of its first predicted collision [s] (inf if none), ``iterations`` used, ``capped`` (T,) bool:
    steps where a constraint (an agent ahead or a red light) held ``s`` back."""

    poses: np.ndarray
    mode: int
    confidence: float
    collision_free: bool
    inside: bool
    first_collision_s: float
    iterations: int
    capped: np.ndarray
    progress_m: float = 0.0  # arc length along the reference line at the horizon's end [m]


def profile_matrix(steps: int, dt: float, order: int) -> tuple[np.ndarray, np.ndarray]:
    """Finite differences of ``order`` (2: acceleration, 3: jerk) of x_1..x_T at 0.1 s steps,
    split into the part on the unknowns (T, T) and on the known x_-2, x_-1, x_0 (T, 3)."""
    coef = {2: np.array([1.0, -2.0, 1.0]), 3: np.array([1.0, -3.0, 3.0, -1.0])}[order] / dt**order
    full = np.zeros((steps, steps + 3))  # columns: x_-2, x_-1, x_0, x_1 .. x_T
    for k in range(steps):  # row k: the difference ending at x_{k+1}
        hi = k + 3  # column of x_{k+1}
        full[k, hi - len(coef) + 1 : hi + 1] = coef[::-1]
    return full[:, 3:], full[:, :3]


@functools.lru_cache(maxsize=16)
def _normal_equations(steps: int, dt: float, accel_weight: float, jerk_weight: float):
    """H (T, T) = A^T A of :func:`fit_profile`'s least squares and the map from the known past
    (3,) to its part of A^T b, (T, 3); cached per settings (the same every step)."""
    a_acc, k_acc = profile_matrix(steps, dt, 2)
    a_jerk, k_jerk = profile_matrix(steps, dt, 3)
    h = np.eye(steps) + accel_weight * a_acc.T @ a_acc + jerk_weight * a_jerk.T @ a_jerk
    known_to_g = -(accel_weight * a_acc.T @ k_acc + jerk_weight * a_jerk.T @ k_jerk)
    return h, known_to_g


def bounded_quadratic(h: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """argmin 0.5 x^T h x - g^T x subject to lo <= x <= hi, for a positive definite ``h`` (T, T):
    block principal pivoting (every variable on the wrong side of its bound or multiplier
    swapped at once; a few small solves), and where that cycles the primal active-set method
    (Nocedal & Wright, Algorithm 16.3) from the clipped result. Equal to
    :func:`scipy.optimize.lsq_linear` on the same problem (tests/test_hybrid.py), and cheaper
    (benchmarks/bench_hybrid.py)."""
    n = len(g)
    x = np.linalg.solve(h, g)
    at_hi, at_lo = x > hi, x < lo
    pinned = hi - lo <= 1e-12
    for _ in range(12):  # block principal pivoting: swap every wrong variable at once
        x = _solve_fixed(h, g, lo, hi, at_hi, at_lo)
        free = ~(at_hi | at_lo)
        grad = h @ x - g
        up, down = free & (x > hi + 1e-9), free & (x < lo - 1e-9)
        release = ~pinned & ((at_hi & (grad > 1e-9)) | (at_lo & (grad < -1e-9)))
        if not (up.any() or down.any() or release.any()):
            return np.clip(x, lo, hi)  # optimal (KKT)
        at_hi = (at_hi & ~release) | up
        at_lo = (at_lo & ~release) | down
    # no convergence (it can cycle): the primal active-set method from a feasible point
    x = np.clip(x, lo, hi)  # a feasible start with its working set
    at_hi, at_lo = at_hi & (x >= hi), at_lo & (x <= lo)
    for _ in range(10 * n):
        fixed = at_hi | at_lo
        free = ~fixed
        target = x.copy()
        if free.any():
            rhs = g[free] - h[np.ix_(free, fixed)] @ x[fixed]
            target[free] = np.linalg.solve(h[np.ix_(free, free)], rhs)
        step = target - x
        if np.max(np.abs(step), initial=0.0) > 1e-12:  # move towards it, stop at the first bound
            with np.errstate(divide="ignore", invalid="ignore"):
                room = np.where(step > 0, (hi - x) / step, np.where(step < 0, (lo - x) / step, np.inf))
            room = np.where(free, room, np.inf)
            alpha = min(1.0, float(np.min(room)))
            x = x + alpha * step
            if alpha < 1.0:
                j = int(np.argmin(room))
                x[j] = hi[j] if step[j] > 0 else lo[j]
                at_hi[j], at_lo[j] = step[j] > 0, step[j] < 0
                continue
        grad = h @ x - g  # at an upper bound the objective must want x higher (grad <= 0)
        wrong = np.where(at_hi, grad, 0.0) - np.where(at_lo, grad, 0.0)
        wrong[hi - lo <= 1e-12] = 0.0  # lo == hi: pinned
        j = int(np.argmax(wrong))
        if wrong[j] <= 1e-9:
            break
        at_hi[j] = at_lo[j] = False
    return np.clip(x, lo, hi)


def _solve_fixed(
    h: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray, at_hi: np.ndarray, at_lo: np.ndarray
) -> np.ndarray:
    """The minimiser with the variables ``at_hi`` / ``at_lo`` fixed at their bounds."""
    fixed = at_hi | at_lo
    free = ~fixed
    x = np.where(at_hi, hi, np.where(at_lo, lo, 0.0))
    if free.any():
        x[free] = np.linalg.solve(h[np.ix_(free, free)], g[free] - h[np.ix_(free, fixed)] @ x[fixed])
    return x


def fit_profile(
    target: np.ndarray,
    x0: float,
    v0: float,
    a0: float,
    accel_weight: float,
    jerk_weight: float,
    lower: np.ndarray | float | None = None,
    upper: np.ndarray | None = None,
    dt: float = DT_S,
) -> np.ndarray:
    """x_1..x_T (T,) closest to ``target`` (T,) with penalties on acceleration and jerk
    (sum of squares, weighted), from the present x0, rate v0 and its rate a0 (the past
    extrapolated at constant a0), within ``[lower, upper]`` (:func:`bounded_quadratic`)."""
    t = len(target)
    known = np.array([x0 - 2 * v0 * dt + 2 * a0 * dt * dt, x0 - v0 * dt + 0.5 * a0 * dt * dt, x0])
    h, known_to_g = _normal_equations(t, float(dt), float(accel_weight), float(jerk_weight))
    g = np.asarray(target, float) + known_to_g @ known
    if lower is None and upper is None:
        return np.linalg.solve(h, g)
    lo = np.broadcast_to(-np.inf if lower is None else np.asarray(lower, float), (t,))
    hi = np.full(t, np.inf) if upper is None else np.maximum(np.asarray(upper, float), lo)
    return bounded_quadratic(h, g, lo, hi)


def _boxes_corners(boxes: np.ndarray) -> np.ndarray:
    """(..., 4, 2) corners of boxes (..., 5): x, y, heading, half length, half width."""
    return box_corners(boxes[..., :2], boxes[..., 2], 2.0 * boxes[..., 3], 2.0 * boxes[..., 4])


def _headings_along(
    xy: np.ndarray, heading0: np.ndarray, baseline_steps: int = 5, min_move_m: float = 0.5
) -> np.ndarray:
    """(N, T - 1) headings of trajectories ``xy`` (N, T, 2) whose column 0 is the present: at
    each step the direction of the displacement over the last ``baseline_steps`` (0.5 s) where
    that is ``min_move_m`` or more, else the last such direction (from ``heading0`` (N,)).
    Predicted points jitter by centimetres, so one-step directions of a slow or standing agent
    would be random (and a random heading inflates its box's extent across the ego's path)."""
    back = np.maximum(np.arange(xy.shape[1]) - baseline_steps, 0)
    d = xy - xy[:, back]  # (N, T, 2)
    moving = np.linalg.norm(d, axis=-1) >= min_move_m
    raw = np.arctan2(d[..., 1], d[..., 0])
    raw[:, 0], moving[:, 0] = heading0, True
    idx = np.where(moving, np.arange(raw.shape[1])[None], 0)
    idx = np.maximum.accumulate(idx, axis=1)
    return np.take_along_axis(raw, idx, axis=1)[:, 1:]


class Int2PlannerHybrid(Planner):
    """Int2Planner* (see the module docstring): an :class:`Int2Planner` plus post-processing."""

    name = "int2planner_hybrid"
    needs_route = True

    def __init__(self, model: Int2Planner, config: HybridConfig | None = None):
        self.model = model
        self.config = config or HybridConfig()
        self._pdm = PDMClosedPlanner(vehicle=self.config.vehicle)  # reference line, drivable area
        self._init: PlannerInitialization | None = None
        self.last_candidates: list[CandidateResult] = []
        self.last_choice: int = -1
        self.last_outputs: Int2PlannerOutputs | None = None

    def initialize(self, initialization: PlannerInitialization) -> None:
        self._init = initialization
        self.model.initialize(initialization)
        self._pdm.initialize(initialization)
        self.last_candidates, self.last_choice, self.last_outputs = [], -1, None

    def last_predictions(self) -> Predictions | None:
        return self.model.last_predictions()

    # -- agents -----------------------------------------------------------------------------------
    def _agent_boxes(self, planner_input: PlannerInput, out: Int2PlannerOutputs, steps: int) -> AgentModes:
        """The other agents over the plan's steps: every predicted mode of confidence >=
        ``mode_floor`` (and each agent's most likely one), and agents the model did not predict
        at constant velocity from their present state (confidence 1)."""
        h, t, e = planner_input.history, planner_input.present, planner_input.ego_index
        cfg = self.config
        rows: list[np.ndarray] = []
        probs: list[np.ndarray] = []
        in_interval: list[np.ndarray] = []
        owners: list[np.ndarray] = []
        predicted = np.zeros(h.num_agents, bool)
        if out.predictions is not None and out.prediction_scores is not None and len(out.prediction_agents):
            preds = out.predictions[:, :, :steps]  # (A, M, T, 2)
            if preds.shape[2] < steps:  # hold the last position past the predicted horizon
                pad = np.repeat(preds[:, :, -1:], steps - preds.shape[2], axis=2)
                preds = np.concatenate([preds, pad], axis=2)
            scores = out.prediction_scores
            top = scores == scores.max(axis=1, keepdims=True)
            a_idx, m_idx = np.nonzero((scores >= cfg.mode_floor) | top)
            probs.append(scores[a_idx, m_idx])
            in_interval.append((scores[a_idx, m_idx] >= cfg.min_prediction_score) | top[a_idx, m_idx])
            agents_of = out.prediction_agents[a_idx]
            owners.append(agents_of)
            agents = agents_of
            predicted[out.prediction_agents] = True
            st = h.states[agents, t]
            xy = np.concatenate([st[:, None, AgentState.X : AgentState.Y + 1], preds[a_idx, m_idx]], axis=1)
            heading = _headings_along(xy, st[:, AgentState.HEADING])
            b = np.empty((len(agents), steps, 5))
            b[..., :2], b[..., 2] = xy[:, 1:], heading
            b[..., 3], b[..., 4] = 0.5 * h.length[agents, None], 0.5 * h.width[agents, None]
            rows.append(b)
        cv = np.flatnonzero(h.valid[:, t] & ~predicted & (np.arange(h.num_agents) != e))
        if len(cv):
            st = h.states[cv, t]
            tt = (np.arange(steps) + 1) * DT_S
            b = np.empty((len(cv), steps, 5))
            b[..., 0] = st[:, None, AgentState.X] + st[:, None, AgentState.VX] * tt
            b[..., 1] = st[:, None, AgentState.Y] + st[:, None, AgentState.VY] * tt
            b[..., 2] = st[:, None, AgentState.HEADING]
            b[..., 3], b[..., 4] = 0.5 * h.length[cv, None], 0.5 * h.width[cv, None]
            rows.append(b)
            probs.append(np.ones(len(cv)))
            in_interval.append(np.ones(len(cv), bool))
            owners.append(cv)
        if not rows:
            return AgentModes(np.zeros((0, steps, 5)), np.zeros(0, np.int64), np.zeros(0), np.zeros(0, bool))
        return AgentModes(
            np.concatenate(rows), np.concatenate(owners), np.concatenate(probs), np.concatenate(in_interval)
        )

    # -- constraints ------------------------------------------------------------------------------
    def _interval_bound(
        self,
        centre: Path,
        s_ego: float,
        target_s: np.ndarray,
        target_d: np.ndarray,
        agents: np.ndarray,
        ego_len: float,
        ego_wid: float,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Bounds (T,) on the ego's arc length from the agents' intervals on the reference line
        (module docstring, step 3), inf where nothing bounds it, both monotone non-decreasing:
        the hard one keeps ``hard_gap_m`` to the interval; the soft one ``gap_m`` and the headway
        (``headway_s`` x the agent's speed along the path), and only caps the fit's target (a
        follower that is too close falls back smoothly, it does not brake at once).
        ``target_d`` (T,): the plan's lateral offsets, where the ego's box is centred across."""
        cfg = self.config
        steps = len(target_s)
        ub = np.full(steps, np.inf)
        if len(agents) == 0:
            return ub, ub.copy()
        ks = np.arange(cfg.st_every_steps - 1, steps, cfg.st_every_steps)
        if ks[-1] != steps - 1:
            ks = np.append(ks, steps - 1)
        b = agents[:, ks]  # (K, S, 5)
        s_a, lat = centre.project(b[..., :2].reshape(-1, 2))
        s_a, lat = s_a.reshape(b.shape[:2]), lat.reshape(b.shape[:2])
        path_h = centre.interpolate(s_a)[..., 2]
        dh = wrap_angle(b[..., 2] - path_h)
        lat_ext = np.abs(b[..., 3] * np.sin(dh)) + np.abs(b[..., 4] * np.cos(dh))
        lon_ext = np.abs(b[..., 3] * np.cos(dh)) + np.abs(b[..., 4] * np.sin(dh))
        on = np.abs(lat - target_d[ks][None]) <= lat_ext + 0.5 * ego_wid + cfg.corridor_margin_m
        s_lo = s_a - lon_ext - 0.5 * ego_len
        s_hi = s_a + lon_ext + 0.5 * ego_len
        ahead = s_lo > s_ego  # an interval that holds the ego now is not its to avoid by braking
        # an agent behind the ego in its corridor now (a follower) reaches the space ahead only
        # through the ego: it is the follower's to yield, as nuPlan's at-fault rule says, not a
        # bound (a follower predicted to drive on kept a standing ego stuck: docs/hybrid.md)
        s_now, lat_now = centre.project(agents[:, 0, :2])
        behind_now = (s_now < s_ego) & (
            np.abs(lat_now - target_d[0]) <= lat_ext[:, 0] + 0.5 * ego_wid + cfg.corridor_margin_m
        )
        ahead &= ~behind_now[:, None]
        # agents going the ego's way (leaders, mergers); crossing and oncoming ones are left to the
        # exact 2-D check, which the interval's box-extent approximation overstates for them
        aligned = np.abs(dh) < cfg.aligned_angle_rad
        enters = on & ahead & aligned
        # the learned plan goes first when it is past the interval by the time the agent enters
        # the corridor; otherwise the ego yields to it for as long as it is there
        first = np.argmax(enters, axis=1)  # (K,) first sample in the corridor
        rows = np.arange(len(b))
        not_passed = (target_s[ks][first] <= s_hi[rows, first])[:, None]
        # the agent's own speed along the path: a follower's distance at steady state
        v_along = np.gradient(s_a, ks * DT_S, axis=1) if len(ks) > 1 else np.zeros_like(s_a)
        counts = enters & not_passed
        hard = np.where(counts, s_lo - cfg.hard_gap_m, np.inf).min(axis=0)  # (S,)
        follow = s_lo - cfg.gap_m - cfg.headway_s * np.maximum(v_along, 0.0)
        soft = np.where(counts, follow, np.inf).min(axis=0)
        # each sample bounds the steps up to it; monotone: behind x at t -> behind x before t
        idx = np.clip(np.searchsorted(ks, np.arange(steps)), 0, len(ks) - 1)
        out = []
        for cap in (hard, soft):
            out.append(np.minimum.accumulate(cap[::-1])[::-1][idx])
        return out[0], out[1]

    def _red_light_bound(
        self, rp: RoutePath, s_ego: float, speed: float, planner_input: PlannerInput, ego_len: float
    ) -> float:
        """Arc length the ego's centre must stay behind for a red light it can still stop at."""
        if not self.config.respect_red_lights:
            return np.inf
        stops = red_light_stops(rp, s_ego, speed, planner_input, ego_len)
        reachable = stops - s_ego >= speed * speed / (2.0 * self.config.stop_decel)
        return float(np.min(stops[reachable])) if reachable.any() else np.inf

    # -- main -------------------------------------------------------------------------------------
    def compute_trajectory(self, planner_input: PlannerInput) -> Trajectory:
        if self._init is None:
            raise RuntimeError("int2planner_hybrid: compute_trajectory() before initialize()")
        cfg = self.config
        out = self.model.infer(planner_input)
        self.last_outputs = out
        pose, speed, _ = ego_kinematics(planner_input)
        h, e = planner_input.history, planner_input.ego_index
        ego_len, ego_wid = float(h.length[e]), float(h.width[e])
        rp = self._pdm.reference_line(pose, speed)
        centre = rp.path
        s_ego, d_ego = (float(x[0]) for x in centre.project(pose[:2]))
        h_ref = float(centre.interpolate(np.array([s_ego]))[0, 2])
        accel0 = ego_accel(planner_input)
        steps = out.plans.shape[1]
        agents = self._agent_boxes(planner_input, out, steps)
        red = self._red_light_bound(rp, s_ego, speed, planner_input, ego_len)
        order = np.argsort(-out.plan_scores, kind="stable")[: cfg.candidates]
        by_progress = cfg.selection == "progress"
        reach = np.full(len(order), np.inf)
        if by_progress:
            top = float(out.plan_scores[order[0]])
            order = order[out.plan_scores[order] >= cfg.plausible_ratio * top]
            # furthest-reaching learned plan first (see below)
            reach = np.array([float(centre.project(out.plans[m])[0].max()) - s_ego for m in order])
            by_reach = np.argsort(-reach, kind="stable")
            order, reach = order[by_reach], reach[by_reach]
        state = (centre, s_ego, d_ego, h_ref, speed, accel0, ego_len, ego_wid, red)
        results: list[CandidateResult] = []
        best = -np.inf  # progress of the best clean candidate so far
        for m, r in zip(order, reach):
            # post-processing only takes progress away (up to the fit's small overshoot), so a
            # plan that reaches less than a clean result already made cannot win
            if r + _REACH_SLACK_M < best:
                break
            results.append(
                self._candidate(int(m), float(out.plan_scores[m]), out.plans[m], agents, pose, state)
            )
            if results[-1].collision_free and results[-1].inside:
                if not by_progress:  # by confidence, the first clean one is taken
                    break
                best = max(best, results[-1].progress_m)
        ok = [k for k, r in enumerate(results) if r.collision_free and r.inside]
        if ok and by_progress:
            choice = max(ok, key=lambda k: (results[k].progress_m, results[k].confidence))
        elif ok:
            choice = ok[0]
        else:
            latest = max(r.first_collision_s for r in results)
            choice = next(k for k, r in enumerate(results) if r.first_collision_s == latest)
        self.last_candidates, self.last_choice = results, choice
        return Trajectory(results[choice].poses)

    def _candidate(
        self,
        mode: int,
        confidence: float,
        plan_xy: np.ndarray,
        modes: AgentModes,
        pose: np.ndarray,
        state: tuple,
    ) -> CandidateResult:
        centre, s_ego, d_ego, h_ref, speed, accel0, ego_len, ego_wid, red = state
        cfg = self.config
        steps = len(plan_xy)
        s_plan, d_plan = centre.project(plan_xy)
        target_s = np.maximum.accumulate(np.maximum(s_plan, s_ego))  # forwards only
        limit = cfg.lateral_limit_m
        hard, soft = self._interval_bound(
            centre,
            s_ego,
            target_s,
            np.clip(d_plan, -limit, limit),
            modes.boxes[modes.in_interval],
            ego_len,
            ego_wid,
        )
        agents = modes.boxes
        ub = np.minimum(hard, red)
        if cfg.remove_start_delay and speed < cfg.start_speed:
            target_s = _without_start_delay(target_s, s_ego, cfg.start_move_m, cfg.start_min_go_m)
        learned_s = target_s
        target_s = np.maximum(np.minimum(target_s, soft), s_ego)
        v_lat0 = speed * np.sin(wrap_angle(pose[2] - h_ref))
        agent_corners = _boxes_corners(agents) if len(agents) else None  # (K, T, 4, 2)
        overlapping_now = np.zeros(len(agents), bool)
        if agent_corners is not None:
            now = np.array([[pose[0], pose[1], pose[2], 0.5 * ego_len, 0.5 * ego_wid]])
            overlapping_now = boxes_overlap(_boxes_corners(now)[0][None], agent_corners[:, 0])
        first_hit, inside, it = np.inf, True, 0
        poses = np.zeros((steps, 3))
        s = target_s
        for it in range(1, cfg.max_iterations + 1):
            s = fit_profile(target_s, s_ego, speed, accel0, cfg.accel_weight, cfg.jerk_weight, s_ego, ub)
            s = np.minimum(np.maximum.accumulate(s), np.maximum(ub, s_ego))
            d = self._lateral(d_plan, d_ego, v_lat0, limit, s, s_ego)
            poses = _poses_on(centre, s, d)
            ego = np.empty((steps, 5))
            ego[:, :3], ego[:, 3], ego[:, 4] = poses, 0.5 * ego_len, 0.5 * ego_wid
            inside = bool(self._pdm.outside_drivable_m(ego[None])[0] < cfg.drivable_tolerance_m)
            first_hit, k_hit = self._first_collision(
                ego, s, s_ego, modes, agent_corners, overlapping_now, ego_len
            )
            if np.isfinite(first_hit):
                ub[k_hit:] = np.minimum(ub[k_hit:], max(s[k_hit] - cfg.backoff_m * it, s_ego))
                ub = np.minimum.accumulate(ub[::-1])[::-1]
            if not inside and limit > 0.05:
                limit *= 0.5
            elif not inside:
                limit = 0.0
            if np.isinf(first_hit) and (inside or limit == 0.0):
                break
        # held back by a constraint: at a bound, or the target capped below the learned plan's
        capped = (np.isfinite(ub) & (s >= ub - 0.05)) | (target_s < learned_s - 0.05)
        return CandidateResult(
            poses=poses,
            mode=mode,
            confidence=confidence,
            collision_free=bool(np.isinf(first_hit)),
            inside=inside,
            first_collision_s=float(first_hit),
            iterations=it,
            capped=capped,
            progress_m=float(s[-1] - s_ego),
        )

    def _lateral(
        self, d_plan: np.ndarray, d0: float, v0: float, limit: float, s: np.ndarray, s_ego: float
    ) -> np.ndarray:
        """(T,) lateral offsets: the plan's, clipped to ``limit``, fitted smooth from the present
        ``d0`` (rate ``v0``), then moved by at most ``max_lateral_slope`` per metre of progress."""
        cfg = self.config
        target = np.clip(d_plan, -limit, limit)
        d = fit_profile(target, d0, v0, 0.0, cfg.lateral_accel_weight, cfg.lateral_jerk_weight)
        bound = max(limit, abs(d0))  # the fit may overshoot the limit; an ego outside it comes back
        d = np.clip(d, -bound, bound)
        out = np.empty_like(d)
        prev, s_prev = d0, s_ego
        for k in range(len(d)):
            step = cfg.max_lateral_slope * max(s[k] - s_prev, 0.0)
            prev = float(np.clip(d[k], prev - step, prev + step))
            out[k], s_prev = prev, s[k]
        return out

    def _first_collision(
        self,
        ego: np.ndarray,
        s: np.ndarray,
        s_ego: float,
        modes: AgentModes,
        agent_corners: np.ndarray | None,
        overlapping_now: np.ndarray,
        ego_len: float,
    ) -> tuple[float, int]:
        """Time [s] and step of the ego's first collision with a predicted box it is responsible
        for: the agent not behind it where the contact begins (angle from its rear axle <= 150 deg
        at the first overlapping step, as the metrics' at-fault rule), the ego moving, the agent
        not overlapping it now, and the agent's modes that hit the ego together at least
        ``collision_mass`` likely (one of six modes of 0.2 that turns
        across the ego's path while the others yield is not a collision). (inf, -1) if none."""
        agents = modes.boxes
        if agent_corners is None:
            return np.inf, -1
        hit = boxes_overlap(_boxes_corners(ego)[None], agent_corners)  # (K, T)
        hit &= ~overlapping_now[:, None]
        if not hit.any():
            return np.inf, -1
        axle = ego[:, :2] - REAR_AXLE_TO_CENTER_FRACTION * ego_len * np.stack(
            [np.cos(ego[:, 2]), np.sin(ego[:, 2])], axis=-1
        )
        ang = relative_angle(axle[None], ego[None, :, 2], agents[..., :2])  # (K, T)
        # who is responsible is decided where a contact begins (as nuPlan's at-fault rule does): a
        # box that first touches the ego from behind is the follower's, also once it is alongside
        onset = np.argmax(hit, axis=1)
        from_behind = ang[np.arange(len(hit)), onset] > BEHIND_ANGLE_RAD
        hit &= ~from_behind[:, None]
        moving = np.diff(np.concatenate([[s_ego], s])) > 0.005
        hit &= moving[None]
        hits = hit.any(axis=1)
        if not hits.any():
            return np.inf, -1
        mass = np.zeros(int(modes.owner.max()) + 1)
        np.add.at(mass, modes.owner[hits], modes.prob[hits])
        hit &= (mass[modes.owner] >= self.config.collision_mass - 1e-9)[:, None]
        if not hit.any():
            return np.inf, -1
        k = int(np.argmax(hit.any(axis=0)))
        return (k + 1) * DT_S, k


def _without_start_delay(target_s: np.ndarray, s_ego: float, move_m: float, min_go_m: float) -> np.ndarray:
    """(T,) ``target_s`` with its initial wait cut: shifted earlier so that it drives off at the
    first step, continued at its final speed past its end. Unchanged when it never moves
    ``min_go_m``, or moves ``move_m`` within its first step already."""
    moved = target_s - s_ego
    if moved[-1] < min_go_m or moved[0] >= move_m:
        return target_s
    go = int(np.argmax(moved >= move_m))  # the step at which the plan has driven off
    v_end = (target_s[-1] - target_s[-2]) if len(target_s) > 1 else 0.0
    tail = target_s[-1] + v_end * (np.arange(go) + 1)
    shifted = np.concatenate([target_s[go:], tail])
    return np.maximum(shifted, s_ego)


def _poses_on(centre: Path, s: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(T, 3) poses at arc lengths ``s`` (T,) and lateral offsets ``d`` (T,) [m, left positive] of
    ``centre``; headings: the path's plus the angle of the lateral change over the progress."""
    ref = centre.interpolate(s)
    normal = np.stack([-np.sin(ref[:, 2]), np.cos(ref[:, 2])], axis=1)
    xy = ref[:, :2] + d[:, None] * normal
    ds = np.diff(np.concatenate([[s[0]], s]))
    dd = np.diff(np.concatenate([[d[0]], d]))
    slope = np.where(ds > 0.02, np.arctan2(dd, np.maximum(ds, 1e-9)), 0.0)
    return np.concatenate([xy, wrap_angle(ref[:, 2] + slope)[:, None]], axis=1)
