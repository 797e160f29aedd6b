"""One closed-loop episode: planner -> LQR tracker -> bicycle -> SUMO world -> history buffer.

Steps 0 .. t0 (the scenario's history) replay the log; from t0 the planner is asked every
0.1 s for a trajectory given a :class:`PlannerInput` built from a rolling 2 s buffer of the
simulated world (rows: the scenario's agents in their order, then agents that joined in
reactive mode), the tracker follows it on the bicycle model and the ego is moved in SUMO.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from int2planner.dynamics import (
    EgoStateIndex,
    LQRTracker,
    VehicleParams,
    state_from_kinematics,
    track,
)
from int2planner.metrics.closed_loop import EpisodeLog, score_episode
from int2planner.planners.base import HISTORY_STEPS, Planner, PlannerInput, Trajectory, initialization_for
from int2planner.scenario.containers import AgentTracks, Scenario, TrafficLights
from int2planner.scenario.types import AgentState
from int2planner.simulation.world import Mode, Observation, SumoError, SumoWorld


class PlannerError(RuntimeError):
    """The planner raised, returned an unusable trajectory or exceeded its time budget."""


BUDGET_CLOCKS = ("compute", "wall")


@dataclass(frozen=True)
class EpisodeConfig:
    """Settings of one closed-loop episode."""

    mode: Mode = Mode.NONREACTIVE
    max_steps: int = 150  # planner steps from t0 (15 s), fewer if the scenario is shorter
    step_budget_s: float = 1.0  # time allowed per planner call (nuPlan: 1 s), on ``budget_clock``
    agent_radius_m: float = 80.0  # reactive: non-scenario agents observed within this of the ego
    # how a call's time is measured: "wall" is nuPlan's rule (wall time, on a machine of its own);
    # "compute" (the default) is the smaller of the wall time and the calling thread's CPU time,
    # the time the call would take with the machine to itself, so that a starved process on a
    # shared machine does not fail a planner whose own work fits. Other threads' CPU (Ray's, a
    # planner's helpers) is not counted: with intra-op threads > 1 a loaded machine's wall time
    # still bounds it
    budget_clock: str = "compute"

    def __post_init__(self) -> None:
        object.__setattr__(self, "mode", Mode(self.mode))
        if self.budget_clock not in BUDGET_CLOCKS:
            raise ValueError(
                f"budget_clock: {self.budget_clock!r}, must be one of {', '.join(BUDGET_CLOCKS)}"
            )
        if self.max_steps < 1:
            raise ValueError(f"max_steps: {self.max_steps}, must be >= 1")
        if self.step_budget_s <= 0:
            raise ValueError(f"step_budget_s: {self.step_budget_s}, must be > 0")


@dataclass
class Timing:
    """Wall time [s] spent per part of an episode."""

    sumo_s: float = 0.0
    planner_s: float = 0.0  # features + planner (compute_trajectory)
    controller_s: float = 0.0
    metrics_s: float = 0.0
    other_s: float = 0.0

    def as_dict(self) -> dict[str, float]:
        return {k: round(v, 4) for k, v in self.__dict__.items()}

    @contextmanager
    def add(self, part: str) -> Iterator[None]:
        """Adds the wall time of the ``with`` block to ``part`` (e.g. ``"sumo_s"``), also when it raises."""
        t = time.perf_counter()
        try:
            yield
        finally:
            setattr(self, part, getattr(self, part) + time.perf_counter() - t)


@dataclass
class EpisodeResult:
    """One simulated episode: ``log`` (F = ``steps`` + 1 frames from t0) for the metrics, and
    what replaying it needs: ``lights`` (M, F) int8 :class:`TrafficLightState` of the scenario's
    controlled lanes, and, where :func:`run_episode` was asked to record them, ``plans``: the
    trajectory the planner returned at each step (``steps`` arrays (T_j, 3), plan ``j`` made at
    frame ``j``) with their ``plan_dt`` [s]."""

    log: EpisodeLog
    steps: int
    timing: Timing = field(default_factory=Timing)
    ego_left_sumo: bool = False
    lights: np.ndarray | None = None
    plans: list[np.ndarray] | None = None
    plan_dt: list[float] | None = None


class HistoryBuffer:
    """States of all agents over the episode's frames; rows can be added (reactive mode).

    ``states`` (N, T, S) box centres (:class:`AgentState`), ``valid`` (N, T): views of the N rows
    in use of arrays that hold ``capacity`` rows; :meth:`add_row` doubles the capacity when it is
    full, so adding N agents reallocates O(log N) times.
    """

    def __init__(self, scenario: Scenario, total_frames: int):
        a = scenario.agents
        self.ids = [str(x) for x in a.ids.tolist()]
        self.row = {x: i for i, x in enumerate(self.ids)}
        self.types = list(a.types.tolist())
        self.length = list(a.length.tolist())
        self.width = list(a.width.tolist())
        self._states = np.zeros((len(self.ids), total_frames, len(AgentState)))
        self._valid = np.zeros((len(self.ids), total_frames), bool)

    @property
    def capacity(self) -> int:
        """Rows allocated (>= the rows in use, ``len(ids)``)."""
        return self._states.shape[0]

    @property
    def states(self) -> np.ndarray:
        """(N, T, S) view of the rows in use."""
        return self._states[: len(self.ids)]

    @property
    def valid(self) -> np.ndarray:
        """(N, T) view of the rows in use."""
        return self._valid[: len(self.ids)]

    def add_row(self, aid: str, t: int, length: float, width: float) -> int:
        """Appends agent ``aid`` (type ``t``, box ``length`` x ``width`` [m]), invalid at every
        frame; returns its row."""
        n = len(self.ids)
        if n == self.capacity:
            cap = max(1, 2 * n)
            states = np.zeros((cap, *self._states.shape[1:]))
            valid = np.zeros((cap, self._valid.shape[1]), bool)
            states[:n] = self._states
            valid[:n] = self._valid
            self._states, self._valid = states, valid
        self.row[aid] = n
        self.ids.append(aid)
        self.types.append(int(t))
        self.length.append(float(length))
        self.width.append(float(width))
        return n

    def tracks(self, lo: int, hi: int) -> AgentTracks:
        """:class:`AgentTracks` of frames [lo, hi) (frames before 0 are invalid), a copy."""
        n = len(self.ids)
        t = hi - lo
        states = np.zeros((n, t, len(AgentState)))
        valid = np.zeros((n, t), bool)
        a = max(lo, 0)
        states[:, a - lo :] = self.states[:, a:hi]
        valid[:, a - lo :] = self.valid[:, a:hi]
        states[~valid] = 0.0
        return AgentTracks(
            ids=np.array(self.ids),
            types=np.array(self.types, np.int8),
            length=np.array(self.length, np.float32),
            width=np.array(self.width, np.float32),
            states=states,
            valid=valid,
        )


@dataclass
class _EpisodeState:
    """What one episode carries from step to step (frames: the scenario's steps, 0 .. t0 the
    replayed history, then one per planner step)."""

    scenario: Scenario
    config: EpisodeConfig
    params: VehicleParams
    tracker: LQRTracker
    steps: int  # planner steps
    buf: HistoryBuffer  # (N, F) agent states, F = t0 + 1 + steps frames
    lights: np.ndarray  # (M, F) int8 TrafficLightState of the scenario's controlled lanes
    ego: np.ndarray  # (1, 5) bicycle state now (EgoStateIndex)
    prev_accel: np.ndarray | None = None  # (1,) ego acceleration [m/s^2] of the last step

    @property
    def num_frames(self) -> int:
        return self.scenario.current_index + 1 + self.steps


def _initial_ego_state(scenario: Scenario, params: VehicleParams) -> np.ndarray:
    """(1, 5) bicycle state of the logged ego at t0; the yaw rate from the heading change of the
    step before."""
    a, c0 = scenario.agents, scenario.current_index
    e0 = a.states[scenario.ego_index, c0]
    e_prev = a.states[scenario.ego_index, c0 - 1] if c0 > 0 else e0
    yaw_rate = np.angle(np.exp(1j * (e0[AgentState.HEADING] - e_prev[AgentState.HEADING]))) / scenario.dt
    heading0 = e0[AgentState.HEADING]
    speed0 = e0[AgentState.VX] * np.cos(heading0) + e0[AgentState.VY] * np.sin(heading0)
    return state_from_kinematics(e0[0], e0[1], heading0, speed0, yaw_rate, params)


def _start_episode(
    scenario: Scenario, planner: Planner, config: EpisodeConfig, params: VehicleParams | None
) -> _EpisodeState:
    """Buffers holding the logged history up to t0, the planner initialised, the ego at t0."""
    a, c0 = scenario.agents, scenario.current_index
    steps = min(config.max_steps, scenario.num_future)
    if steps < 1:
        raise ValueError(f"scenario {scenario.scenario_id}: no future steps to simulate")
    ego = scenario.ego_index
    params = params or VehicleParams(length_m=float(a.length[ego]), width_m=float(a.width[ego]))
    total = c0 + 1 + steps
    buf = HistoryBuffer(scenario, total)
    buf.states[:, : c0 + 1] = a.states[:, : c0 + 1]
    buf.valid[:, : c0 + 1] = a.valid[:, : c0 + 1]
    lights = np.zeros((len(scenario.traffic_lights.lane_index), total), np.int8)
    lights[:, : c0 + 1] = scenario.traffic_lights.states[:, : c0 + 1]
    try:
        planner.initialize(initialization_for(planner, scenario))
    except Exception as e:
        raise PlannerError(f"initialize: {type(e).__name__}: {e}") from e
    return _EpisodeState(
        scenario=scenario,
        config=config,
        params=params,
        tracker=LQRTracker(params),
        steps=steps,
        buf=buf,
        lights=lights,
        ego=_initial_ego_state(scenario, params),
    )


def _replay_history(world: SumoWorld, scenario: Scenario) -> None:
    """Steps SUMO through the scenario's history (steps 0 .. t0) with the ego at its logged states."""
    for k in range(scenario.current_index + 1):
        st = scenario.agents.states[scenario.ego_index, k]
        world.step(k, st[: AgentState.Y + 1], float(st[AgentState.HEADING]))


