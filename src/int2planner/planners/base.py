"""The planner interface (nuPlan-like) and the containers that cross it.

A planner is initialised once per scenario with the map and the route
(:class:`PlannerInitialization`), then asked for a :class:`Trajectory` at every step with the recent
history (:class:`PlannerInput`). Open-loop evaluation builds the same :class:`PlannerInput` from a
recorded scenario with :func:`planner_input_from_scenario`, so recorded and simulated inputs take
one path into every planner.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from int2planner.scenario.containers import AgentTracks, MapData, Route, Scenario, TrafficLights
from int2planner.scenario.types import AgentState

HISTORY_STEPS = 21  # 2 s of history at 10 Hz, the present included
DT_S = 0.1


class PoseIndex(IntEnum):
    """Columns of :attr:`Trajectory.poses` (units: m, m, rad)."""

    X = 0
    Y = 1
    HEADING = 2


@dataclass(frozen=True)
class Trajectory:
    """A planned ego trajectory in the global (map) frame.

    - ``poses``: (T, 3) float64 x, y [m], heading [rad] (columns :class:`PoseIndex`), at
      ``dt`` = 0.1 s steps; row 0 is 0.1 s after the present.
    """

    poses: np.ndarray
    dt: float = DT_S

    def __post_init__(self) -> None:
        self.validate()

    @property
    def xy(self) -> np.ndarray:
        """(T, 2) positions [m]."""
        return self.poses[:, PoseIndex.X : PoseIndex.Y + 1]

    @property
    def heading(self) -> np.ndarray:
        """(T,) headings [rad]."""
        return self.poses[:, PoseIndex.HEADING]

    @property
    def num_steps(self) -> int:
        return int(self.poses.shape[0])

    def validate(self) -> None:
        p = self.poses
        if not isinstance(p, np.ndarray) or p.ndim != 2 or p.shape[1] != len(PoseIndex):
            shape = getattr(p, "shape", None)
            raise ValueError(f"trajectory.poses: shape {shape}, expected (*, {len(PoseIndex)})")
        if not np.all(np.isfinite(p)):
            raise ValueError("trajectory.poses: non-finite values")
        if not np.isclose(self.dt, DT_S):
            raise ValueError(f"trajectory.dt: {self.dt}, expected {DT_S}")


@dataclass(frozen=True)
class PlannerInitialization:
    """What a planner gets once per scenario: the map and the ego's route (with its destination)."""

    map: MapData
    route: Route


@dataclass(frozen=True)
class OracleInitialization(PlannerInitialization):
    """A :class:`PlannerInitialization` with the logged ego states, for planners that replay or
    need the expert (``Planner.needs_oracle``); nothing else ever receives it.

    - ``expert_states``: (T, S) float64 the ego's logged states (columns
      :class:`~int2planner.scenario.types.AgentState`) at 0.1 s steps;
    - ``expert_start_s``: time [s] of row 0, on the clock of :attr:`PlannerInput.time_s`.
    """

    expert_states: np.ndarray
    expert_start_s: float = 0.0

    def __post_init__(self) -> None:
        e = self.expert_states
        if not isinstance(e, np.ndarray) or e.ndim != 2 or e.shape[1] != len(AgentState) or len(e) < 2:
            shape = getattr(e, "shape", None)
            raise ValueError(f"oracle.expert_states: shape {shape}, expected (T >= 2, {len(AgentState)})")


@dataclass(frozen=True)
class Predictions:
    """Multi-modal predictions of other agents made by a planner at one step (global frame).

    - ``agent_ids``: (N,) str ids of the predicted agents (ids of :attr:`PlannerInput.history`);
    - ``trajectories``: (N, M, T, 2) float x, y [m] at 0.1 s, 0.2 s, ... after the present;
    - ``scores``: (N, M) float mode confidences (higher is more likely).
    """

    agent_ids: np.ndarray
    trajectories: np.ndarray
    scores: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.agent_ids)
        t = self.trajectories
        if t.ndim != 4 or t.shape[0] != n or t.shape[3] != 2:
            raise ValueError(f"predictions.trajectories: shape {t.shape}, expected ({n}, M, T, 2)")
        if self.scores.shape != t.shape[:2]:
            raise ValueError(f"predictions.scores: shape {self.scores.shape}, expected {t.shape[:2]}")


