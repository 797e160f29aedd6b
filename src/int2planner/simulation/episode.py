"""One closed-loop episode: planner -> LQR tracker -> bicycle -> SUMO world -> history buffer.

Steps 0 .. t0 (the scenario's history) replay the log; from t0 the planner is asked every
0.1 s for a trajectory given a :class:`PlannerInput` built from a rolling 2 s buffer of the
simulated world (rows: the scenario's agents in their order, then agents that joined in
reactive mode), the tracker follows it on the bicycle model and the ego is moved in SUMO.
"""

from __future__ import annotations

import time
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
from int2planner.simulation.world import Mode, SumoError, SumoWorld


class PlannerError(RuntimeError):
    """The planner raised, returned an unusable trajectory or exceeded its time budget."""


@dataclass(frozen=True)
class EpisodeConfig:
    """Settings of one closed-loop episode."""

    mode: Mode = Mode.NONREACTIVE
    max_steps: int = 150  # planner steps from t0 (15 s), fewer if the scenario is shorter
    step_budget_s: float = 1.0  # wall time allowed per planner call (nuPlan: 1 s)
    agent_radius_m: float = 80.0  # reactive: non-scenario agents observed within this of the ego

    def __post_init__(self) -> None:
        object.__setattr__(self, "mode", Mode(self.mode))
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


@dataclass
class EpisodeResult:
    log: EpisodeLog
    steps: int
    timing: Timing = field(default_factory=Timing)
    ego_left_sumo: bool = False


class HistoryBuffer:
    """States of all agents over the episode's frames; rows can be added (reactive mode).

    ``states`` (N, T, S) box centres (:class:`AgentState`), ``valid`` (N, T).
    """

    def __init__(self, scenario: Scenario, total_frames: int):
        a = scenario.agents
        self.ids = [str(x) for x in a.ids.tolist()]
        self.row = {x: i for i, x in enumerate(self.ids)}
        self.types = list(a.types.tolist())
        self.length = list(a.length.tolist())
        self.width = list(a.width.tolist())
        self.states = np.zeros((len(self.ids), total_frames, len(AgentState)))
        self.valid = np.zeros((len(self.ids), total_frames), bool)

    def add_row(self, aid: str, t: int, length: float, width: float) -> int:
        self.row[aid] = len(self.ids)
        self.ids.append(aid)
        self.types.append(int(t))
        self.length.append(float(length))
        self.width.append(float(width))
        self.states = np.concatenate([self.states, np.zeros((1, *self.states.shape[1:]))])
        self.valid = np.concatenate([self.valid, np.zeros((1, self.valid.shape[1]), bool)])
        return self.row[aid]

    def tracks(self, lo: int, hi: int) -> AgentTracks:
        """:class:`AgentTracks` of frames [lo, hi) (frames before 0 are invalid)."""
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


def _reference(traj: Trajectory, pose: np.ndarray) -> np.ndarray:
    """(1, T >= 2, 3) tracker reference; a one-pose plan is held (prepended by the present)."""
    poses = traj.poses
    if len(poses) < 2:
        poses = np.concatenate([pose[None], poses])
    return poses[None]


