"""Saved episodes (``simulate --save-episodes``): what an animation or a report needs to replay a
closed-loop episode, and when each failed metric first failed.

One .npz per scenario (plain arrays, no pickle) with a JSON string ``meta``; see
:class:`SavedEpisode` for the fields. Written atomically with fixed zip dates, so that the same
episode always gives the same bytes.
"""

from __future__ import annotations

import hashlib
import json
import re
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from int2planner.metrics.closed_loop import EpisodeContext, EpisodeLog, MetricName
from int2planner.metrics.closed_loop.collisions import find_collisions
from int2planner.metrics.closed_loop.comfort import comfort_signals, within_bounds
from int2planner.metrics.closed_loop.drivable_area import MAX_VIOLATION_M
from int2planner.metrics.closed_loop.driving_direction import COMPLIANCE_M, WINDOW_S, progress_along_lanes
from int2planner.metrics.closed_loop.progress import MAKING_PROGRESS_RATIO, progress_ratio
from int2planner.metrics.closed_loop.speed_limit import lane_speed_limit, overspeed
from int2planner.metrics.closed_loop.ttc import LEAST_MIN_TTC_S, time_to_collision
from int2planner.scenario.containers import AgentTracks, MapData, Ragged, Scenario
from int2planner.scenario.types import AgentState
from int2planner.simulation.episode import EpisodeResult

EPISODE_FORMAT = "int2planner-episode"
EPISODE_VERSION = 1
MAP_MARGIN_M = 100.0  # the map saved with an episode: the ego's path's bounding box and this around it
LIGHT_BAR_M = 3.0  # a traffic light is drawn as this much of its lane from the stop line


def safe_name(text: str) -> str:
    """``text`` as a file name: characters other than letters, digits, ``.``, ``_`` and ``-``
    replaced by ``_`` (then a short hash of ``text``, so that distinct names stay distinct)."""
    safe = re.sub(r"[^A-Za-z0-9._-]", "_", text).lstrip(".")[:150]
    if safe != text or not safe:
        safe = f"{safe}-{hashlib.sha1(text.encode()).hexdigest()[:8]}"
    return safe


def episode_file_name(scenario_id: str) -> str:
    """The file name of a scenario's saved episode."""
    return safe_name(scenario_id) + ".npz"


