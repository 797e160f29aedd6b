"""ScenarioNet adapter: MetaDrive/ScenarioNet unified scenario pickles (``sd_*.pkl``).

Files are loaded with :class:`~int2planner.sources.safe_pickle.SafeUnpickler` only (numpy arrays
in builtin containers; a file naming any other global is refused before anything runs). The
index files of a ScenarioNet folder (``dataset_summary.pkl``, ``dataset_mapping.pkl``) are not
scenarios and are passed over.

Conversion:

- ``metadata['sdc_id']`` names the ego's track; time stamps are ``metadata['ts']`` (resampled to
  10 Hz when the source rate differs, e.g. nuPlan's 20 Hz). Track types: VEHICLE -> CAR, or BUS /
  TRUCK when the original category (``metadata['type']``, e.g. nuScenes ``vehicle.bus.rigid``,
  ``vehicle.truck``, ``vehicle.trailer``) says so; PEDESTRIAN, CYCLIST; everything else
  (barriers, cones, ...) STATIC. Box sizes are the median over valid steps; for vehicles a width
  larger than the length is taken as swapped (ScenarioNet's nuScenes converter writes the ego as
  1.73 m long and 4.08 m wide) and swapped back.
- **Windows**: as many full 2 s + 8 s windows as the ego's track holds (a 20 s nuScenes scene
  gives one, cut from its start).
- **Map**: ``LANE_*`` features become lanes (``LANE_BIKE_LANE`` -> BIKE_LANE), ``CROSSWALK``
  polygons CROSSWALK areas. Boundaries come from the lane's ``polygon`` (the half width at each
  centre point is where the point's left/right normal leaves the polygon), else from
  ``left_boundaries``/``right_boundaries`` references to road lines (Waymo-derived files), else
  1.75 m. Speed limits from ``speed_limit_kmh`` / ``speed_limit_mph`` (NaN when absent). Links come
  from ``entry_lanes``/``exit_lanes``/``left_neighbor``/``right_neighbor`` when the file has any;
  nuScenes-derived files have none, and then connectivity is inferred geometrically
  (:func:`int2planner.sources.mapbuild.infer_connectivity`).
- **Traffic lights**: ``dynamic_map_states`` entries of type TRAFFIC_LIGHT, their ``lane`` and
  per-step ``object_state`` names (``LANE_STATE_*``) mapped like Waymo's.
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import numpy as np

from int2planner.errors import InputError
from int2planner.geometry import wrap_angle
from int2planner.scenario.types import AgentState, AgentType, AreaKind, LaneKind
from int2planner.sources.common import DEFAULT_SIZE_M, RawLog, light_state_from_name
from int2planner.sources.mapbuild import (
    DEFAULT_HALF_WIDTH_M,
    MAX_HALF_WIDTH_M,
    AreaSpec,
    LaneSpec,
    build_map,
    dedupe,
    fill_half_width,
    infer_connectivity,
    normals,
    offset_boundaries,
    project_points,
    ray_distances,
)
from int2planner.sources.safe_pickle import UnsafePickleError, safe_load

SOURCE = "scenarionet"
INDEX_FILES = {"dataset_summary.pkl", "dataset_mapping.pkl"}
LANE_TYPES = {
    "LANE_SURFACE_STREET": LaneKind.LANE,
    "LANE_FREEWAY": LaneKind.LANE,
    "LANE_UNKNOWN": LaneKind.LANE,
    "LANE_BIKE_LANE": LaneKind.BIKE_LANE,
}
SUPPORTED_COORDINATES = {"right-handed", "waymo"}


def find_units(src: Path) -> list[Path]:
    """Scenario pickles: ``src`` itself, or every ``*.pkl`` under it but ScenarioNet's index files."""
    if src.is_file():
        return [src]
    return sorted(p for p in src.rglob("*.pkl") if p.is_file() and p.name not in INDEX_FILES)


def load(path: Path) -> dict[str, Any]:
    """The scenario dict of one pickle, through the restricted unpickler."""
    try:
        data = safe_load(path)
    except UnsafePickleError as e:
        raise InputError(
            f"{path}: refused to unpickle ({e}); only numpy arrays and containers are allowed"
        ) from None
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, IndexError) as e:
        raise InputError(f"{path}: not a readable pickle ({type(e).__name__}: {e})") from None
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror or e})") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: not a ScenarioNet scenario (a {type(data).__name__}, expected a dict)")
    return data


def _get(d: dict, key: str, path: Path, where: str = "") -> Any:
    if not isinstance(d, dict) or key not in d:
        raise InputError(f"{path}: not a ScenarioNet scenario (no {where}{key!r})")
    return d[key]