def run_episode(
    scenario: Scenario,
    net_path: Path,
    planner: Planner,
    config: EpisodeConfig = EpisodeConfig(),
    params: VehicleParams | None = None,
) -> EpisodeResult:
    """Simulate ``scenario`` closed-loop with ``planner``; raises :class:`PlannerError` or
    :class:`SumoError`."""
    timing = Timing()
    t_all = time.perf_counter()
    a = scenario.agents
    c0 = scenario.current_index
    steps = min(config.max_steps, scenario.num_future)
    if steps < 1:
        raise ValueError(f"scenario {scenario.scenario_id}: no future steps to simulate")
    ego = scenario.ego_index
    ego_len, ego_wid = float(a.length[ego]), float(a.width[ego])
    params = params or VehicleParams(length_m=ego_len, width_m=ego_wid)
    tracker = LQRTracker(params)
    total = c0 + 1 + steps
    buf = HistoryBuffer(scenario, total)
    buf.states[:, : c0 + 1] = a.states[:, : c0 + 1]
    buf.valid[:, : c0 + 1] = a.valid[:, : c0 + 1]
    tl_lanes = scenario.traffic_lights.lane_index
    lights = np.zeros((len(tl_lanes), total), np.int8)
    lights[:, : c0 + 1] = scenario.traffic_lights.states[:, : c0 + 1]
    try:
        planner.initialize(initialization_for(planner, scenario))
    except Exception as e:
        raise PlannerError(f"initialize: {type(e).__name__}: {e}") from e
    timing.planner_s += time.perf_counter() - t_all

    e0 = a.states[ego, c0]
    e_prev = a.states[ego, c0 - 1] if c0 > 0 else e0
    yaw_rate = np.angle(np.exp(1j * (e0[AgentState.HEADING] - e_prev[AgentState.HEADING]))) / scenario.dt
    heading0 = e0[AgentState.HEADING]
    speed0 = e0[AgentState.VX] * np.cos(heading0) + e0[AgentState.VY] * np.sin(heading0)
    state = state_from_kinematics(e0[0], e0[1], heading0, speed0, yaw_rate, params)
    prev_accel: np.ndarray | None = None

    t = time.perf_counter()
    world = SumoWorld(scenario, net_path, config.mode, config.agent_radius_m)
    world.start()
    timing.sumo_s += time.perf_counter() - t
    try:
        for k in range(c0 + 1):  # history: replay the log
            t = time.perf_counter()
            st = a.states[ego, k]
            world.step(k, st[: AgentState.Y + 1], float(st[AgentState.HEADING]))
            timing.sumo_s += time.perf_counter() - t
        for j in range(steps):
            f = c0 + j  # the present
            t = time.perf_counter()
            hist = buf.tracks(f - HISTORY_STEPS + 1, f + 1)
            pin = PlannerInput(
                history=hist,
                ego_index=ego,
                traffic_lights=TrafficLights(tl_lanes, lights[:, f : f + 1].copy()),
                time_s=f * scenario.dt,
            )
            t_plan = time.perf_counter()
            try:
                traj = planner.compute_trajectory(pin)
            except Exception as e:
                raise PlannerError(f"step {j}: {type(e).__name__}: {e}") from e
            took = time.perf_counter() - t_plan
            timing.planner_s += time.perf_counter() - t
            if took > config.step_budget_s:
                raise PlannerError(
                    f"step {j}: took {took:.2f} s, over the budget of {config.step_budget_s:.2f} s"
                )
            traj = _check_trajectory(traj, j)

            t = time.perf_counter()
            pose = state[0, : EgoStateIndex.HEADING + 1]
            nxt = track(state, _reference(traj, pose), 1, params, tracker, accel0=prev_accel)[:, 0]
            prev_accel = (nxt[:, EgoStateIndex.SPEED] - state[:, EgoStateIndex.SPEED]) / scenario.dt
            state = nxt
            s = state[0]
            h = s[EgoStateIndex.HEADING]
            v = s[EgoStateIndex.SPEED]
            ego_row = np.array([s[EgoStateIndex.X], s[EgoStateIndex.Y], h, v * np.cos(h), v * np.sin(h)])
            timing.controller_s += time.perf_counter() - t

            t = time.perf_counter()
            world.step(f + 1, ego_row[: AgentState.Y + 1], float(h))
            if config.mode == Mode.NONREACTIVE:
                buf.states[:, f + 1] = a.states[:, f + 1]
                buf.valid[:, f + 1] = a.valid[:, f + 1]
            else:
                obs = world.observe(ego_row[: AgentState.Y + 1])
                for i, aid in enumerate(obs.ids):
                    r = buf.row.get(aid)
                    if r is None:
                        r = buf.add_row(aid, obs.types[i], obs.length[i], obs.width[i])
                    buf.states[r, f + 1] = obs.states[i]
                    buf.valid[r, f + 1] = True
            buf.states[ego, f + 1] = ego_row
            buf.valid[ego, f + 1] = True
            lights[:, f + 1] = world.traffic_lights()
            timing.sumo_s += time.perf_counter() - t
    finally:
        world.close()

    t = time.perf_counter()
    frames = buf.tracks(c0, total)
    others = np.array([i for i in range(len(buf.ids)) if i != ego], np.int64)
    agents = AgentTracks(
        ids=frames.ids[others],
        types=frames.types[others],
        length=frames.length[others],
        width=frames.width[others],
        states=frames.states[others],
        valid=frames.valid[others],
    )
    log = EpisodeLog(
        ego=frames.states[ego],
        ego_length=ego_len,
        ego_width=ego_wid,
        agents=agents,
        expert=a.states[ego, c0:total],
        route=scenario.route.primary,
        map=scenario.map,
        dt=scenario.dt,
    )
    timing.other_s += time.perf_counter() - t
    timing.other_s = max(
        0.0,
        time.perf_counter() - t_all - timing.sumo_s - timing.planner_s - timing.controller_s,
    )
    return EpisodeResult(log=log, steps=steps, timing=timing, ego_left_sumo=not world.ego_in_sumo)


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