def failure_events(log: EpisodeLog, metrics: dict[str, float]) -> dict[str, dict[str, Any]]:
    """For each closed-loop metric of ``metrics`` (the scores of ``log``) below 1, when it first
    failed: ``{"frame": f, "time_s": f * dt, "value": score, "what": "..."}`` with ``f`` the
    episode frame (0 = t0) at which the condition the metric scores first held:

    - no_ego_at_fault_collisions: the first at-fault collision;
    - drivable_area_compliance: the first frame with an ego corner >= 0.3 m outside;
    - driving_direction_compliance: the first frame ending a 1 s window with >= 2 m driven
      against the lane;
    - time_to_collision_within_bound: the first frame with a TTC <= 0.95 s;
    - speed_limit_compliance: the first frame above the lane's limit;
    - ego_is_comfortable: the first frame at which a smoothed signal is out of its bounds;
    - ego_is_making_progress: the last frame (judged over the whole episode);
    - ego_progress: ``frame`` None (a ratio over the whole episode, not an event).

    The scores are not recomputed: these are the metrics' own per-frame quantities."""
    ctx = EpisodeContext(log)
    failed = {str(k): float(v) for k, v in metrics.items() if k in set(MetricName) and v < 1.0}
    events: dict[str, dict[str, Any]] = {}

    def first(mask: np.ndarray) -> int | None:
        return int(np.argmax(mask)) if mask.any() else None

    def add(name: str, frame: int | None, what: str) -> None:
        t = None if frame is None else round(frame * log.dt, 3)
        events[name] = {"frame": frame, "time_s": t, "value": failed[name], "what": what}

    collisions = None
    if MetricName.NO_EGO_AT_FAULT_COLLISIONS in failed or MetricName.TIME_TO_COLLISION_WITHIN_BOUND in failed:
        collisions = find_collisions(ctx)
    if MetricName.NO_EGO_AT_FAULT_COLLISIONS in failed and collisions is not None:
        c = next((c for c in collisions if c.at_fault), None)
        what = (
            "" if c is None else f"at-fault collision with {log.agents.ids[c.agent]} ({c.kind.name.lower()})"
        )
        add(MetricName.NO_EGO_AT_FAULT_COLLISIONS, None if c is None else c.frame, what)
    if MetricName.DRIVABLE_AREA_COMPLIANCE in failed:
        outside = ctx.geom.distance_outside(ctx.ego_corners).max(axis=1)
        f = first(outside >= MAX_VIOLATION_M)
        add(MetricName.DRIVABLE_AREA_COMPLIANCE, f, "" if f is None else f"{outside[f]:.2f} m off the road")
    if MetricName.DRIVING_DIRECTION_COMPLIANCE in failed:
        p = progress_along_lanes(ctx)  # as max_wrong_way_m: the last n + 1 frames' sum
        n = round(WINDOW_S / log.dt)
        cum = np.concatenate([[0.0], np.cumsum(p)])
        idx = np.arange(len(p))
        back = -(cum[idx + 1] - cum[np.maximum(idx - n, 0)])
        f = first(back >= COMPLIANCE_M)
        what = "" if f is None else f"{back[f]:.1f} m against the lane within {WINDOW_S:g} s"
        add(MetricName.DRIVING_DIRECTION_COMPLIANCE, f, what)
    if MetricName.TIME_TO_COLLISION_WITHIN_BOUND in failed and collisions is not None:
        ttc = time_to_collision(ctx, collisions)
        f = first(ttc <= LEAST_MIN_TTC_S)
        add(
            MetricName.TIME_TO_COLLISION_WITHIN_BOUND,
            f,
            "" if f is None else f"time to collision {ttc[f]:.1f} s",
        )
    if MetricName.SPEED_LIMIT_COMPLIANCE in failed:
        over = overspeed(ctx)
        f = first(over > 0)
        what = ""
        if f is not None:
            limit = lane_speed_limit(ctx, int(ctx.ego_lane[f]))
            what = f"{log.ego_speed[f]:.1f} m/s, limit {limit:.1f} m/s"
        add(MetricName.SPEED_LIMIT_COMPLIANCE, f, what)
    if MetricName.EGO_IS_COMFORTABLE in failed:
        signals = comfort_signals(ctx)
        ok = within_bounds({k: v[:, None] for k, v in signals.items()})  # per frame
        bad = {k: first(~v) for k, v in ok.items()}
        frames = [f for f in bad.values() if f is not None]
        f = min(frames) if frames else None
        names = [k for k, v in bad.items() if v == f and f is not None]
        what = "" if f is None else ", ".join(f"{k} {signals[k][f]:.2f}" for k in names) + " out of bounds"
        add(MetricName.EGO_IS_COMFORTABLE, f, what)
    if MetricName.EGO_IS_MAKING_PROGRESS in failed or MetricName.EGO_PROGRESS in failed:
        ratio, ego_m, expert_m = progress_ratio(ctx)
        what = f"{ego_m:.1f} m of the expert's {expert_m:.1f} m (ratio {ratio:.2f})"
        if MetricName.EGO_IS_MAKING_PROGRESS in failed:
            add(MetricName.EGO_IS_MAKING_PROGRESS, log.num_frames - 1, what + f" < {MAKING_PROGRESS_RATIO:g}")
        if MetricName.EGO_PROGRESS in failed:
            add(MetricName.EGO_PROGRESS, None, what)
    return {k: events[k] for k in sorted(events, key=lambda k: list(MetricName).index(k))}


