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

import numpy as np

from int2planner.errors import InputError
from int2planner.geometry import wrap_angle
from int2planner.scenario.containers import MapData
from int2planner.scenario.types import AgentState, AgentType, AreaKind, LaneKind
from int2planner.sources.common import DEFAULT_SIZE_M, RawLog, velocity_from_positions
from int2planner.sources.mapbuild import AreaSpec, LaneSpec, build_map, lane_from_boundaries

SOURCE = "av2"
EGO_TRACK_ID = "AV"

FORECAST_COLUMNS = (
    "observed",
    "track_id",
    "object_type",
    "object_category",
    "timestep",
    "position_x",
    "position_y",
    "heading",
    "velocity_x",
    "velocity_y",
    "scenario_id",
    "start_timestamp",
    "end_timestamp",
    "num_timestamps",
    "focal_track_id",
    "city",
)
ANNOTATION_COLUMNS = (
    "timestamp_ns",
    "track_uuid",
    "category",
    "length_m",
    "width_m",
    "qw",
    "qx",
    "qy",
    "qz",
    "tx_m",
    "ty_m",
    "tz_m",
)
POSE_COLUMNS = ("timestamp_ns", "qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m")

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
    """AV2 folders under ``src`` (a folder, or a file inside one): forecasting scenarios and sensor logs."""
    if src.is_file():
        return [src.parent.parent if src.parent.name == "map" else src.parent]
    units = {p.parent for p in src.rglob("scenario_*.parquet")}
    units |= {p.parent for p in src.rglob("annotations.feather")}
    return sorted(units)


def read_unit(folder: Path) -> RawLog:
    """Read one AV2 folder (forecasting scenario or sensor log)."""
    _require_av2()
    if list(folder.glob("scenario_*.parquet")):
        return read_forecasting(folder)
    if (folder / "annotations.feather").exists():
        return read_sensor_log(folder)
    raise InputError(f"{folder}: neither an AV2 forecasting scenario nor a sensor log folder")


# ---------------------------------------------------------------------------------------------
# map