@dataclass(frozen=True)
class PlannerInput:
    """What a planner gets every step.

    - ``history``: :class:`AgentTracks` of all agents over the last ``HISTORY_STEPS`` = 21 states,
      the last column being the present (``T`` = 21; steps before the start of a log are invalid);
    - ``ego_index``: row of the ego in ``history`` (valid at the present);
    - ``traffic_lights``: :class:`TrafficLights` at the present only (``states`` (M, 1));
    - ``time_s``: simulation time of the present [s] (informational).
    """

    history: AgentTracks
    ego_index: int
    traffic_lights: TrafficLights
    time_s: float = 0.0

    def __post_init__(self) -> None:
        self.validate()

    @property
    def present(self) -> int:
        """Column of the present in ``history``."""
        return self.history.num_steps - 1

    @property
    def ego_pose(self) -> np.ndarray:
        """(3,) ego x, y [m], heading [rad] at the present."""
        s = self.history.states[self.ego_index, self.present]
        return np.array([s[0], s[1], s[2]])

    def validate(self) -> None:
        h = self.history
        if h.num_steps != HISTORY_STEPS:
            raise ValueError(f"planner_input.history: {h.num_steps} steps, expected {HISTORY_STEPS}")
        if not 0 <= self.ego_index < h.num_agents:
            raise ValueError(f"planner_input.ego_index: {self.ego_index}, expected in [0, {h.num_agents})")
        if not h.valid[self.ego_index, -1]:
            raise ValueError("planner_input.history.valid: the ego is invalid at the present")
        if self.traffic_lights.states.shape != (len(self.traffic_lights.lane_index), 1):
            raise ValueError(
                f"planner_input.traffic_lights.states: shape {self.traffic_lights.states.shape}, "
                f"expected ({len(self.traffic_lights.lane_index)}, 1)"
            )


class Planner(abc.ABC):
    """A motion planner: learned or rule-based, the simulator knows nothing else about it."""

    name: str = "planner"
    #: True for planners that must be initialised with an :class:`OracleInitialization` (the
    #: logged ego future: log replay); evaluation and simulation give it to no other planner.
    needs_oracle: bool = False
    #: True for planners that need a route (``initialization.route``) to drive along.
    needs_route: bool = False

    @abc.abstractmethod
    def initialize(self, initialization: PlannerInitialization) -> None:
        """Called once per scenario before the first :meth:`compute_trajectory`."""

    @abc.abstractmethod
    def compute_trajectory(self, planner_input: PlannerInput) -> Trajectory:
        """The ego's plan from the present, in the global frame."""

    def last_predictions(self) -> Predictions | None:
        """Predictions of other agents made by the last :meth:`compute_trajectory` call, or None
        for planners that predict nothing (the default)."""
        return None


def planner_initialization_from_scenario(scenario: Scenario) -> PlannerInitialization:
    return PlannerInitialization(map=scenario.map, route=scenario.route)


def initialization_for(planner: Planner, scenario: Scenario) -> PlannerInitialization:
    """The initialisation ``planner`` gets for ``scenario``: with the logged ego states (time 0 =
    step 0 of the scenario, the clock of :func:`planner_input_from_scenario`) only if it
    ``needs_oracle``."""
    if planner.needs_oracle:
        return OracleInitialization(
            map=scenario.map, route=scenario.route, expert_states=scenario.ego_states, expert_start_s=0.0
        )
    return planner_initialization_from_scenario(scenario)


def planner_input_from_scenario(scenario: Scenario, t0: int | None = None) -> PlannerInput:
    """The :class:`PlannerInput` a planner would get at step ``t0`` (default: the scenario's present).

    The window is the 21 states ending at ``t0``; steps before the start of the log are invalid.
    Agent rows keep the scenario's order (row ``i`` of the history is scenario agent ``i``).
    """
    t0 = scenario.current_index if t0 is None else int(t0)
    a = scenario.agents
    if not 0 <= t0 < a.num_steps:
        raise ValueError(f"t0: {t0}, expected in [0, {a.num_steps})")
    start = t0 - HISTORY_STEPS + 1
    lo = max(start, 0)
    n = a.num_agents
    states = np.zeros((n, HISTORY_STEPS, a.states.shape[2]), dtype=np.float64)
    valid = np.zeros((n, HISTORY_STEPS), dtype=bool)
    states[:, lo - start :] = a.states[:, lo : t0 + 1]
    valid[:, lo - start :] = a.valid[:, lo : t0 + 1]
    history = AgentTracks(
        ids=a.ids, types=a.types, length=a.length, width=a.width, states=states, valid=valid
    )
    tl = scenario.traffic_lights
    lights = TrafficLights(lane_index=tl.lane_index, states=tl.states[:, t0 : t0 + 1])
    return PlannerInput(
        history=history, ego_index=scenario.ego_index, traffic_lights=lights, time_s=t0 * scenario.dt
    )