def _agent_type(track: dict) -> AgentType:
    top = str(track.get("type", "")).upper()
    original = str(track.get("metadata", {}).get("type", "")).lower()
    if top == "VEHICLE":
        if "bus" in original:
            return AgentType.BUS
        if any(k in original for k in ("truck", "trailer", "construction")):
            return AgentType.TRUCK
        return AgentType.CAR
    if top == "PEDESTRIAN":
        return AgentType.PEDESTRIAN
    if top == "CYCLIST":
        return AgentType.CYCLIST
    return AgentType.STATIC


def _ids(value: Any) -> list[str]:
    """Lane references: a list of ids, or of dicts with ``feature_id`` / ``id``."""
    if value is None:
        return []
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, list | tuple):
        value = [value]
    out = []
    for v in value:
        if isinstance(v, dict):
            v = v.get("feature_id", v.get("id"))
        if v is not None:
            out.append(str(v))
    return out


def _boundary_half_widths(
    center: np.ndarray, refs: Any, lines: dict[str, np.ndarray], sign: float
) -> np.ndarray:
    """Half widths from Waymo-style boundary references (list of dicts with index ranges)."""
    w = np.full(len(center), np.nan)
    if not isinstance(refs, list | tuple):
        return w
    nrm = normals(center) * sign
    for ref in refs:
        if not isinstance(ref, dict):
            continue
        line = lines.get(str(ref.get("boundary_feature_id", "")))
        if line is None or len(line) < 2:
            continue
        lo = max(0, int(ref.get("lane_start_index", 0)))
        hi = min(len(center) - 1, int(ref.get("lane_end_index", len(center) - 1)))
        if hi < lo:
            continue
        q, dist = project_points(center[lo : hi + 1], line)
        side = ((q - center[lo : hi + 1]) * nrm[lo : hi + 1]).sum(1)
        ok = (side > 0.1) & (dist <= MAX_HALF_WIDTH_M)
        w[lo : hi + 1] = np.where(ok, side, w[lo : hi + 1])
    return w


def _speed_limit(f: dict) -> float:
    if f.get("speed_limit_kmh") is not None:
        v = float(f["speed_limit_kmh"]) / 3.6
    elif f.get("speed_limit_mph") is not None:
        v = float(f["speed_limit_mph"]) * 0.44704
    else:
        return float("nan")
    return v if np.isfinite(v) and v > 0 else float("nan")


def _read_map(features: dict, map_id: str, path: Path):
    lines = {
        str(k): dedupe(np.asarray(f["polyline"], np.float64)[:, :2])
        for k, f in features.items()
        if isinstance(f, dict)
        and str(f.get("type", "")).startswith(("ROAD_LINE", "ROAD_EDGE"))
        and f.get("polyline") is not None
        and len(f["polyline"])
    }
    lanes: list[LaneSpec] = []
    areas: list[AreaSpec] = []
    has_links = False
    for fid, f in features.items():
        if not isinstance(f, dict):
            continue
        ftype = str(f.get("type", ""))
        if ftype == "CROSSWALK" and f.get("polygon") is not None:
            areas.append(
                AreaSpec(f"crosswalk_{fid}", AreaKind.CROSSWALK, np.asarray(f["polygon"], np.float64)[:, :2])
            )
            continue
        if ftype not in LANE_TYPES or f.get("polyline") is None:
            continue
        center = dedupe(np.asarray(f["polyline"], np.float64).reshape(len(f["polyline"]), -1)[:, :2])
        if len(center) < 2:
            continue
        if f.get("polygon") is not None and len(f["polygon"]) >= 3:
            hl, hr = ray_distances(center, np.asarray(f["polygon"], np.float64)[:, :2])
        else:
            hl = _boundary_half_widths(center, f.get("left_boundaries"), lines, 1.0)
            hr = _boundary_half_widths(center, f.get("right_boundaries"), lines, -1.0)
        hl, hr = fill_half_width(hl, DEFAULT_HALF_WIDTH_M), fill_half_width(hr, DEFAULT_HALF_WIDTH_M)
        left, right = offset_boundaries(center, hl, hr)
        succ, pred = _ids(f.get("exit_lanes")), _ids(f.get("entry_lanes"))
        lnb, rnb = _ids(f.get("left_neighbor")), _ids(f.get("right_neighbor"))
        has_links |= bool(succ or pred or lnb or rnb)
        lanes.append(
            LaneSpec(
                lane_id=str(fid),
                center=center,
                left=left,
                right=right,
                kind=LANE_TYPES[ftype],
                speed_limit=_speed_limit(f),
                successors=succ,
                predecessors=pred,
                left_neighbor=lnb[0] if lnb else None,
                right_neighbor=rnb[0] if rnb else None,
            )
        )
    if not has_links:
        infer_connectivity(lanes)
    try:
        return build_map(map_id, lanes, areas), not has_links
    except ValueError as e:
        raise InputError(f"{path}: {e}") from None


