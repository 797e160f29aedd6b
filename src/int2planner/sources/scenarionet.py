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

from pathlib import Path
from typing import Any

import numpy as np

from int2planner.errors import InputError
from int2planner.geometry import wrap_angle
from int2planner.scenario.containers import MapData
from int2planner.scenario.types import AgentState, AgentType, AreaKind, LaneKind
from int2planner.sources.common import (
    DEFAULT_SIZE_M,
    MAX_COORD_M,
    MAX_HEADING_RAD,
    MAX_SIZE_M,
    MAX_SPEED_MPS,
    MAX_STEP_S,
    MAX_STEPS,
    RawLog,
    as_numbers,
    check_agent_steps,
    check_timestamps,
    check_values,
    light_state_from_name,
)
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


MAX_FILE_BYTES = 1 << 30  # a ScenarioNet scenario is a few MB (nuPlan ones some tens)


def load(path: Path) -> dict[str, Any]:
    """The scenario dict of one pickle, through the restricted unpickler."""
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise InputError(f"{path}: {size} bytes, larger than any ScenarioNet scenario ({MAX_FILE_BYTES})")
        data = safe_load(path)
    except UnsafePickleError as e:
        raise InputError(
            f"{path}: refused to unpickle ({e}); only numpy arrays and containers are allowed"
        ) from None
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror or e})") from None
    except InputError:
        raise
    except Exception as e:  # a malformed pickle can make the unpickler raise nearly anything
        raise InputError(f"{path}: not a readable pickle ({type(e).__name__}: {e})") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: not a ScenarioNet scenario (a {type(data).__name__}, expected a dict)")
    return data


def _get(d: dict, key: str, path: Path, where: str = "") -> Any:
    if not isinstance(d, dict) or key not in d:
        raise InputError(f"{path}: not a ScenarioNet scenario (no {where}{key!r})")
    return d[key]


def _dict(value: Any, path: Path, where: str) -> dict:
    if not isinstance(value, dict):
        raise InputError(f"{path}: {where}: a {type(value).__name__}, expected a dict")
    return value


def _text(value: Any, path: Path, where: str) -> str:
    """An id or name: a string or an integer (numpy ones included), valid UTF-8 text."""
    if isinstance(value, bool) or not isinstance(value, str | int | np.str_ | np.integer):
        raise InputError(f"{path}: {where}: a {type(value).__name__}, expected a string or an integer")
    text = str(value)
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        raise InputError(f"{path}: {where}: {text!r} is not valid text") from None
    if not text:
        raise InputError(f"{path}: {where}: empty")
    return text


def _number(value: Any, path: Path, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise InputError(f"{path}: {where}: a {type(value).__name__}, expected a number")
    return float(value)


def _index(value: Any, path: Path, where: str) -> int:
    """A point index (Waymo-derived files write them as strings)."""
    try:
        if isinstance(value, bool) or not isinstance(value, str | int | np.integer):
            raise ValueError
        return int(value)
    except ValueError:
        raise InputError(f"{path}: {where}: {value!r}, expected an integer") from None


def _points(value: Any, path: Path, where: str) -> np.ndarray:
    """(p, 2) x, y of a polyline / polygon given as (p, 2) or (p, 3) coordinates."""
    arr = as_numbers(value, f"{path}: {where}")
    if arr.size == 0:
        return np.zeros((0, 2))
    pts = as_numbers(arr, f"{path}: {where}", (None, (2, 3)))[:, :2]
    check_values(pts, f"{path}: {where}", MAX_COORD_M, " m")
    return pts


def _agent_type(track: dict) -> AgentType:
    top = str(track.get("type", "")).upper()
    meta = track.get("metadata")
    original = str(meta.get("type", "")).lower() if isinstance(meta, dict) else ""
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
    center: np.ndarray, refs: Any, lines: dict[str, np.ndarray], sign: float, path: Path, where: str
) -> np.ndarray:
    """Half widths from Waymo-style boundary references (list of dicts with index ranges)."""
    w = np.full(len(center), np.nan)
    if not isinstance(refs, list | tuple):
        return w
    nrm = normals(center) * sign
    for k, ref in enumerate(refs):
        if not isinstance(ref, dict):
            continue
        line = lines.get(str(ref.get("boundary_feature_id", "")))
        if line is None or len(line) < 2:
            continue
        lo = max(0, _index(ref.get("lane_start_index", 0), path, f"{where}[{k}] lane_start_index"))
        hi = min(
            len(center) - 1,
            _index(ref.get("lane_end_index", len(center) - 1), path, f"{where}[{k}] lane_end_index"),
        )
        if hi < lo:
            continue
        q, dist = project_points(center[lo : hi + 1], line)
        side = ((q - center[lo : hi + 1]) * nrm[lo : hi + 1]).sum(1)
        ok = (side > 0.1) & (dist <= MAX_HALF_WIDTH_M)
        w[lo : hi + 1] = np.where(ok, side, w[lo : hi + 1])
    return w