def _check_trajectory(traj: object, step: int) -> Trajectory:
    if not isinstance(traj, Trajectory):
        raise PlannerError(f"step {step}: returned {type(traj).__name__}, expected Trajectory")
    poses = getattr(traj, "poses", None)
    if not isinstance(poses, np.ndarray) or poses.ndim != 2 or poses.shape[1] != 3:
        raise PlannerError(f"step {step}: trajectory poses of shape {getattr(poses, 'shape', None)}")
    if len(poses) == 0:
        raise PlannerError(f"step {step}: empty trajectory")
    if not np.all(np.isfinite(poses)):
        raise PlannerError(f"step {step}: non-finite trajectory")
    return traj


def _plan_step(ep: _EpisodeState, planner: Planner, j: int) -> Trajectory:
    """The checked plan of planner step ``j`` (frame t0 + j is the present), from the last 2 s of
    the buffer; :class:`PlannerError` if the planner raises, takes longer than the step budget or
    returns an unusable trajectory."""
    sc = ep.scenario
    f = sc.current_index + j
    pin = PlannerInput(
        history=ep.buf.tracks(f - HISTORY_STEPS + 1, f + 1),
        ego_index=sc.ego_index,
        traffic_lights=TrafficLights(sc.traffic_lights.lane_index, ep.lights[:, f : f + 1].copy()),
        time_s=f * sc.dt,
    )
    t, c = time.perf_counter(), time.thread_time()
    try:
        traj = planner.compute_trajectory(pin)
    except Exception as e:
        raise PlannerError(f"step {j}: {type(e).__name__}: {e}") from e
    took = time.perf_counter() - t
    if ep.config.budget_clock == "compute":
        took = min(took, time.thread_time() - c)
    if took > ep.config.step_budget_s:
        raise PlannerError(
            f"step {j}: took {took:.2f} s ({ep.config.budget_clock} time), "
            f"over the budget of {ep.config.step_budget_s:.2f} s"
        )
    return _check_trajectory(traj, j)


