"""Frozen, typed containers of the scenario contract.

Every container is a frozen dataclass of numpy arrays. Shapes use these letters:

- ``N`` agents, ``T`` time steps (10 Hz), ``S`` = ``len(AgentState)`` state columns;
- ``L`` lanes, ``P`` lane points in all (lanes are stored flat, see :class:`Ragged`);
- ``A`` areas (polygons), ``M`` traffic-light controlled lanes.

Units: metres, radians (wrapped to (-pi, pi]), seconds, metres per second. ``validate()`` raises
``ValueError`` naming the field, the actual and the expected shape or value.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from int2planner.scenario.types import AgentState, AgentType, AreaKind, LaneKind, ScenarioType

NUM_STATE = len(AgentState)


def _check_shape(name: str, arr: np.ndarray, shape: tuple[int | None, ...]) -> None:
    """Raise ValueError unless ``arr`` has ``shape`` (``None`` = any size on that axis)."""
    if not isinstance(arr, np.ndarray):
        raise ValueError(f"{name}: expected a numpy array, got {type(arr).__name__}")
    ok = arr.ndim == len(shape) and all(e is None or e == a for a, e in zip(arr.shape, shape))
    if not ok:
        want = "(" + ", ".join("*" if e is None else str(e) for e in shape) + ")"
        raise ValueError(f"{name}: shape {tuple(arr.shape)}, expected {want}")


def _check_dtype(name: str, arr: np.ndarray, kind: str) -> None:
    if arr.dtype.kind not in kind:
        raise ValueError(f"{name}: dtype {arr.dtype}, expected one of kinds {kind!r}")


def _check_finite(name: str, arr: np.ndarray) -> None:
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0].tolist()
        raise ValueError(f"{name}: non-finite value at index {bad}")


@dataclass(frozen=True)
class Ragged:
    """A list of variable-length arrays stored flat.

    ``values``: (P, ...) all items concatenated; ``offsets``: (n + 1,) int64, item ``i`` is
    ``values[offsets[i]:offsets[i + 1]]``. Flat storage keeps a map of thousands of lanes in a few
    contiguous arrays (cheap to write, read and map).
    """

    values: np.ndarray
    offsets: np.ndarray

    @staticmethod
    def from_list(items: list[np.ndarray], dtype: np.dtype | type, width: int | None = None) -> Ragged:
        shape_tail: tuple[int, ...] = () if width is None else (width,)
        lengths = np.array([len(a) for a in items], dtype=np.int64)
        offsets = np.zeros(len(items) + 1, dtype=np.int64)
        np.cumsum(lengths, out=offsets[1:])
        if items and offsets[-1] > 0:
            values = np.concatenate([np.asarray(a, dtype=dtype).reshape((-1, *shape_tail)) for a in items])
        else:
            values = np.zeros((0, *shape_tail), dtype=dtype)
        return Ragged(values=values, offsets=offsets)

    def __len__(self) -> int:
        return len(self.offsets) - 1

    def __getitem__(self, i: int) -> np.ndarray:
        return self.values[self.offsets[i] : self.offsets[i + 1]]

    @property
    def lengths(self) -> np.ndarray:
        """(n,) number of values per item."""
        return np.diff(self.offsets)

    @cached_property
    def item_index(self) -> np.ndarray:
        """(P,) index of the item each value belongs to."""
        return np.repeat(np.arange(len(self)), self.lengths)

    def validate(self, name: str, width: int | None = None) -> None:
        _check_shape(f"{name}.offsets", self.offsets, (None,))
        _check_dtype(f"{name}.offsets", self.offsets, "iu")
        if len(self.offsets) == 0 or self.offsets[0] != 0:
            raise ValueError(f"{name}.offsets: must start at 0")
        if np.any(np.diff(self.offsets) < 0):
            raise ValueError(f"{name}.offsets: must be non-decreasing")
        expected_rows = int(self.offsets[-1])
        tail = () if width is None else (width,)
        _check_shape(f"{name}.values", self.values, (expected_rows, *tail))


@dataclass(frozen=True)
class AgentTracks:
    """States of ``N`` agents over ``T`` steps at 10 Hz.

    - ``ids``: (N,) str, unique per scenario;
    - ``types``: (N,) int8 :class:`AgentType`;
    - ``length``, ``width``: (N,) float32 box size [m];
    - ``states``: (N, T, S) float64 box centre x, y [m], heading [rad], vx, vy [m/s]
      (columns :class:`AgentState`); values where ``valid`` is False are 0 and meaningless;
    - ``valid``: (N, T) bool.
    """

    ids: np.ndarray
    types: np.ndarray
    length: np.ndarray
    width: np.ndarray
    states: np.ndarray
    valid: np.ndarray

    @property
    def num_agents(self) -> int:
        return int(self.states.shape[0])

    @property
    def num_steps(self) -> int:
        return int(self.states.shape[1])

    @property
    def xy(self) -> np.ndarray:
        """(N, T, 2) box centres [m]."""
        return self.states[..., AgentState.X : AgentState.Y + 1]

    @property
    def heading(self) -> np.ndarray:
        """(N, T) heading [rad]."""
        return self.states[..., AgentState.HEADING]

    @property
    def velocity(self) -> np.ndarray:
        """(N, T, 2) velocity [m/s]."""
        return self.states[..., AgentState.VX : AgentState.VY + 1]

    @property
    def speed(self) -> np.ndarray:
        """(N, T) speed [m/s]."""
        return np.linalg.norm(self.velocity, axis=-1)

    def validate(self) -> None:
        n = len(self.ids)
        _check_shape("agents.ids", self.ids, (n,))
        _check_dtype("agents.ids", self.ids, "U")
        if len(set(self.ids.tolist())) != n:
            raise ValueError("agents.ids: ids must be unique")
        _check_shape("agents.types", self.types, (n,))
        _check_dtype("agents.types", self.types, "iu")
        valid_types = {int(t) for t in AgentType}
        bad = set(np.unique(self.types).tolist()) - valid_types
        if bad:
            raise ValueError(f"agents.types: unknown AgentType values {sorted(bad)}")
        for name in ("length", "width"):
            arr = getattr(self, name)
            _check_shape(f"agents.{name}", arr, (n,))
            _check_finite(f"agents.{name}", arr)
            if np.any(arr <= 0):
                raise ValueError(f"agents.{name}: sizes must be > 0, min is {arr.min()}")
        _check_shape("agents.states", self.states, (n, None, NUM_STATE))
        _check_dtype("agents.states", self.states, "f")
        _check_shape("agents.valid", self.valid, (n, self.states.shape[1]))
        _check_dtype("agents.valid", self.valid, "b")
        _check_finite("agents.states[valid]", self.states[self.valid])
        h = self.states[..., AgentState.HEADING][self.valid]
        if h.size and (h.max() > np.pi + 1e-6 or h.min() <= -np.pi - 1e-6):
            raise ValueError(
                f"agents.states heading: range [{h.min():.3f}, {h.max():.3f}], expected (-pi, pi]"
            )


@dataclass(frozen=True)
class MapData:
    """A vector map: lanes (polylines) and areas (polygons).

    Lanes, ``L`` of them, stored flat (:class:`Ragged` over ``P`` points):

    - ``lane_ids``: (L,) str;
    - ``centerline``, ``left_boundary``, ``right_boundary``: Ragged (P, 2) float64 [m], the three
      share one ``offsets`` so point ``j`` of a lane is matched across them; boundaries are as seen
      in the driving direction;
    - ``kind``: (L,) int8 :class:`LaneKind`; ``speed_limit``: (L,) float32 [m/s], NaN unknown;
    - ``successors``, ``predecessors``: Ragged (E,) int32 lane indices;
    - ``left_neighbor``, ``right_neighbor``: (L,) int32 lane index of the adjacent lane in the same
      direction, -1 when none.

    Areas, ``A`` of them: ``area_ids`` (A,) str, ``area_kind`` (A,) int8 :class:`AreaKind`,
    ``area_polygons`` Ragged (Q, 2) float64 [m] outlines.
    """

    map_id: str
    lane_ids: np.ndarray
    centerline: Ragged
    left_boundary: Ragged
    right_boundary: Ragged
    kind: np.ndarray
    speed_limit: np.ndarray
    successors: Ragged
    predecessors: Ragged
    left_neighbor: np.ndarray
    right_neighbor: np.ndarray
    area_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype="<U1"))
    area_kind: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int8))
    area_polygons: Ragged = field(
        default_factory=lambda: Ragged(np.zeros((0, 2)), np.zeros(1, dtype=np.int64))
    )

    @property
    def num_lanes(self) -> int:
        return len(self.lane_ids)

    @cached_property
    def lane_index(self) -> dict[str, int]:
        """Lane id -> lane index."""
        return {lid: i for i, lid in enumerate(self.lane_ids.tolist())}

    @cached_property
    def lane_length(self) -> np.ndarray:
        """(L,) centreline length [m]."""
        pts = self.centerline.values
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        owner = self.centerline.item_index[1:]
        same = owner == self.centerline.item_index[:-1]
        out = np.zeros(self.num_lanes)
        np.add.at(out, owner[same], seg[same])
        return out

    def validate(self) -> None:
        n = len(self.lane_ids)
        _check_shape("map.lane_ids", self.lane_ids, (n,))
        _check_dtype("map.lane_ids", self.lane_ids, "U")
        if n == 0:
            raise ValueError("map.lane_ids: the map has no lanes")
        if len(self.lane_index) != n:
            raise ValueError("map.lane_ids: lane ids must be unique")
        for name in ("centerline", "left_boundary", "right_boundary"):
            rag: Ragged = getattr(self, name)
            rag.validate(f"map.{name}", width=2)
            if len(rag) != n:
                raise ValueError(f"map.{name}: {len(rag)} lanes, expected {n}")
            _check_finite(f"map.{name}.values", rag.values)
        for name in ("left_boundary", "right_boundary"):
            if not np.array_equal(getattr(self, name).offsets, self.centerline.offsets):
                raise ValueError(f"map.{name}.offsets: must equal map.centerline.offsets")
        if np.any(self.centerline.lengths < 2):
            i = int(np.argmax(self.centerline.lengths < 2))
            raise ValueError(f"map.centerline: lane {self.lane_ids[i]!r} has fewer than 2 points")
        _check_shape("map.kind", self.kind, (n,))
        bad = set(np.unique(self.kind).tolist()) - {int(k) for k in LaneKind}
        if bad:
            raise ValueError(f"map.kind: unknown LaneKind values {sorted(bad)}")
        _check_shape("map.speed_limit", self.speed_limit, (n,))
        for name in ("successors", "predecessors"):
            rag = getattr(self, name)
            rag.validate(f"map.{name}")
            if len(rag) != n:
                raise ValueError(f"map.{name}: {len(rag)} lanes, expected {n}")
            if rag.values.size and (rag.values.min() < 0 or rag.values.max() >= n):
                raise ValueError(f"map.{name}: lane index out of range [0, {n})")
        for name in ("left_neighbor", "right_neighbor"):
            arr = getattr(self, name)
            _check_shape(f"map.{name}", arr, (n,))
            if arr.size and (arr.min() < -1 or arr.max() >= n):
                raise ValueError(f"map.{name}: lane index out of range [-1, {n})")
        a = len(self.area_ids)
        _check_shape("map.area_kind", self.area_kind, (a,))
        bad = set(np.unique(self.area_kind).tolist()) - {int(k) for k in AreaKind}
        if bad:
            raise ValueError(f"map.area_kind: unknown AreaKind values {sorted(bad)}")
        self.area_polygons.validate("map.area_polygons", width=2)
        if len(self.area_polygons) != a:
            raise ValueError(f"map.area_polygons: {len(self.area_polygons)} areas, expected {a}")


@dataclass(frozen=True)
class Route:
    """Where the ego is going.

    - ``primary``: (R,) int32 ordered lane indices from the ego's lane at t0 towards the destination;
    - ``secondary``: Ragged (Q,) int32, each item another ordered lane sequence (an alternative path
      in the lane graph that also leads towards the destination, or a lane parallel to the
      primary route followed forward);
    - ``destination``: (2,) float64 [m], the end of the route.
    """

    primary: np.ndarray
    secondary: Ragged
    destination: np.ndarray

    def validate(self, num_lanes: int) -> None:
        _check_shape("route.primary", self.primary, (None,))
        _check_dtype("route.primary", self.primary, "iu")
        if len(self.primary) == 0:
            raise ValueError("route.primary: the route is empty")
        self.secondary.validate("route.secondary")
        for name, arr in (("route.primary", self.primary), ("route.secondary", self.secondary.values)):
            if arr.size and (arr.min() < 0 or arr.max() >= num_lanes):
                raise ValueError(f"{name}: lane index out of range [0, {num_lanes})")
        _check_shape("route.destination", self.destination, (2,))
        _check_finite("route.destination", self.destination)


@dataclass(frozen=True)
class TrafficLights:
    """Traffic-light states of the controlled lanes at every step.

    - ``lane_index``: (M,) int32 map lane indices (usually junction connectors);
    - ``states``: (M, T) int8 :class:`TrafficLightState`.
    """

    lane_index: np.ndarray
    states: np.ndarray

    @staticmethod
    def empty(num_steps: int) -> TrafficLights:
        return TrafficLights(np.zeros(0, np.int32), np.zeros((0, num_steps), np.int8))

    def validate(self, num_lanes: int, num_steps: int) -> None:
        m = len(self.lane_index)
        _check_shape("traffic_lights.lane_index", self.lane_index, (m,))
        _check_shape("traffic_lights.states", self.states, (m, num_steps))
        if m and (self.lane_index.min() < 0 or self.lane_index.max() >= num_lanes):
            raise ValueError(f"traffic_lights.lane_index: out of range [0, {num_lanes})")
        if self.states.size and (self.states.min() < 0 or self.states.max() > 3):
            raise ValueError("traffic_lights.states: values must be TrafficLightState (0..3)")


@dataclass(frozen=True)
class SimRestart:
    """What closed-loop simulation needs to restart SUMO at the scenario's first step.

    ``state_xml_gz``: a gzip-compressed SUMO state (``simulation.saveState``) taken at
    ``sim_time_s``, the simulation time of step 0 of the scenario. The network is the dataset's
    stored ``.net.xml`` of the scenario's map.
    """

    sim_time_s: float
    state_xml_gz: bytes


@dataclass(frozen=True)
class Scenario:
    """One scenario: agents over a time window, the map, the ego's route and traffic lights.

    Step ``current_index`` is t0 (the present); steps before it are history, after it the future.
    With the default contract: ``current_index`` = 20 (2 s of history, 21 states) and
    ``T`` = 101 (8 s future) for training or 171 (15 s) for closed loop. ``agents[ego_index]`` is
    the ego and is valid at every step.
    """

    scenario_id: str
    source: str
    map: MapData
    agents: AgentTracks
    ego_index: int
    current_index: int
    route: Route
    traffic_lights: TrafficLights
    types: tuple[str, ...] = ()
    dt: float = 0.1
    restart: SimRestart | None = None

    @property
    def num_future(self) -> int:
        return self.agents.num_steps - self.current_index - 1

    @property
    def ego_states(self) -> np.ndarray:
        """(T, S) ego states."""
        return self.agents.states[self.ego_index]

    def validate(self) -> None:
        if not self.scenario_id:
            raise ValueError("scenario_id: must be a non-empty string")
        self.map.validate()
        self.agents.validate()
        n, t = self.agents.num_agents, self.agents.num_steps
        if not 0 <= self.ego_index < n:
            raise ValueError(f"ego_index: {self.ego_index}, expected in [0, {n})")
        if not 0 <= self.current_index < t:
            raise ValueError(f"current_index: {self.current_index}, expected in [0, {t})")
        if not self.agents.valid[self.ego_index].all():
            missing = np.flatnonzero(~self.agents.valid[self.ego_index]).tolist()
            raise ValueError(f"agents.valid[ego]: the ego is invalid at steps {missing[:10]}")
        self.route.validate(self.map.num_lanes)
        self.traffic_lights.validate(self.map.num_lanes, t)
        known = {str(s) for s in ScenarioType}
        unknown = [s for s in self.types if s not in known]
        if unknown:
            raise ValueError(f"types: unknown scenario types {unknown}")
        if not np.isclose(self.dt, 0.1):
            raise ValueError(f"dt: {self.dt}, expected 0.1 (10 Hz)")