def read_map(path: Path, map_id: str) -> MapData:
    """An AV2 vector map (``log_map_archive_*.json``) as :class:`MapData`."""
    from av2.map.lane_segment import LaneType
    from av2.map.map_api import ArgoverseStaticMap

    try:
        static = ArgoverseStaticMap.from_json(path)
    except (KeyError, ValueError, TypeError, OSError) as e:
        raise InputError(f"{path}: unreadable AV2 map ({type(e).__name__}: {e})") from None
    lanes: list[LaneSpec] = []
    for seg in static.vector_lane_segments.values():
        center, left, right = lane_from_boundaries(
            seg.left_lane_boundary.xyz[:, :2], seg.right_lane_boundary.xyz[:, :2]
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
    areas = [
        AreaSpec(f"crosswalk_{pc.id}", AreaKind.CROSSWALK, pc.polygon[:, :2])
        for pc in static.vector_pedestrian_crossings.values()
    ]
    areas += [
        AreaSpec(f"drivable_{da.id}", AreaKind.DRIVABLE, da.xyz[:, :2])
        for da in static.vector_drivable_areas.values()
    ]
    try:
        return build_map(map_id, lanes, areas)
    except ValueError as e:
        raise InputError(f"{path}: {e}") from None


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


def read_forecasting(folder: Path) -> RawLog:
    import pyarrow.parquet as pq
    from av2.datasets.motion_forecasting.scenario_serialization import load_argoverse_scenario_parquet

    parquets = sorted(folder.glob("scenario_*.parquet"))
    if len(parquets) != 1:
        raise InputError(f"{folder}: expected one scenario_*.parquet, found {len(parquets)}")
    path = parquets[0]
    try:
        names = pq.read_schema(path).names
    except Exception as e:  # pyarrow raises its own ArrowInvalid / OSError subclasses
        raise InputError(f"{path}: not a readable parquet file ({e})") from None
    _check_columns(path, names, FORECAST_COLUMNS)
    try:
        sc = load_argoverse_scenario_parquet(path)
    except (KeyError, ValueError, TypeError, IndexError) as e:
        raise InputError(f"{path}: unreadable AV2 scenario ({type(e).__name__}: {e})") from None
    t_ns = np.asarray(sc.timestamps_ns, np.int64)
    n = len(t_ns)
    ids, types, states, valid = [], [], [], []
    for track in sc.tracks:
        st = np.zeros((n, len(AgentState)))
        ok = np.zeros(n, bool)
        for o in track.object_states:
            k = int(o.timestep)
            if not 0 <= k < n:
                raise InputError(f"{path}: track {track.track_id} has timestep {k} outside [0, {n})")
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
    return RawLog(
        log_id=str(sc.scenario_id),
        source=SOURCE,
        map=read_map(_one_map(folder), map_id=f"av2_{sc.scenario_id}"),
        timestamps_s=(t_ns - t_ns[0]) * 1e-9,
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


def _read_feather(path: Path, required: tuple[str, ...]):
    import pyarrow as pa
    import pyarrow.feather as feather

    try:
        table = feather.read_table(path)
    except (OSError, pa.ArrowException) as e:
        raise InputError(f"{path}: not a readable feather file ({e})") from None
    _check_columns(path, table.column_names, required)
    return table


def _yaw(rot: np.ndarray) -> np.ndarray:
    """Heading of the x-axis of rotation matrices (..., 3, 3)."""
    return np.arctan2(rot[..., 1, 0], rot[..., 0, 0])


def read_sensor_log(folder: Path) -> RawLog:
    from av2.geometry.geometry import quat_to_mat

    ann = _read_feather(folder / "annotations.feather", ANNOTATION_COLUMNS)
    pose_path = folder / "city_SE3_egovehicle.feather"
    if not pose_path.exists():
        raise InputError(f"{folder}: no city_SE3_egovehicle.feather (ego poses)")
    poses = _read_feather(pose_path, POSE_COLUMNS)
    col = {c: ann.column(c).to_numpy(zero_copy_only=False) for c in ANNOTATION_COLUMNS}
    steps_ns = np.unique(col["timestamp_ns"]).astype(np.int64)
    if steps_ns.size == 0:
        raise InputError(f"{folder / 'annotations.feather'}: no annotations")
    pose_t = poses.column("timestamp_ns").to_numpy().astype(np.int64)
    order = np.argsort(pose_t)
    pose_t = pose_t[order]
    at = np.searchsorted(pose_t, steps_ns)
    at_c = np.clip(at, 0, len(pose_t) - 1)
    missing = pose_t[at_c] != steps_ns
    if missing.any():
        raise InputError(
            f"{pose_path}: no ego pose at annotation timestamp {int(steps_ns[np.argmax(missing)])}"
        )
    sel = order[at_c]
    q = np.stack([poses.column(c).to_numpy()[sel] for c in ("qw", "qx", "qy", "qz")], axis=1)
    r_ego = quat_to_mat(q)  # (n, 3, 3)
    t_ego = np.stack([poses.column(c).to_numpy()[sel] for c in ("tx_m", "ty_m")], axis=1)  # (n, 2)
    n = len(steps_ns)
    t_s = (steps_ns - steps_ns[0]) * 1e-9

    uuids, inverse = np.unique(col["track_uuid"].astype(str), return_inverse=True)
    step = np.searchsorted(steps_ns, col["timestamp_ns"])
    n_obj = len(uuids)
    xy = np.zeros((n_obj + 1, n, 2))
    heading = np.zeros((n_obj + 1, n))
    valid = np.zeros((n_obj + 1, n), bool)
    r_box = quat_to_mat(np.stack([col[c] for c in ("qw", "qx", "qy", "qz")], axis=1))  # (K, 3, 3)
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
