"""Argoverse 2 adapter: motion-forecasting scenarios and sensor logs, read with the ``av2`` package.

Inputs (a unit of conversion is one folder):

- **motion forecasting**: a folder with ``scenario_<id>.parquet`` and ``log_map_archive_<id>.json``
  (110 steps at 10 Hz: 5 s observed + 6 s future). The ``AV`` track is the ego; it is logged at
  all 110 steps, so one full contract window (2 s history + 8 s future, ``T`` = 101) fits, cut
  from the first step (t0 = source step 20). Other tracks keep their logged steps; steps outside
  their track are invalid. Tracks carry no box sizes in this dataset, so sizes are the per-type
  defaults of :data:`int2planner.sources.common.DEFAULT_SIZE_M` (av2's own visualisation uses the
  same 4 x 2 m vehicle and 2 x 0.7 m cyclist).
- **sensor logs**: a folder with ``annotations.feather`` (3D cuboids in the *ego* frame, one set
  per lidar sweep at 10 Hz), ``city_SE3_egovehicle.feather`` (ego poses in the city frame) and
  ``map/log_map_archive_*.json``. Each cuboid is moved to the city frame with the ego pose at the
  same timestamp (centre ``R_ego t + t_ego``, heading the yaw of ``R_ego R_box``); the ego's track
  is the pose at each sweep. Velocities are central differences of the city positions. The sweeps
  are the 10 Hz steps (their spacing jitters by < 1 ms); as many full non-overlapping windows as
  fit are cut from one log (a 15.5 s log gives one).

The map: lane segments become lanes (``is_intersection`` -> CONNECTOR, bike lanes BIKE_LANE),
with left/right boundaries resampled to a common point count (one point per ~1 m) and the
centreline their midpoint; neighbours are kept only when they run in the same direction; speed
limits are unknown (NaN: AV2 maps have none); pedestrian crossings become CROSSWALK areas and
drivable areas DRIVABLE areas.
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
    MAX_STEPS,
    RawLog,
    as_numbers,
    check_agent_steps,
    check_timestamps,
    check_values,
    velocity_from_positions,
)
from int2planner.sources.mapbuild import AreaSpec, LaneSpec, build_map, lane_from_boundaries

SOURCE = "av2"
EGO_TRACK_ID = "AV"

NUMBER, INTEGER, TEXT, BOOL = "numbers", "integers", "text", "booleans"
_Q = ("qw", "qx", "qy", "qz")
# column -> the kind of values it must hold
FORECAST_SCHEMA: dict[str, str] = {
    "observed": BOOL,
    "track_id": TEXT,
    "object_type": TEXT,
    "object_category": INTEGER,
    "timestep": INTEGER,
    "position_x": NUMBER,
    "position_y": NUMBER,
    "heading": NUMBER,
    "velocity_x": NUMBER,
    "velocity_y": NUMBER,
    "scenario_id": TEXT,
    "start_timestamp": NUMBER,
    "end_timestamp": NUMBER,
    "num_timestamps": INTEGER,
    "focal_track_id": TEXT,
    "city": TEXT,
}
ANNOTATION_SCHEMA: dict[str, str] = {
    "timestamp_ns": INTEGER,
    "track_uuid": TEXT,
    "category": TEXT,
    "length_m": NUMBER,
    "width_m": NUMBER,
    **dict.fromkeys(_Q, NUMBER),
    "tx_m": NUMBER,
    "ty_m": NUMBER,
    "tz_m": NUMBER,
}
POSE_SCHEMA: dict[str, str] = {
    "timestamp_ns": INTEGER,
    **dict.fromkeys(_Q, NUMBER),
    "tx_m": NUMBER,
    "ty_m": NUMBER,
    "tz_m": NUMBER,
}
FORECAST_COLUMNS = tuple(FORECAST_SCHEMA)
ANNOTATION_COLUMNS = tuple(ANNOTATION_SCHEMA)
POSE_COLUMNS = tuple(POSE_SCHEMA)
TRACK_CATEGORIES = (0, 1, 2, 3)  # av2 TrackCategory: TRACK_FRAGMENT, UNSCORED, SCORED, FOCAL

# av2.datasets.motion_forecasting.data_schema.ObjectType values
FORECAST_TYPES: dict[str, AgentType] = {
    "vehicle": AgentType.CAR,
    "bus": AgentType.BUS,
    "pedestrian": AgentType.PEDESTRIAN,
    "cyclist": AgentType.CYCLIST,
    "motorcyclist": AgentType.CYCLIST,
    "riderless_bicycle": AgentType.STATIC,
    "static": AgentType.STATIC,
    "background": AgentType.STATIC,
    "construction": AgentType.STATIC,
    "unknown": AgentType.STATIC,
}

# av2.datasets.sensor.constants.AnnotationCategories values (unlisted ones: STATIC)
SENSOR_TYPES: dict[str, AgentType] = {
    "REGULAR_VEHICLE": AgentType.CAR,
    "LARGE_VEHICLE": AgentType.TRUCK,
    "BOX_TRUCK": AgentType.TRUCK,
    "TRUCK": AgentType.TRUCK,
    "TRUCK_CAB": AgentType.TRUCK,
    "VEHICULAR_TRAILER": AgentType.TRUCK,
    "BUS": AgentType.BUS,
    "SCHOOL_BUS": AgentType.BUS,
    "ARTICULATED_BUS": AgentType.BUS,
    "RAILED_VEHICLE": AgentType.BUS,
    "BICYCLIST": AgentType.CYCLIST,
    "MOTORCYCLIST": AgentType.CYCLIST,
    "WHEELED_RIDER": AgentType.CYCLIST,
    "WHEELED_DEVICE": AgentType.CYCLIST,
    "PEDESTRIAN": AgentType.PEDESTRIAN,
    "OFFICIAL_SIGNALER": AgentType.PEDESTRIAN,
    "STROLLER": AgentType.PEDESTRIAN,
    "WHEELCHAIR": AgentType.PEDESTRIAN,
    "DOG": AgentType.PEDESTRIAN,
    "ANIMAL": AgentType.PEDESTRIAN,
}


def _require_av2():
    try:
        import av2  # noqa: F401
    except ImportError:
        raise InputError(
            "converting Argoverse 2 needs the av2 package: pip install 'int2planner[real]'"
        ) from None


# ---------------------------------------------------------------------------------------------
# discovery


def find_units(src: Path) -> list[Path]:
    """AV2 inputs under ``src``: forecasting scenario and sensor log folders, or ``src`` itself
    when it is a file (which :func:`read_unit` resolves to its folder)."""
    if src.is_file():
        return [src]
    units = {p.parent for p in src.rglob("scenario_*.parquet")}
    units |= {p.parent for p in src.rglob("annotations.feather")}
    return sorted(units)


def read_unit(path: Path) -> RawLog:
    """Read one AV2 input: a forecasting scenario or sensor log folder, or a file of one (its
    ``scenario_*.parquet``, ``annotations.feather``, ``city_SE3_egovehicle.feather`` or map)."""
    _require_av2()
    if path.is_file():
        name = path.name
        if name.startswith("scenario_") and name.endswith(".parquet"):
            return read_forecasting(path.parent, path)
        if name in ("annotations.feather", "city_SE3_egovehicle.feather"):
            return read_sensor_log(path.parent)
        if name.startswith("log_map_archive_") and name.endswith(".json"):
            log = path.parent.parent if path.parent.name == "map" else path.parent
            if (log / "annotations.feather").exists():
                return read_sensor_log(log)
            if list(path.parent.glob("scenario_*.parquet")):
                return read_forecasting(path.parent)
        raise InputError(
            f"{path}: not an AV2 input (expected scenario_<id>.parquet, annotations.feather, "
            "city_SE3_egovehicle.feather or log_map_archive_<id>.json beside them)"
        )
    if list(path.glob("scenario_*.parquet")):
        return read_forecasting(path)
    if (path / "annotations.feather").exists():
        return read_sensor_log(path)
    raise InputError(f"{path}: neither an AV2 forecasting scenario nor a sensor log folder")


def _columns(table, path: Path, schema: dict[str, str]) -> dict[str, np.ndarray]:
    """The columns of ``schema`` as numpy arrays (numbers as float64), each checked for its kind
    of values and for empty (null) cells."""
    import pyarrow as pa
    import pyarrow.compute as pc

    _check_columns(path, table.column_names, tuple(schema))
    out: dict[str, np.ndarray] = {}
    for name, kind in schema.items():
        col = table.column(name)
        t = col.type
        if pa.types.is_dictionary(t):
            t = t.value_type
        ok = {
            NUMBER: pa.types.is_floating(t) or pa.types.is_integer(t),
            INTEGER: pa.types.is_integer(t),
            TEXT: pa.types.is_string(t) or pa.types.is_large_string(t),
            BOOL: pa.types.is_boolean(t),
        }[kind]
        if not ok:
            raise InputError(f"{path}: column {name}: {t} values, expected {kind}")
        if col.null_count:
            row = int(np.argmax(pc.is_null(col).to_numpy(zero_copy_only=False)))
            raise InputError(f"{path}: column {name}: empty (null) at row {row}")
        arr = col.to_numpy(zero_copy_only=False)
        out[name] = arr.astype(np.float64) if kind == NUMBER else arr.astype(str) if kind == TEXT else arr
    return out


def _check_quaternions(cols: dict[str, np.ndarray], where: str) -> np.ndarray:
    """(K, 4) w, x, y, z quaternions: finite and of norm in [0.5, 2] (rotations, not noise)."""
    q = np.stack([cols[c] for c in _Q], axis=1)
    check_values(q, f"{where} qw/qx/qy/qz", 2.0)
    norm = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero((norm < 0.5) | (norm > 2.0))
    if bad.size:
        raise InputError(
            f"{where} qw/qx/qy/qz: quaternion of norm {norm[bad[0]]:.6g} at row {int(bad[0])}, "
            "expected unit quaternions"
        )
    return q


# ---------------------------------------------------------------------------------------------
# map


def read_map(path: Path, map_id: str) -> MapData:
    """An AV2 vector map (``log_map_archive_*.json``) as :class:`MapData`."""
    from av2.map.lane_segment import LaneType
    from av2.map.map_api import ArgoverseStaticMap

    try:
        static = ArgoverseStaticMap.from_json(path)
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror or e})") from None
    except Exception as e:  # the av2 loader raises whatever a malformed field makes it raise
        raise InputError(f"{path}: unreadable AV2 map ({type(e).__name__}: {e})") from None
    lanes: list[LaneSpec] = []
    for seg in static.vector_lane_segments.values():
        where = f"{path}: lane_segments[{seg.id!r}]"
        for name in ("successors", "predecessors"):
            if not isinstance(getattr(seg, name), list):
                raise InputError(f"{where} {name}: a {type(getattr(seg, name)).__name__}, expected a list")
        center, left, right = lane_from_boundaries(
            _polyline(seg.left_lane_boundary, f"{where} left_lane_boundary"),
            _polyline(seg.right_lane_boundary, f"{where} right_lane_boundary"),
        )
        if seg.is_intersection:
            kind = LaneKind.CONNECTOR
        elif seg.lane_type == LaneType.BIKE:
            kind = LaneKind.BIKE_LANE
        else:
            kind = LaneKind.LANE
        lanes.append(
            LaneSpec(
                lane_id=str(seg.id),
                center=center,
                left=left,
                right=right,
                kind=kind,
                successors=[str(s) for s in seg.successors],
                predecessors=[str(p) for p in seg.predecessors],
                left_neighbor=None if seg.left_neighbor_id is None else str(seg.left_neighbor_id),
                right_neighbor=None if seg.right_neighbor_id is None else str(seg.right_neighbor_id),
            )
        )
    areas = []
    for pc in static.vector_pedestrian_crossings.values():
        where = f"{path}: pedestrian_crossings[{pc.id!r}]"
        e1, e2 = _polyline(pc.edge1, f"{where} edge1", 2), _polyline(pc.edge2, f"{where} edge2", 2)
        areas.append(
            AreaSpec(f"crosswalk_{pc.id}", AreaKind.CROSSWALK, np.array([e1[0], e1[1], e2[1], e2[0]]))
        )
    for da in static.vector_drivable_areas.values():
        pts = _points(da.area_boundary, f"{path}: drivable_areas[{da.id!r}] area_boundary")
        areas.append(AreaSpec(f"drivable_{da.id}", AreaKind.DRIVABLE, pts))
    try:
        return build_map(map_id, lanes, areas)
    except ValueError as e:
        raise InputError(f"{path}: {e}") from None


def _points(waypoints: Any, where: str, count: int | None = None) -> np.ndarray:
    """(p, 2) x, y of av2 ``Point`` objects, finite and within :data:`MAX_COORD_M`."""
    if not isinstance(waypoints, list) or len(waypoints) < 2 or (count and len(waypoints) != count):
        got = len(waypoints) if isinstance(waypoints, list) else type(waypoints).__name__
        raise InputError(f"{where}: {got} point(s), expected {count or 'at least 2'}")
    pts = as_numbers([[w.x, w.y] for w in waypoints], where, (None, 2))
    check_values(pts, where, MAX_COORD_M, " m")
    return pts


def _polyline(line: Any, where: str, count: int | None = None) -> np.ndarray:
    return _points(getattr(line, "waypoints", None), where, count)


def _one_map(folder: Path) -> Path:
    maps = sorted(folder.glob("log_map_archive_*.json"))
    if len(maps) != 1:
        raise InputError(f"{folder}: expected one log_map_archive_*.json, found {len(maps)}")
    return maps[0]


# ---------------------------------------------------------------------------------------------
# motion forecasting


def _check_columns(path: Path, present: list[str], required: tuple[str, ...]) -> None:
    missing = [c for c in required if c not in present]
    if missing:
        raise InputError(f"{path}: missing column(s) {', '.join(missing)}")


def read_forecasting(folder: Path, parquet: Path | None = None) -> RawLog:
    """A motion-forecasting scenario: ``parquet`` (default: the folder's one ``scenario_*.parquet``)
    and the folder's map. Every column is checked before the av2 loader sees the file."""
    import pyarrow.parquet as pq
    from av2.datasets.motion_forecasting.scenario_serialization import load_argoverse_scenario_parquet

    if parquet is None:
        parquets = sorted(folder.glob("scenario_*.parquet"))
        if len(parquets) != 1:
            raise InputError(f"{folder}: expected one scenario_*.parquet, found {len(parquets)}")
        parquet = parquets[0]
    path = parquet
    try:
        table = pq.read_table(path)
    except Exception as e:  # pyarrow raises its own ArrowInvalid / OSError subclasses
        raise InputError(f"{path}: not a readable parquet file ({e})") from None
    cols = _columns(table, path, FORECAST_SCHEMA)
    if not len(cols["track_id"]):
        raise InputError(f"{path}: no rows (a scenario needs at least the {EGO_TRACK_ID!r} track)")
    n = int(cols["num_timestamps"][0])
    if not 2 <= n <= MAX_STEPS:
        raise InputError(f"{path}: column num_timestamps: {n}, expected 2 to {MAX_STEPS}")
    start, end = float(cols["start_timestamp"][0]), float(cols["end_timestamp"][0])
    check_values(np.array([start, end]), f"{path}: column start_timestamp/end_timestamp", 1e20, " ns")
    if end <= start:
        raise InputError(
            f"{path}: column end_timestamp {end:.0f} is not after start_timestamp {start:.0f} "
            "(timestamps not strictly increasing)"
        )
    check_timestamps(np.linspace(0.0, (end - start) * 1e-9, n), f"{path}: start_timestamp..end_timestamp")
    for name, limit, unit in (
        ("position_x", MAX_COORD_M, " m"),
        ("position_y", MAX_COORD_M, " m"),
        ("heading", MAX_HEADING_RAD, " rad"),
        ("velocity_x", MAX_SPEED_MPS, " m/s"),
        ("velocity_y", MAX_SPEED_MPS, " m/s"),
    ):
        check_values(cols[name], f"{path}: column {name}", limit, unit)
    steps = cols["timestep"]
    out = np.flatnonzero((steps < 0) | (steps >= n))
    if out.size:
        raise InputError(
            f"{path}: column timestep: {int(steps[out[0]])} at row {int(out[0])}, outside [0, {n})"
        )
    unknown = sorted(set(cols["object_type"].tolist()) - set(FORECAST_TYPES))
    if unknown:
        raise InputError(f"{path}: column object_type: unknown value {unknown[0]!r}")
    bad_cat = np.flatnonzero(~np.isin(cols["object_category"], TRACK_CATEGORIES))
    if bad_cat.size:
        k = int(bad_cat[0])
        raise InputError(
            f"{path}: column object_category: {int(cols['object_category'][k])} at row {k}, expected 0..3"
        )
    track_ids, track_of_row = np.unique(cols["track_id"], return_inverse=True)
    check_agent_steps(len(track_ids), n, str(path))
    cells = track_of_row.astype(np.int64) * n + steps.astype(np.int64)
    if len(np.unique(cells)) != len(cells):
        raise InputError(f"{path}: columns track_id/timestep: a track has two rows for one timestep")
    try:
        sc = load_argoverse_scenario_parquet(path)
    except Exception as e:  # what is left for the av2 loader to refuse
        raise InputError(f"{path}: unreadable AV2 scenario ({type(e).__name__}: {e})") from None
    ids, types, states, valid = [], [], [], []
    for track in sc.tracks:
        st = np.zeros((n, len(AgentState)))
        ok = np.zeros(n, bool)
        for o in track.object_states:
            k = int(o.timestep)
            st[k] = (o.position[0], o.position[1], o.heading, o.velocity[0], o.velocity[1])
            ok[k] = True
        ids.append(str(track.track_id))
        types.append(FORECAST_TYPES.get(str(track.object_type.value), AgentType.STATIC))
        states.append(st)
        valid.append(ok)
    if EGO_TRACK_ID not in ids:
        raise InputError(f"{path}: no {EGO_TRACK_ID!r} track (the ego)")
    sizes = np.array([DEFAULT_SIZE_M[AgentType(t)] for t in types], np.float32)
    states_arr = np.stack(states)
    states_arr[..., AgentState.HEADING] = wrap_angle(states_arr[..., AgentState.HEADING])
    scenario_id = str(sc.scenario_id)
    if not scenario_id:
        raise InputError(f"{path}: column scenario_id: empty")
    t_s = (np.linspace(start, end, n) - start) * 1e-9
    return RawLog(
        log_id=scenario_id,
        source=SOURCE,
        map=read_map(_one_map(folder), map_id=f"av2_{scenario_id}"),
        timestamps_s=t_s,
        agent_ids=np.array(ids, dtype=str),
        agent_types=np.array([int(t) for t in types], np.int8),
        length=sizes[:, 0],
        width=sizes[:, 1],
        states=states_arr,
        valid=np.stack(valid),
        ego_index=ids.index(EGO_TRACK_ID),
    )


# ---------------------------------------------------------------------------------------------
# sensor logs


def _read_feather(path: Path, schema: dict[str, str]) -> dict[str, np.ndarray]:
    import pyarrow.feather as feather

    try:
        table = feather.read_table(path)
    except Exception as e:  # pyarrow's ArrowInvalid / OSError subclasses, whatever a bad file gives
        raise InputError(f"{path}: not a readable feather file ({e})") from None
    return _columns(table, path, schema)


def _yaw(rot: np.ndarray) -> np.ndarray:
    """Heading of the x-axis of rotation matrices (..., 3, 3)."""
    return np.arctan2(rot[..., 1, 0], rot[..., 0, 0])


def read_sensor_log(folder: Path) -> RawLog:
    from av2.geometry.geometry import quat_to_mat

    ann_path = folder / "annotations.feather"
    col = _read_feather(ann_path, ANNOTATION_SCHEMA)
    pose_path = folder / "city_SE3_egovehicle.feather"
    if not pose_path.exists():
        raise InputError(f"{folder}: no city_SE3_egovehicle.feather (ego poses)")
    poses = _read_feather(pose_path, POSE_SCHEMA)
    q_box = _check_quaternions(col, f"{ann_path}: column")
    q_pose = _check_quaternions(poses, f"{pose_path}: column")
    for name in ("tx_m", "ty_m", "tz_m"):
        check_values(col[name], f"{ann_path}: column {name}", MAX_COORD_M, " m")
        check_values(poses[name], f"{pose_path}: column {name}", MAX_COORD_M, " m")
    for name in ("length_m", "width_m"):
        check_values(col[name], f"{ann_path}: column {name}", MAX_SIZE_M, " m")
    steps_ns = np.unique(col["timestamp_ns"]).astype(np.int64)
    if steps_ns.size == 0:
        raise InputError(f"{ann_path}: no annotations")
    t_s = check_timestamps((steps_ns - steps_ns[0]) * 1e-9, f"{ann_path}: column timestamp_ns")
    pose_t = poses["timestamp_ns"].astype(np.int64)
    if not len(pose_t):
        raise InputError(f"{pose_path}: no ego poses")
    order = np.argsort(pose_t)
    pose_t = pose_t[order]
    at_c = np.clip(np.searchsorted(pose_t, steps_ns), 0, len(pose_t) - 1)
    missing = pose_t[at_c] != steps_ns
    if missing.any():
        raise InputError(
            f"{pose_path}: no ego pose at annotation timestamp {int(steps_ns[np.argmax(missing)])}"
        )
    sel = order[at_c]
    r_ego = quat_to_mat(q_pose[sel])  # (n, 3, 3)
    t_ego = np.stack([poses[c][sel] for c in ("tx_m", "ty_m")], axis=1)  # (n, 2)
    n = len(steps_ns)

    uuids, inverse = np.unique(col["track_uuid"], return_inverse=True)
    step = np.searchsorted(steps_ns, col["timestamp_ns"])
    n_obj = len(uuids)
    check_agent_steps(n_obj + 1, n, str(ann_path))
    xy = np.zeros((n_obj + 1, n, 2))
    heading = np.zeros((n_obj + 1, n))
    valid = np.zeros((n_obj + 1, n), bool)
    r_box = quat_to_mat(q_box)  # (K, 3, 3)
    r_city = r_ego[step] @ r_box
    t_box = np.stack([col["tx_m"], col["ty_m"], col["tz_m"]], axis=1)  # (K, 3) in the ego frame
    xy[inverse, step] = np.einsum("kij,kj->ki", r_ego[step][:, :2, :], t_box) + t_ego[step]
    heading[inverse, step] = _yaw(r_city)
    valid[inverse, step] = True
    # the ego is the last row
    xy[n_obj] = t_ego
    heading[n_obj] = _yaw(r_ego)
    valid[n_obj] = True
    vel = velocity_from_positions(xy, valid, t_s)
    states = np.concatenate([xy, heading[..., None], vel], axis=-1)
    states[~valid] = 0.0
    states[..., AgentState.HEADING] = wrap_angle(states[..., AgentState.HEADING])

    length = np.zeros(n_obj + 1, np.float32)
    width = np.zeros(n_obj + 1, np.float32)
    types = np.zeros(n_obj + 1, np.int8)
    first = np.unique(inverse, return_index=True)[1]
    for i, k in enumerate(first):
        types[i] = SENSOR_TYPES.get(str(col["category"][k]), AgentType.STATIC)
    np.maximum.at(length, inverse, col["length_m"].astype(np.float32))
    np.maximum.at(width, inverse, col["width_m"].astype(np.float32))
    types[n_obj] = AgentType.CAR
    length[n_obj], width[n_obj] = DEFAULT_SIZE_M[AgentType.CAR]
    length = np.maximum(length, 0.1)
    width = np.maximum(width, 0.1)

    map_dir = folder / "map"
    log_id = folder.name
    return RawLog(
        log_id=log_id,
        source=SOURCE,
        map=read_map(_one_map(map_dir if map_dir.is_dir() else folder), map_id=f"av2_{log_id}"),
        timestamps_s=t_s,
        agent_ids=np.array([*uuids.tolist(), "ego"], dtype=str),
        agent_types=types,
        length=length,
        width=width,
        states=states,
        valid=valid,
        ego_index=n_obj,
    )
