"""What the real-data adapters share: a log in source form, 10 Hz resampling, window cutting.

Each adapter reads its format into a :class:`RawLog` (all agents of one log over the log's own
time stamps, in a metric world frame, with the map already a :class:`MapData`), and
:func:`scenarios_from_log` turns it into contract :class:`Scenario` windows:

1. **10 Hz.** Logs whose steps are 0.1 s apart (within :data:`RATE_TOLERANCE_S` per step: Waymo's
   and AV2's sweeps jitter by < 1 ms) are used as they are; others are resampled onto a 0.1 s
   grid (positions, velocities linearly, headings along the shorter arc; a resampled state is
   valid when both source states around it are; traffic lights hold their last state).
2. **Windows.** A window is 21 history states (2 s, t0 included) and 80 future steps (8 s):
   ``T`` = 101, ``current_index`` = 20. Windows are cut from the stretches where the ego is
   valid, from the first such step on, ``stride`` steps apart (default: one window length, so
   windows do not overlap). Other agents are kept when valid at any step of the window; steps
   outside their track are invalid.
3. **Short logs.** When the ego's longest valid stretch is shorter than 101 steps but still holds
   2 s of history and at least :data:`MIN_FUTURE_STEPS` future steps, the log gives one window of
   that stretch's length: ``current_index`` stays 20 and the future is shorter (Waymo's 9.1 s
   scenarios give ``T`` = 91: 2 s of history, 7 s of future). A shard holds scenarios of one
   ``T``, so such windows land in their own shards, and the manifest counts scenarios per future
   length (``future_steps``). Logs shorter still are skipped with the reason.
4. **Route and tags.** The ego's primary route is recovered by matching its logged future to the
   lane graph (:mod:`int2planner.scenario.matching`); scenario types come from
   :func:`int2planner.scenario.tags.tag_scenario`.

**Plausibility.** Adapters check their source fields with :func:`check_values` and
:func:`check_timestamps` (so that an error names the file and the field), and
:func:`scenarios_from_log` checks the :class:`RawLog` again with :func:`check_log`: time stamps
finite, strictly increasing and at most :data:`MAX_STEP_S` apart; positions and map points finite
and within :data:`MAX_COORD_M`; speeds within :data:`MAX_SPEED_MPS`; box sizes within
``(0, MAX_SIZE_M]``. Invalid steps are not checked (sources write anything there).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from int2planner.errors import InputError
from int2planner.geometry import wrap_angle
from int2planner.scenario.containers import AgentTracks, MapData, Scenario, TrafficLights
from int2planner.scenario.lanegraph import LaneGraph
from int2planner.scenario.matching import recover_route
from int2planner.scenario.tags import tag_scenario
from int2planner.scenario.types import AgentState, AgentType, TrafficLightState

DT_S = 0.1
HISTORY_STEPS = 20  # states before t0; with t0 itself 21 states = 2 s
FUTURE_STEPS = 80  # 8 s
WINDOW_STEPS = HISTORY_STEPS + 1 + FUTURE_STEPS
MIN_FUTURE_STEPS = 30  # 3 s: below this a log gives no scenario
RATE_TOLERANCE_S = 0.01

# Plausibility bounds (module docstring): far beyond any real log, well inside float32/float64.
MAX_COORD_M = 1e8  # |x|, |y| of agents and map points (UTM northings stay below 1e7)
MAX_SPEED_MPS = 1e4
MAX_HEADING_RAD = 1e4  # headings are wrapped; this only refuses garbage such as 1e300
MAX_SIZE_M = 100.0  # box length / width
MAX_STEP_S = 2.0  # between consecutive time stamps; resampling to 10 Hz stays linear in the log
MAX_STEPS = 100_000  # time stamps per log (almost 3 h at 10 Hz)
MAX_AGENT_STEPS = 10_000_000  # agents x time stamps of one log (its states: 400 MB as float64)


def check_agent_steps(agents: int, steps: int, where: str) -> None:
    """Raise :class:`InputError` before a log of ``agents`` x ``steps`` states is allocated when it
    would exceed :data:`MAX_AGENT_STEPS`."""
    if agents * steps > MAX_AGENT_STEPS:
        raise InputError(
            f"{where}: {agents} agents x {steps} time stamps, more than the {MAX_AGENT_STEPS} "
            "agent states a log may hold"
        )


# Box sizes [m] (length, width) for sources that give none (AV2 motion forecasting). Vehicle and
# cyclist sizes are the ones av2's own scenario visualisation assumes.
DEFAULT_SIZE_M: dict[AgentType, tuple[float, float]] = {
    AgentType.CAR: (4.0, 2.0),
    AgentType.BUS: (12.0, 2.6),
    AgentType.TRUCK: (8.0, 2.5),
    AgentType.CYCLIST: (2.0, 0.7),
    AgentType.TRICYCLE: (2.5, 1.2),
    AgentType.PEDESTRIAN: (0.7, 0.7),
    AgentType.STATIC: (1.0, 1.0),
}


@dataclass(frozen=True)
class RawLog:
    """One recorded log in source form, before windowing.

    - ``timestamps_s``: (n,) float64 seconds, increasing;
    - ``agent_ids`` (N,) str, ``agent_types`` (N,) int8 :class:`AgentType`, ``length``,
      ``width`` (N,) float32 [m];
    - ``states``: (N, n, S) float64 (columns :class:`AgentState`), ``valid``: (N, n) bool;
    - ``ego_index``: the ego's row;
    - ``tl_lane_index``: (M,) int32 map lane indices, ``tl_states``: (M, n) int8
      :class:`TrafficLightState`.
    """

    log_id: str
    source: str
    map: MapData
    timestamps_s: np.ndarray
    agent_ids: np.ndarray
    agent_types: np.ndarray
    length: np.ndarray
    width: np.ndarray
    states: np.ndarray
    valid: np.ndarray
    ego_index: int
    tl_lane_index: np.ndarray | None = None
    tl_states: np.ndarray | None = None

    @property
    def num_steps(self) -> int:
        return int(self.states.shape[1])


def _where(index: tuple[int, ...]) -> str:
    return f"index {index[0]}" if len(index) == 1 else f"index ({', '.join(map(str, index))})"


def check_values(
    values: np.ndarray, where: str, limit: float, unit: str = "", mask: np.ndarray | None = None
) -> None:
    """Raise :class:`InputError` ``"<where>: ..."`` unless ``values`` are finite with ``|v| <= limit``.

    ``mask`` (shaped like the leading axes of ``values``) selects the entries that are checked,
    e.g. the valid steps of a track. ``where`` names the file and the field."""
    v = np.asarray(values, np.float64)
    bad = ~np.isfinite(v) | (np.abs(np.nan_to_num(v)) > limit)
    if mask is not None:
        m = np.asarray(mask, bool)
        bad &= m.reshape(m.shape + (1,) * (v.ndim - m.ndim))
    if not bad.any():
        return
    index = tuple(int(i) for i in np.argwhere(bad)[0])
    x = float(v[index])
    what = "NaN" if np.isnan(x) else f"{x:.6g}" if np.isinf(x) else f"{x:.6g}, beyond ±{limit:g}{unit}"
    raise InputError(f"{where}: {what} at {_where(index)}")


Dim = int | tuple[int, ...] | None


def as_numbers(value: object, where: str, shape: tuple[Dim, ...] | None = None) -> np.ndarray:
    """``value`` as a float64 array, else :class:`InputError` ``"<where>: ..."``.

    ``shape`` (optional) gives each axis: an int, a tuple of allowed sizes, or None for any."""
    if isinstance(value, str | bytes | dict) or value is None:
        raise InputError(f"{where}: a {type(value).__name__}, expected an array of numbers")
    try:
        arr = np.asarray(value)
    except (ValueError, TypeError, OverflowError) as e:
        raise InputError(f"{where}: not an array of numbers ({e})") from None
    if arr.dtype.kind not in "biuf":
        raise InputError(f"{where}: values of type {arr.dtype}, expected numbers")
    if shape is not None:
        ok = arr.ndim == len(shape) and all(
            d is None or (arr.shape[i] in d if isinstance(d, tuple) else arr.shape[i] == d)
            for i, d in enumerate(shape)
        )
        if not ok:
            want = ", ".join(
                "any" if d is None else " or ".join(map(str, d)) if isinstance(d, tuple) else str(d)
                for d in shape
            )
            raise InputError(f"{where}: shape {arr.shape}, expected ({want})")
    return arr.astype(np.float64)


def check_timestamps(t: np.ndarray, where: str) -> np.ndarray:
    """``t`` as float64 seconds after checking it is a usable time base; else :class:`InputError`.

    At least 2 and at most :data:`MAX_STEPS` finite stamps, strictly increasing, consecutive ones
    at most :data:`MAX_STEP_S` apart."""
    t = np.asarray(t, np.float64)
    if t.ndim != 1:
        raise InputError(f"{where}: expected a 1-D sequence of time stamps, got shape {t.shape}")
    if not 2 <= len(t) <= MAX_STEPS:
        raise InputError(f"{where}: {len(t)} time stamp(s), expected 2 to {MAX_STEPS}")
    check_values(t, where, 1e12, " s")
    d = np.diff(t)
    back = np.flatnonzero(d <= 0)
    if back.size:
        k = int(back[0]) + 1
        raise InputError(
            f"{where}: timestamps not strictly increasing at index {k} ({t[k]:.9g} after {t[k - 1]:.9g})"
        )
    jump = np.flatnonzero(d > MAX_STEP_S)
    if jump.size:
        k = int(jump[0]) + 1
        raise InputError(
            f"{where}: timestamps jump by {d[k - 1]:.6g} s at index {k} "
            f"(at most {MAX_STEP_S:g} s between steps)"
        )
    return t


def check_log(log: RawLog) -> None:
    """Raise ``ValueError`` naming the :class:`RawLog` field when ``log`` is not usable.

    Adapters check their source fields first (with the file's field names); this is the last
    guard before windowing, so that no adapter can hand NaNs or mismatched shapes on."""
    try:
        t = check_timestamps(log.timestamps_s, "timestamps_s")
        n = len(t)
        states, valid = np.asarray(log.states), np.asarray(log.valid)
        if states.ndim != 3 or states.shape[1:] != (n, len(AgentState)) or not len(states):
            raise InputError(f"states: shape {states.shape}, expected (agents >= 1, {n}, {len(AgentState)})")
        num = len(states)
        if valid.shape != (num, n) or valid.dtype != bool:
            raise InputError(f"valid: shape {valid.shape} {valid.dtype}, expected ({num}, {n}) bool")
        for name, arr in (("agent_ids", log.agent_ids), ("agent_types", log.agent_types)):
            if np.shape(arr) != (num,):
                raise InputError(f"{name}: shape {np.shape(arr)}, expected ({num},)")
        if not 0 <= log.ego_index < num:
            raise InputError(f"ego_index: {log.ego_index}, expected in [0, {num})")
        check_values(states[..., : AgentState.Y + 1], "states (x, y)", MAX_COORD_M, " m", valid)
        check_values(states[..., AgentState.HEADING], "states (heading)", MAX_HEADING_RAD, " rad", valid)
        check_values(states[..., AgentState.VX :], "states (velocity)", MAX_SPEED_MPS, " m/s", valid)
        for name, arr in (("length", log.length), ("width", log.width)):
            a = np.asarray(arr, np.float64)
            if a.shape != (num,):
                raise InputError(f"{name}: shape {a.shape}, expected ({num},)")
            check_values(a, name, MAX_SIZE_M, " m")
            if (a <= 0).any():
                raise InputError(f"{name}: {a.min():.6g} at index {int(np.argmin(a))}, expected > 0")
        if log.tl_states is not None and np.shape(log.tl_states)[1:] != (n,):
            raise InputError(f"tl_states: shape {np.shape(log.tl_states)}, expected (lights, {n})")
        m = log.map
        for name, rag in (
            ("map centerline", m.centerline),
            ("map left_boundary", m.left_boundary),
            ("map right_boundary", m.right_boundary),
            ("map area_polygons", m.area_polygons),
        ):
            check_values(rag.values, name, MAX_COORD_M, " m")
    except InputError as e:
        raise ValueError(str(e)) from None


def velocity_from_positions(xy: np.ndarray, valid: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(N, n, 2) velocities [m/s] by central differences of (N, n, 2) positions over valid steps.

    One-sided differences at the ends of a valid stretch; zero for an isolated valid step.
    """
    n_agents, n = valid.shape
    vel = np.zeros((n_agents, n, 2))
    if n < 2:
        return vel
    dt = np.diff(t)  # (n-1,)
    fwd_ok = valid[:, 1:] & valid[:, :-1]  # (N, n-1)
    fwd = np.where(fwd_ok[..., None], np.diff(xy, axis=1) / dt[None, :, None], 0.0)
    has_prev = np.zeros_like(valid)
    has_next = np.zeros_like(valid)
    has_prev[:, 1:] = fwd_ok
    has_next[:, :-1] = fwd_ok
    prev_v = np.zeros_like(vel)
    next_v = np.zeros_like(vel)
    prev_v[:, 1:] = fwd
    next_v[:, :-1] = fwd
    both = has_prev & has_next
    vel = np.where(both[..., None], 0.5 * (prev_v + next_v), vel)
    vel = np.where((has_prev & ~has_next)[..., None], prev_v, vel)
    vel = np.where((has_next & ~has_prev)[..., None], next_v, vel)
    return np.where(valid[..., None], vel, 0.0)


def is_10hz(t: np.ndarray) -> bool:
    """True when consecutive stamps are 0.1 s apart within :data:`RATE_TOLERANCE_S`."""
    return len(t) < 2 or bool(np.all(np.abs(np.diff(t) - DT_S) <= RATE_TOLERANCE_S))


def resample_to_10hz(log: RawLog) -> RawLog:
    """``log`` on a 0.1 s grid from its first stamp (see the module docstring, point 1)."""
    t = np.asarray(log.timestamps_s, np.float64)
    if is_10hz(t):
        return log
    n_out = int(np.floor((t[-1] - t[0]) / DT_S + 1e-6)) + 1
    grid = t[0] + DT_S * np.arange(n_out)
    right = np.clip(np.searchsorted(t, grid, side="left"), 0, len(t) - 1)
    exact = np.abs(t[right] - grid) < 1e-6
    left = np.where(exact, right, np.clip(right - 1, 0, len(t) - 1))
    span = np.maximum(t[right] - t[left], 1e-9)
    w = np.where(exact, 0.0, (grid - t[left]) / span)  # (n_out,)
    sl, sr = log.states[:, left], log.states[:, right]  # (N, n_out, S)
    out = sl + w[None, :, None] * (sr - sl)
    dh = wrap_angle(sr[..., AgentState.HEADING] - sl[..., AgentState.HEADING])
    out[..., AgentState.HEADING] = wrap_angle(sl[..., AgentState.HEADING] + w[None, :] * dh)
    valid = log.valid[:, left] & log.valid[:, right]
    out[~valid] = 0.0
    tl_states = log.tl_states
    if tl_states is not None and tl_states.size:
        hold = np.clip(np.searchsorted(t, grid + 1e-6, side="right") - 1, 0, len(t) - 1)
        tl_states = tl_states[:, hold]
    elif tl_states is not None:
        tl_states = np.zeros((0, n_out), np.int8)
    return replace(log, timestamps_s=grid, states=out, valid=valid, tl_states=tl_states)


def window_starts(ego_valid: np.ndarray, length: int, stride: int) -> list[int]:
    """Starts of windows of ``length`` steps in which the ego is valid throughout, ``stride`` apart."""
    n = len(ego_valid)
    starts: list[int] = []
    s = 0
    while s + length <= n:
        bad = np.flatnonzero(~ego_valid[s : s + length])
        if bad.size:
            s += int(bad[-1]) + 1
            continue
        starts.append(s)
        s += stride
    return starts


def _longest_run(valid: np.ndarray) -> tuple[int, int]:
    """(start, length) of the longest run of True."""
    best = (0, 0)
    start = None
    for i, v in enumerate([*valid.tolist(), False]):
        if v and start is None:
            start = i
        elif not v and start is not None:
            if i - start > best[1]:
                best = (start, i - start)
            start = None
    return best


def plan_windows(ego_valid: np.ndarray, stride: int | None = None) -> tuple[list[int], int]:
    """Window starts and window length for an ego validity mask (module docstring, points 2-3).

    Returns ([], 0) when the log is too short for any scenario.
    """
    stride = WINDOW_STEPS if stride is None else stride
    if stride < 1:
        raise ValueError(f"stride: {stride}, expected >= 1")
    starts = window_starts(ego_valid, WINDOW_STEPS, stride)
    if starts:
        return starts, WINDOW_STEPS
    start, run = _longest_run(ego_valid)
    if run >= HISTORY_STEPS + 1 + MIN_FUTURE_STEPS:
        return [start], run
    return [], 0


def scenarios_from_log(
    log: RawLog, stride: int | None = None, graph: LaneGraph | None = None
) -> tuple[list[Scenario], str | None]:
    """Cut ``log`` into contract scenarios; returns (scenarios, reason when there are none).

    Raises ``ValueError`` when the log fails :func:`check_log`."""
    check_log(log)
    log = resample_to_10hz(log)
    ego_valid = log.valid[log.ego_index]
    starts, length = plan_windows(ego_valid, stride)
    if not starts:
        _, run = _longest_run(ego_valid)
        need = HISTORY_STEPS + 1 + MIN_FUTURE_STEPS
        return [], (
            f"the ego is valid for at most {run} consecutive 10 Hz steps; a scenario needs {need} "
            f"(2 s history + {MIN_FUTURE_STEPS * DT_S:.0f} s future)"
        )
    graph = graph or LaneGraph(log.map)
    out: list[Scenario] = []
    for k, s in enumerate(starts):
        sl = slice(s, s + length)
        valid = log.valid[:, sl]
        keep = valid.any(axis=1)
        keep[log.ego_index] = True
        rows = np.flatnonzero(keep)
        ego_index = int(np.searchsorted(rows, log.ego_index))
        states = log.states[rows, sl].copy()
        valid = valid[rows]
        states[~valid] = 0.0
        states[..., AgentState.HEADING] = np.where(valid, wrap_angle(states[..., AgentState.HEADING]), 0.0)
        agents = AgentTracks(
            ids=np.asarray(log.agent_ids[rows]).astype(str),
            types=np.asarray(log.agent_types[rows], np.int8),
            length=np.asarray(log.length[rows], np.float32),
            width=np.asarray(log.width[rows], np.float32),
            states=states,
            valid=valid,
        )
        if log.tl_lane_index is not None and log.tl_states is not None and len(log.tl_lane_index):
            lights = TrafficLights(
                np.asarray(log.tl_lane_index, np.int32), np.asarray(log.tl_states[:, sl], np.int8)
            )
        else:
            lights = TrafficLights.empty(length)
        ego = states[ego_index]
        route = recover_route(
            graph,
            ego[HISTORY_STEPS:, AgentState.X : AgentState.Y + 1],
            ego[HISTORY_STEPS:, AgentState.HEADING],
        )
        sid = log.log_id if len(starts) == 1 else f"{log.log_id}_{k:03d}"
        scenario = Scenario(
            scenario_id=sid,
            source=log.source,
            map=log.map,
            agents=agents,
            ego_index=ego_index,
            current_index=HISTORY_STEPS,
            route=route,
            traffic_lights=lights,
        )
        scenario = replace(scenario, types=tag_scenario(scenario))
        scenario.validate()
        out.append(scenario)
    return out, None


def light_state_from_name(name: str) -> TrafficLightState:
    """Waymo / ScenarioNet lane-state names (``LANE_STATE_*``) -> :class:`TrafficLightState`."""
    n = name.upper()
    if n.endswith("STOP"):
        return TrafficLightState.RED
    if n.endswith("CAUTION"):
        return TrafficLightState.YELLOW
    if n.endswith("GO"):
        return TrafficLightState.GREEN
    return TrafficLightState.UNKNOWN