def map_layers(m: MapData, bounds: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The map's drawable geometry, optionally only the lanes and areas whose bounding boxes
    meet ``bounds`` (4,) [xmin, ymin, xmax, ymax]: ``map.lane_ids`` (L,) str, ``map.kind`` (L,)
    int8 :class:`LaneKind`, ``map.offsets`` (L + 1,) into ``map.centerline`` / ``map.left`` /
    ``map.right`` (P, 2) [m], ``map.area_kind`` (A,) int8 :class:`AreaKind`,
    ``map.area_offsets`` (A + 1,) into ``map.area_points`` (Q, 2) [m]."""

    def keep(r: Ragged) -> np.ndarray:
        n = len(r)
        if bounds is None or n == 0:
            return np.ones(n, bool)
        lens = r.lengths
        ok = lens > 0
        starts = r.offsets[:-1][ok]
        lo, hi = np.full((n, 2), np.inf), np.full((n, 2), -np.inf)
        lo[ok] = np.minimum.reduceat(r.values, starts, axis=0)
        hi[ok] = np.maximum.reduceat(r.values, starts, axis=0)
        return np.all((hi >= bounds[:2]) & (lo <= bounds[2:]), axis=1)

    def take(r: Ragged, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        parts = [r[int(i)] for i in rows]
        return Ragged.from_list(parts, np.float64, width=2).offsets, (
            np.concatenate(parts).astype(np.float64) if parts else np.zeros((0, 2))
        )

    lanes = np.flatnonzero(keep(m.centerline))
    offsets, center = take(m.centerline, lanes)
    _, left = take(m.left_boundary, lanes)
    _, right = take(m.right_boundary, lanes)
    areas = np.flatnonzero(keep(m.area_polygons))
    area_offsets, area_points = take(m.area_polygons, areas)
    return {
        "map.lane_ids": np.asarray(m.lane_ids)[lanes].astype(str),
        "map.kind": np.asarray(m.kind, np.int8)[lanes],
        "map.offsets": offsets,
        "map.centerline": center,
        "map.left": left,
        "map.right": right,
        "map.area_kind": np.asarray(m.area_kind, np.int8)[areas],
        "map.area_offsets": area_offsets,
        "map.area_points": area_points,
    }


def _light_bars(m: MapData, lanes: np.ndarray) -> np.ndarray:
    """(M, 2, 2) for each controlled lane, its first :data:`LIGHT_BAR_M` [m] from the stop line."""
    out = np.zeros((len(lanes), 2, 2))
    for k, lane in enumerate(lanes.tolist()):
        cl = m.centerline[int(lane)]
        p0 = cl[0]
        d = cl[min(1, len(cl) - 1)] - p0
        d = d / max(float(np.linalg.norm(d)), 1e-6)
        out[k] = [p0, p0 + LIGHT_BAR_M * d]
    return out


def episode_arrays(
    scenario: Scenario, result: EpisodeResult, entry: dict[str, Any], meta: dict[str, Any]
) -> dict[str, np.ndarray]:
    """What :func:`save_episode` writes (see :class:`SavedEpisode`); ``entry``: the episode's
    :func:`score_result`, ``meta``: more JSON fields (planner, mode, dataset)."""
    from int2planner.scenario.lanegraph import route_polyline

    if result.plans is None or result.plan_dt is None or result.lights is None:
        raise ValueError("episode_arrays: the episode was run without record_plans")
    log = result.log
    f_count, steps = log.num_frames, result.steps
    t_max = max((len(p) for p in result.plans), default=0)
    plans = np.full((len(result.plans), t_max, 3), np.nan)
    for j, p in enumerate(result.plans):
        plans[j, : len(p)] = p
    xy = log.ego[:, :2]
    bounds = np.concatenate([xy.min(axis=0) - MAP_MARGIN_M, xy.max(axis=0) + MAP_MARGIN_M])
    m = scenario.map
    lights = scenario.traffic_lights.lane_index
    metrics = {str(k): float(entry[k]) for k in MetricName if k in entry}
    info = {
        "format": EPISODE_FORMAT,
        "version": EPISODE_VERSION,
        "scenario_id": scenario.scenario_id,
        "types": list(scenario.types),
        "map_id": m.map_id,
        **meta,
        "dt": float(log.dt),
        "t0_index": int(scenario.current_index),
        "steps": int(steps),
        "frames": int(f_count),
        "ego_id": str(scenario.agents.ids[scenario.ego_index]),
        "score": entry.get("score"),
        "metrics": metrics,
        "details": entry.get("details", {}),
        "events": failure_events(log, metrics),
        "map_bounds": [float(b) for b in bounds],
    }
    a = log.agents
    return {
        "meta": np.array(json.dumps(info, allow_nan=False, sort_keys=True)),
        "ego": np.asarray(log.ego, np.float64),
        "ego_size": np.array([log.ego_length, log.ego_width], np.float64),
        "expert": np.asarray(log.expert, np.float64),
        "plans": plans,
        "plan_len": np.array([len(p) for p in result.plans], np.int32),
        "plan_dt": np.array(result.plan_dt, np.float64),
        "agents.ids": np.asarray(a.ids).astype(str),
        "agents.types": np.asarray(a.types, np.int8),
        "agents.size": np.stack([a.length, a.width], axis=-1).astype(np.float64).reshape(-1, 2),
        "agents.states": np.asarray(a.states, np.float64),
        "agents.valid": np.asarray(a.valid, bool),
        "lights.lane_ids": np.asarray(m.lane_ids)[lights].astype(str),
        "lights.bars": _light_bars(m, lights),
        "lights.states": np.asarray(result.lights, np.int8),
        "route": np.asarray(route_polyline(m, log.route), np.float64).reshape(-1, 2),
        **map_layers(m, bounds),
    }


def save_episode(
    path: Path, scenario: Scenario, result: EpisodeResult, entry: dict[str, Any], **meta: Any
) -> Path:
    """Write the episode (run with ``record_plans``) to ``path`` (.npz) atomically; ``meta``:
    JSON fields to add (the planner, mode, dataset)."""
    from int2planner.store.dataset import _write_npz, atomic_write

    arrays = episode_arrays(scenario, result, entry, meta)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda f: _write_npz(f, arrays))
    return path


_REQUIRED = (
    "meta",
    "ego",
    "ego_size",
    "expert",
    "plans",
    "plan_len",
    "agents.ids",
    "agents.types",
    "agents.size",
    "agents.states",
    "agents.valid",
    "lights.lane_ids",
    "lights.bars",
    "lights.states",
    "route",
    "map.kind",
    "map.offsets",
    "map.centerline",
    "map.left",
    "map.right",
    "map.area_kind",
    "map.area_offsets",
    "map.area_points",
)


@dataclass(frozen=True)
class SavedEpisode:
    """An episode saved by ``simulate --save-episodes`` (:func:`load_episode`).

    F = ``steps`` + 1 frames at ``dt`` = 0.1 s (frame 0 is the scenario's t0, frame ``j + 1``
    the result of planner step ``j``); N other agents, M controlled lanes; states are box
    centres x, y [m], heading [rad], vx, vy [m/s] (:class:`AgentState`).

    - ``meta``: the JSON fields: format, version, scenario_id, types, map_id, dataset (folder),
      planner, mode, dt, t0_index (t0's step in the scenario), steps, frames, ego_id, score,
      metrics (the eight scores), details, events (:func:`failure_events`), map_bounds;
    - ``ego`` (F, 5), ``ego_size`` (2,) length, width [m]; ``expert`` (E, 5) the logged ego;
    - ``plans`` (steps, T, 3) x, y [m], heading [rad], NaN after ``plan_len`` (steps,) poses:
      the plan returned at frame ``j``, its pose ``i`` (i + 1) ``plan_dt[j]`` s later;
    - ``agents``: :class:`AgentTracks` (ids, types, length, width, states (N, F, 5), valid);
    - ``light_lane_ids`` (M,), ``light_bars`` (M, 2, 2) [m] the first metres of each controlled
      lane from its stop line, ``light_states`` (M, F) int8 :class:`TrafficLightState`;
    - ``route`` (R, 2) [m] the primary route's centreline;
    - ``map``: :func:`map_layers` arrays (without the ``map.`` prefix), the lanes and areas
      around the ego's path.
    """

    meta: dict[str, Any]
    ego: np.ndarray
    ego_size: np.ndarray
    expert: np.ndarray
    plans: np.ndarray
    plan_len: np.ndarray
    plan_dt: np.ndarray
    agents: AgentTracks
    light_lane_ids: np.ndarray
    light_bars: np.ndarray
    light_states: np.ndarray
    route: np.ndarray
    map: dict[str, np.ndarray]

    @property
    def scenario_id(self) -> str:
        return str(self.meta["scenario_id"])

    @property
    def dt(self) -> float:
        return float(self.meta["dt"])

    @property
    def num_frames(self) -> int:
        return int(self.ego.shape[0])

    @property
    def steps(self) -> int:
        return int(self.plans.shape[0])

    @property
    def events(self) -> dict[str, dict[str, Any]]:
        """Failed metric -> ``{"frame", "time_s", "value", "what"}`` (:func:`failure_events`)."""
        return dict(self.meta.get("events", {}))

    def plan(self, j: int) -> np.ndarray:
        """(T_j, 3) the plan returned at frame ``j`` (0 <= j < steps)."""
        return self.plans[j, : int(self.plan_len[j])]


def _episode_problem(d: dict[str, np.ndarray]) -> str | None:
    """What is wrong with the arrays of a saved episode (the first thing found), or None."""
    for k in _REQUIRED[1:]:
        if d[k].dtype.kind not in ("U" if k.endswith("ids") else "biuf"):
            return f"{k} of dtype {d[k].dtype}"
    ego, plans = d["ego"], d["plans"]
    if ego.ndim != 2 or ego.shape[0] < 1 or ego.shape[1] != len(AgentState):
        return f"ego of shape {ego.shape}"
    f = ego.shape[0]
    n = len(d["agents.ids"])
    m = len(d["lights.lane_ids"])
    lanes, areas = len(d["map.kind"]), len(d["map.area_kind"])
    shapes = {
        "ego_size": (2,),
        "plans": (f - 1, plans.shape[1] if plans.ndim == 3 else -1, 3),
        "plan_len": (f - 1,),
        "agents.types": (n,),
        "agents.size": (n, 2),
        "agents.states": (n, f, len(AgentState)),
        "agents.valid": (n, f),
        "lights.bars": (m, 2, 2),
        "lights.states": (m, f),
        "map.offsets": (lanes + 1,),
        "map.area_offsets": (areas + 1,),
    }
    for k, shape in shapes.items():
        if d[k].shape != shape:
            return f"{k} of shape {d[k].shape}, expected {shape} ({f} frames)"
    if np.any(d["plan_len"] < 0) or np.any(d["plan_len"] > plans.shape[1]):
        return "plan_len out of range"
    for offsets, values in (("map.offsets", "map.centerline"), ("map.area_offsets", "map.area_points")):
        o = d[offsets]
        if o[0] != 0 or np.any(np.diff(o) < 0) or d[values].shape != (o[-1], 2):
            return f"{offsets} do not fit {values}"
    for k in ("map.left", "map.right"):
        if d[k].shape != d["map.centerline"].shape:
            return f"{k} of shape {d[k].shape}"
    return None


def _line(e: BaseException) -> str:
    text = str(e).strip()
    return text.splitlines()[0] if text else type(e).__name__


def load_episode(path: Path) -> SavedEpisode:
    """Read a saved episode (no pickle); :class:`InputError` naming ``path`` if it is missing or
    is not one."""
    from int2planner.errors import InputError

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such episode file")
    bad_file = (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error)
    try:
        z = np.load(path, allow_pickle=False)
    except bad_file as e:
        raise InputError(f"{path}: not a saved episode (.npz): {_line(e)}") from None
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise InputError(f"{path}: not a saved episode: a single .npy array, not an .npz")
    try:
        with z:
            d = {k: z[k] for k in z.files}
    except bad_file as e:
        raise InputError(f"{path}: not a saved episode (.npz): {_line(e)}") from None
    missing = [k for k in _REQUIRED if k not in d]
    if missing:
        raise InputError(f"{path}: not a saved episode: no {missing[0]}")
    try:
        meta = json.loads(str(d["meta"]))
    except (json.JSONDecodeError, TypeError) as e:
        raise InputError(f"{path}: not a saved episode: meta is not JSON ({_line(e)})") from None
    if not isinstance(meta, dict) or meta.get("format") != EPISODE_FORMAT:
        raise InputError(
            f"{path}: not a saved episode (format {meta.get('format') if isinstance(meta, dict) else None})"
        )
    version = meta.get("version")
    if not isinstance(version, int) or version > EPISODE_VERSION:
        raise InputError(f"{path}: episode format version {meta['version']}, this reads <= {EPISODE_VERSION}")
    bad = _episode_problem(d)
    if bad is not None:
        raise InputError(f"{path}: not a saved episode: {bad}")
    plans, states = d["plans"], d["agents.states"]
    size = d["agents.size"].reshape(-1, 2)
    agents = AgentTracks(
        ids=d["agents.ids"],
        types=d["agents.types"],
        length=size[:, 0],
        width=size[:, 1],
        states=states,
        valid=d["agents.valid"],
    )
    return SavedEpisode(
        meta=meta,
        ego=d["ego"],
        ego_size=d["ego_size"],
        expert=d["expert"],
        plans=plans,
        plan_len=d["plan_len"],
        plan_dt=d.get("plan_dt", np.full(plans.shape[0], 0.1)),
        agents=agents,
        light_lane_ids=d["lights.lane_ids"],
        light_bars=d["lights.bars"],
        light_states=d["lights.states"],
        route=d["route"],
        map={k[len("map.") :]: v for k, v in d.items() if k.startswith("map.")},
    )


__all__ = [
    "SavedEpisode",
    "episode_arrays",
    "episode_file_name",
    "failure_events",
    "load_episode",
    "map_layers",
    "safe_name",
    "save_episode",
]