def _reference(traj: Trajectory, pose: np.ndarray) -> np.ndarray:
    """(1, T >= 2, 3) tracker reference; a one-pose plan is held (prepended by the present)."""
    poses = traj.poses
    if len(poses) < 2:
        poses = np.concatenate([pose[None], poses])
    return poses[None]


def _track_step(ep: _EpisodeState, traj: Trajectory) -> np.ndarray:
    """Moves the ego one step (``dt``) along ``traj`` with the tracker on the bicycle model;
    returns its (S,) box-centre state (:class:`AgentState`)."""
    pose = ep.ego[0, : EgoStateIndex.HEADING + 1]
    nxt = track(ep.ego, _reference(traj, pose), 1, ep.params, ep.tracker, accel0=ep.prev_accel)[:, 0]
    ep.prev_accel = (nxt[:, EgoStateIndex.SPEED] - ep.ego[:, EgoStateIndex.SPEED]) / ep.scenario.dt
    ep.ego = nxt
    s = nxt[0]
    h = s[EgoStateIndex.HEADING]
    v = s[EgoStateIndex.SPEED]
    return np.array([s[EgoStateIndex.X], s[EgoStateIndex.Y], h, v * np.cos(h), v * np.sin(h)])


def _advance_world(
    world: SumoWorld, mode: Mode, k: int, ego_row: np.ndarray
) -> tuple[Observation | None, np.ndarray]:
    """Steps SUMO to scenario step ``k`` with the ego at ``ego_row`` (S,); returns what it then
    sees of the other agents (reactive mode; None in non-reactive mode, where they replay the
    log) and the (M,) traffic-light states."""
    world.step(k, ego_row[: AgentState.Y + 1], float(ego_row[AgentState.HEADING]))
    obs = world.observe(ego_row[: AgentState.Y + 1]) if mode == Mode.REACTIVE else None
    return obs, world.traffic_lights()