def _speed_limit(f: dict, path: Path, where: str) -> float:
    if f.get("speed_limit_kmh") is not None:
        v = _number(f["speed_limit_kmh"], path, f"{where} speed_limit_kmh") / 3.6
    elif f.get("speed_limit_mph") is not None:
        v = _number(f["speed_limit_mph"], path, f"{where} speed_limit_mph") * 0.44704
    else:
        return float("nan")
    return v if np.isfinite(v) and 0 < v < 1e3 else float("nan")


def _read_map(features: dict, map_id: str, path: Path):
    lines: dict[str, np.ndarray] = {}
    lanes: list[LaneSpec] = []
    areas: list[AreaSpec] = []
    has_links = False
    for fid, f in features.items():
        where = f"map_features[{fid!r}]"
        f = _dict(f, path, where)
        ftype = f.get("type", "")
        if not isinstance(ftype, str):
            raise InputError(f"{path}: {where} type: a {type(ftype).__name__}, expected a string")
        if ftype.startswith(("ROAD_LINE", "ROAD_EDGE")) and f.get("polyline") is not None:
            line = _points(f["polyline"], path, f"{where} polyline")
            if len(line):
                lines[str(fid)] = dedupe(line)
    for fid, f in features.items():
        where = f"map_features[{fid!r}]"
        ftype = f.get("type", "")
        if ftype == "CROSSWALK" and f.get("polygon") is not None:
            areas.append(
                AreaSpec(
                    f"crosswalk_{fid}", AreaKind.CROSSWALK, _points(f["polygon"], path, f"{where} polygon")
                )
            )
            continue
        if ftype not in LANE_TYPES or f.get("polyline") is None:
            continue
        lane_id = _text(fid, path, f"{where} (its id)")
        center = dedupe(_points(f["polyline"], path, f"{where} polyline"))
        if len(center) < 2:
            continue
        polygon = None if f.get("polygon") is None else _points(f["polygon"], path, f"{where} polygon")
        if polygon is not None and len(polygon) >= 3:
            hl, hr = ray_distances(center, polygon)
        else:
            hl = _boundary_half_widths(
                center, f.get("left_boundaries"), lines, 1.0, path, f"{where} left_boundaries"
            )
            hr = _boundary_half_widths(
                center, f.get("right_boundaries"), lines, -1.0, path, f"{where} right_boundaries"
            )
        hl, hr = fill_half_width(hl, DEFAULT_HALF_WIDTH_M), fill_half_width(hr, DEFAULT_HALF_WIDTH_M)
        left, right = offset_boundaries(center, hl, hr)
        succ, pred = _ids(f.get("exit_lanes")), _ids(f.get("entry_lanes"))
        lnb, rnb = _ids(f.get("left_neighbor")), _ids(f.get("right_neighbor"))
        has_links |= bool(succ or pred or lnb or rnb)
        lanes.append(
            LaneSpec(
                lane_id=lane_id,
                center=center,
                left=left,
                right=right,
                kind=LANE_TYPES[ftype],
                speed_limit=_speed_limit(f, path, where),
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
        raise InputError(f"{path}: map_features: {e}") from None


def _timestamps(meta: dict, n: int, path: Path) -> np.ndarray:
    if meta.get("ts") is not None:
        ts = as_numbers(meta["ts"], f"{path}: metadata ts")
        if ts.ndim != 1 or len(ts) != n:
            raise InputError(
                f"{path}: metadata ts: shape {ts.shape}, expected ({n},) (one stamp per step of 'length')"
            )
    else:
        rate = _number(meta.get("sample_rate", 0.1), path, "metadata sample_rate")
        if not 0 < rate <= MAX_STEP_S:
            raise InputError(f"{path}: metadata sample_rate: {rate:g}, expected in (0, {MAX_STEP_S:g}] s")
        ts = rate * np.arange(n)
    return check_timestamps(ts, f"{path}: metadata ts")


def _track(tid: str, tr: Any, n: int, path: Path) -> tuple[AgentType, np.ndarray, np.ndarray, np.ndarray]:
    """(type, size (2,), states (n, S), valid (n,)) of one track, every field checked."""
    where = f"tracks[{tid!r}]"
    st = _dict(_get(_dict(tr, path, where), "state", path, f"{where} "), path, f"{where} state")

    def field(key: str, shape: tuple, default: np.ndarray | None = None) -> np.ndarray:
        if key not in st:
            if default is None:
                raise InputError(f"{path}: not a ScenarioNet scenario (no {where} state {key!r})")
            return default
        return as_numbers(st[key], f"{path}: {where} state {key}", shape)

    ok = field("valid", (n,), np.ones(n)) > 0.5
    pos = field("position", (n, (2, 3)))[:, :2]
    head = field("heading", (n,)) if np.ndim(st.get("heading")) == 1 else field("heading", (n, 1))[:, 0]
    vel = field("velocity", (n, 2), np.zeros((n, 2)))
    check_values(pos, f"{path}: {where} state position", MAX_COORD_M, " m", ok)
    check_values(head, f"{path}: {where} state heading", MAX_HEADING_RAD, " rad", ok)
    check_values(vel, f"{path}: {where} state velocity", MAX_SPEED_MPS, " m/s", ok)
    sizes = []
    for key in ("length", "width"):
        shape = (n,) if np.ndim(st.get(key, 0.0)) <= 1 else (n, 1)
        sizes.append(field(key, shape, np.zeros(n)).reshape(n))
    lw = np.stack(sizes, axis=1)
    t = _agent_type(tr)
    good = ok & (np.isfinite(lw) & (lw > 0) & (lw <= MAX_SIZE_M)).all(axis=1)
    size = np.median(lw[good], axis=0) if good.any() else np.array(DEFAULT_SIZE_M[t])
    if t.is_vehicle and size[1] > size[0]:
        size = size[::-1]
    s = np.zeros((n, len(AgentState)))
    s[:, AgentState.X : AgentState.Y + 1] = pos
    s[:, AgentState.HEADING] = wrap_angle(np.where(ok, head, 0.0))
    s[:, AgentState.VX : AgentState.VY + 1] = vel
    s[~ok] = 0.0
    return t, size, s, ok


def _lights(d: dict, map_data: MapData, n: int, path: Path) -> dict[int, np.ndarray]:
    per_lane: dict[int, np.ndarray] = {}
    states = d.get("dynamic_map_states")
    if states is None:
        return per_lane
    for key, obj in _dict(states, path, "dynamic_map_states").items():
        where = f"dynamic_map_states[{key!r}]"
        obj = _dict(obj, path, where)
        if str(obj.get("type", "TRAFFIC_LIGHT")) != "TRAFFIC_LIGHT":
            continue
        lane_ref = obj.get("lane")
        lane = None if lane_ref is None else map_data.lane_index.get(str(lane_ref))
        state = obj.get("state")
        names = _dict(state, path, f"{where} state").get("object_state") if state is not None else None
        if lane is None or names is None:
            continue
        if not isinstance(names, list | tuple | np.ndarray) or np.ndim(names) != 1:
            raise InputError(f"{path}: {where} state object_state: a {type(names).__name__}, expected a list")
        if len(names) != n:
            continue
        arr = np.array([int(light_state_from_name(str(x))) for x in names], np.int8)
        per_lane[lane] = np.maximum(per_lane.get(lane, arr), arr)
    return per_lane


def read_file(path: Path) -> RawLog:
    """One ScenarioNet scenario pickle as a :class:`RawLog`; every field used is checked, and a
    malformed one raises :class:`InputError` naming the file and the field."""
    d = load(path)
    meta = _dict(_get(d, "metadata", path), path, "metadata")
    tracks = _dict(_get(d, "tracks", path), path, "tracks")
    features = _dict(_get(d, "map_features", path), path, "map_features")
    sdc = _text(_get(meta, "sdc_id", path, "metadata "), path, "metadata sdc_id")
    coordinate = meta.get("coordinate", "right-handed")
    if not isinstance(coordinate, str) or coordinate not in SUPPORTED_COORDINATES:
        raise InputError(
            f"{path}: metadata coordinate {coordinate!r} is not supported ({sorted(SUPPORTED_COORDINATES)})"
        )
    track_ids = {_text(k, path, "tracks (a track id)"): k for k in tracks}
    if len(track_ids) != len(tracks):
        raise InputError(f"{path}: tracks: two track ids are the same text")
    if sdc not in track_ids:
        raise InputError(f"{path}: metadata sdc_id {sdc!r} is not a track")
    length = _get(d, "length", path)
    if isinstance(length, bool) or not isinstance(length, int | np.integer):
        raise InputError(f"{path}: length: a {type(length).__name__}, expected an integer")
    n = int(length)
    if not 2 <= n <= MAX_STEPS:
        raise InputError(f"{path}: length: {n}, expected 2 to {MAX_STEPS} steps")
    ts = _timestamps(meta, n, path)
    check_agent_steps(len(track_ids), n, str(path))
    ids, types, sizes, states, valid = [], [], [], [], []
    for tid, key in track_ids.items():
        t, size, s, ok = _track(tid, tracks[key], n, path)
        ids.append(tid)
        types.append(int(t))
        sizes.append(size)
        states.append(s)
        valid.append(ok)
    raw_id = d.get("id", meta.get("scenario_id", path.stem))
    scenario_id = _text(raw_id, path, "id")
    map_data, _ = _read_map(features, f"scenarionet_{scenario_id}", path)
    per_lane = _lights(d, map_data, n, path)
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