def read_file(path: Path) -> RawLog:
    """One ScenarioNet scenario pickle as a :class:`RawLog`."""
    d = load(path)
    meta = _get(d, "metadata", path)
    tracks = _get(d, "tracks", path)
    features = _get(d, "map_features", path)
    sdc = str(_get(meta, "sdc_id", path, "metadata "))
    coordinate = str(meta.get("coordinate", "right-handed"))
    if coordinate not in SUPPORTED_COORDINATES:
        raise InputError(
            f"{path}: coordinate system {coordinate!r} is not supported ({sorted(SUPPORTED_COORDINATES)})"
        )
    if sdc not in tracks:
        raise InputError(f"{path}: metadata sdc_id {sdc!r} is not a track")
    n = int(_get(d, "length", path))
    if "ts" in meta and meta["ts"] is not None:
        ts = np.asarray(meta["ts"], np.float64).reshape(-1)
    else:
        ts = float(meta.get("sample_rate", 0.1)) * np.arange(n)
    if len(ts) != n or n < 2 or np.any(np.diff(ts) <= 0):
        raise InputError(f"{path}: metadata ts has {len(ts)} increasing stamps, expected {n}")
    ids, types, sizes, states, valid = [], [], [], [], []
    for tid, tr in tracks.items():
        st = _get(tr, "state", path, f"tracks[{tid!r}] ")
        try:
            pos = np.asarray(st["position"], np.float64).reshape(n, -1)[:, :2]
            head = np.asarray(st["heading"], np.float64).reshape(n)
            vel = np.asarray(st.get("velocity", np.zeros((n, 2))), np.float64).reshape(n, 2)
            ok = np.asarray(st.get("valid", np.ones(n)), np.float64).reshape(n) > 0.5
            lw = np.stack(
                [np.asarray(st.get(k, np.zeros(n)), np.float64).reshape(n) for k in ("length", "width")],
                axis=1,
            )
        except (KeyError, ValueError, TypeError) as e:
            raise InputError(
                f"{path}: track {tid!r} has malformed states ({type(e).__name__}: {e})"
            ) from None
        t = _agent_type(tr)
        good = ok & (lw > 0).all(axis=1)
        size = np.median(lw[good], axis=0) if good.any() else np.array(DEFAULT_SIZE_M[t])
        if t.is_vehicle and size[1] > size[0]:
            size = size[::-1]
        s = np.zeros((n, len(AgentState)))
        s[:, AgentState.X : AgentState.Y + 1] = pos
        s[:, AgentState.HEADING] = wrap_angle(head)
        s[:, AgentState.VX : AgentState.VY + 1] = vel
        s[~ok] = 0.0
        ids.append(str(tid))
        types.append(int(t))
        sizes.append(size)
        states.append(s)
        valid.append(ok)
    scenario_id = str(d.get("id", meta.get("scenario_id", path.stem)))
    map_data, _ = _read_map(features, f"scenarionet_{scenario_id}", path)
    per_lane: dict[int, np.ndarray] = {}
    for obj in (d.get("dynamic_map_states") or {}).values():
        if not isinstance(obj, dict) or str(obj.get("type", "TRAFFIC_LIGHT")) != "TRAFFIC_LIGHT":
            continue
        lane = map_data.lane_index.get(str(obj.get("lane", "")))
        names = (obj.get("state") or {}).get("object_state")
        if lane is None or names is None or len(names) != n:
            continue
        arr = np.array([int(light_state_from_name(str(x))) for x in names], np.int8)
        per_lane[lane] = np.maximum(per_lane.get(lane, arr), arr)
    lanes_tl = sorted(per_lane)
    sizes_arr = np.array(sizes, np.float32).reshape(-1, 2)
    return RawLog(
        log_id=scenario_id,
        source=SOURCE,
        map=map_data,
        timestamps_s=ts - ts[0],
        agent_ids=np.array(ids, dtype=str),
        agent_types=np.array(types, np.int8),
        length=sizes_arr[:, 0],
        width=sizes_arr[:, 1],
        states=np.stack(states),
        valid=np.stack(valid),
        ego_index=ids.index(sdc),
        tl_lane_index=np.array(lanes_tl, np.int32),
        tl_states=np.stack([per_lane[i] for i in lanes_tl]) if lanes_tl else np.zeros((0, n), np.int8),
    )