def _record_frame(
    ep: _EpisodeState, k: int, ego_row: np.ndarray, obs: Observation | None, lights: np.ndarray
) -> None:
    """Writes frame ``k`` to the buffers: the ego's ``ego_row`` (S,), the other agents from
    ``obs`` (agents not seen before join as new rows) or, without one, from the log, and the
    (M,) traffic ``lights``."""
    buf = ep.buf
    if obs is None:
        buf.states[:, k] = ep.scenario.agents.states[:, k]
        buf.valid[:, k] = ep.scenario.agents.valid[:, k]
    else:
        for i, aid in enumerate(obs.ids):
            r = buf.row.get(aid)
            if r is None:
                r = buf.add_row(aid, obs.types[i], obs.length[i], obs.width[i])
            buf.states[r, k] = obs.states[i]
            buf.valid[r, k] = True
    buf.states[ep.scenario.ego_index, k] = ego_row
    buf.valid[ep.scenario.ego_index, k] = True
    ep.lights[:, k] = lights


def _episode_log(ep: _EpisodeState) -> EpisodeLog:
    """The simulated frames t0 .. the end as the metrics' :class:`EpisodeLog`."""
    sc = ep.scenario
    c0, ego = sc.current_index, sc.ego_index
    frames = ep.buf.tracks(c0, ep.num_frames)
    others = np.array([i for i in range(len(ep.buf.ids)) if i != ego], np.int64)
    agents = AgentTracks(
        ids=frames.ids[others],
        types=frames.types[others],
        length=frames.length[others],
        width=frames.width[others],
        states=frames.states[others],
        valid=frames.valid[others],
    )
    return EpisodeLog(
        ego=frames.states[ego],
        ego_length=float(sc.agents.length[ego]),
        ego_width=float(sc.agents.width[ego]),
        agents=agents,
        expert=sc.agents.states[ego, c0 : ep.num_frames],
        route=sc.route.primary,
        map=sc.map,
        dt=sc.dt,
    )


def run_episode(
    scenario: Scenario,
    net_path: Path,
    planner: Planner,
    config: EpisodeConfig = EpisodeConfig(),
    params: VehicleParams | None = None,
    record_plans: bool = False,
) -> EpisodeResult:
    """Simulate ``scenario`` closed-loop with ``planner``; raises :class:`PlannerError` or
    :class:`SumoError`. ``record_plans``: keep a copy of every plan (``EpisodeResult.plans``,
    to replay the episode; the simulation is the same either way)."""
    timing = Timing()
    plans: list[np.ndarray] | None = [] if record_plans else None
    plan_dt: list[float] | None = [] if record_plans else None
    t_all = time.perf_counter()
    with timing.add("planner_s"):
        ep = _start_episode(scenario, planner, config, params)
    world = SumoWorld(scenario, net_path, config.mode, config.agent_radius_m)
    try:
        with timing.add("sumo_s"):
            world.start()
            _replay_history(world, scenario)
        for j in range(ep.steps):
            k = scenario.current_index + j + 1  # the frame this step simulates
            with timing.add("planner_s"):
                traj = _plan_step(ep, planner, j)
            if plans is not None and plan_dt is not None:
                plans.append(np.array(traj.poses, dtype=np.float64))
                plan_dt.append(float(traj.dt))
            with timing.add("controller_s"):
                ego_row = _track_step(ep, traj)
            with timing.add("sumo_s"):
                obs, lights = _advance_world(world, config.mode, k, ego_row)
                _record_frame(ep, k, ego_row, obs, lights)
    finally:
        world.close()
    log = _episode_log(ep)
    timing.other_s = max(
        0.0, time.perf_counter() - t_all - timing.sumo_s - timing.planner_s - timing.controller_s
    )
    return EpisodeResult(
        log=log,
        steps=ep.steps,
        timing=timing,
        ego_left_sumo=not world.ego_in_sumo,
        lights=ep.lights[:, scenario.current_index :].copy(),
        plans=plans,
        plan_dt=plan_dt,
    )


def score_result(result: EpisodeResult) -> dict:
    """The per-scenario entry of the ``simulate`` JSON (without id/types)."""
    t = time.perf_counter()
    s = score_episode(result.log)
    result.timing.metrics_s += time.perf_counter() - t
    return {
        "score": s.score,
        **s.metrics,
        "details": {**{k: _finite(v) for k, v in s.details.items()}, "ego_left_sumo": result.ego_left_sumo},
        "steps": result.steps,
        "timing": result.timing.as_dict(),
    }


def _finite(v: float) -> float | None:
    return float(v) if np.isfinite(v) else None


__all__ = ["EpisodeConfig", "EpisodeResult", "PlannerError", "SumoError", "run_episode", "score_result"]
