"""Waymo Open Motion Dataset adapter: ``Scenario`` protos in TFRecord files, without TensorFlow.

Records are read by :mod:`int2planner.sources.tfrecord` (CRC-checked framing) and decoded by
:mod:`int2planner.sources.protowire` using the public field numbers of
``waymo_open_dataset/protos/scenario.proto`` and ``map.proto`` (written down below as named
constants; no generated code and no protobuf runtime is needed).

Conversion:

- ``sdc_track_index`` is the ego. Track types: VEHICLE -> CAR (Waymo does not split cars, buses
  and trucks; the box length still tells a long vehicle), PEDESTRIAN, CYCLIST, OTHER -> STATIC.
  Box sizes per track are the median of the valid states' sizes.
- **Time window.** A scenario holds 91 steps at 10 Hz: 1.1 s of history (``current_time_index``
  = 10) and 8 s of future. The contract wants 2 s of history, so t0 is put at source step 20
  (1 s after Waymo's own current time) and the future is what remains: 70 steps (7 s), ``T`` = 91.
  Moving t0 keeps every state the ego has logged and keeps 2 s of real history for every agent;
  the alternative (t0 = Waymo's step 10 with the first second of history made up) would invent
  data. The manifest records the future length (``future_steps``).
- **Map.** Lane centres become lanes (BIKE_LANE for bike lanes; a lane with no boundary at all
  but with entry and exit lanes is a junction CONNECTOR, which is how Waymo marks lanes inside
  intersections); speed limits mph -> m/s (0 = unknown -> NaN); ``exit_lanes``/``entry_lanes``
  are successors/predecessors; of several left (right) neighbours the one adjacent over the
  longest stretch is kept. Boundaries: at each centre point the half width is the distance to the
  boundary feature (road line or road edge) that ``left_boundaries``/``right_boundaries`` give for
  that point's index range; points without one take the lane's median half width (1.75 m when the
  lane has none). Crosswalks become CROSSWALK areas. Road edges, stop signs, speed bumps and
  driveways have no place in :class:`MapData` and are not kept.
- **Traffic lights.** ``dynamic_map_states[t].lane_states`` map onto the controlled lanes:
  ``*_STOP`` -> RED, ``*_CAUTION`` -> YELLOW, ``*_GO`` -> GREEN, else UNKNOWN; a lane not listed
  at a step is UNKNOWN there.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from int2planner.errors import InputError
from int2planner.geometry import wrap_angle
from int2planner.scenario.types import AgentState, AgentType, AreaKind, LaneKind, TrafficLightState
from int2planner.sources import protowire as pw
from int2planner.sources.common import (
    DEFAULT_SIZE_M,
    MAX_COORD_M,
    MAX_HEADING_RAD,
    MAX_SIZE_M,
    MAX_SPEED_MPS,
    RawLog,
    check_agent_steps,
    check_timestamps,
    check_values,
)
from int2planner.sources.mapbuild import (
    DEFAULT_HALF_WIDTH_M,
    MAX_HALF_WIDTH_M,
    AreaSpec,
    LaneSpec,
    build_map,
    dedupe,
    fill_half_width,
    normals,
    offset_boundaries,
)
from int2planner.sources.tfrecord import iter_records

SOURCE = "waymo"
MPH_TO_MPS = 0.44704

# scenario.proto: Scenario
SCN_TIMESTAMPS, SCN_TRACKS, SCN_ID, SCN_SDC, SCN_DYNAMIC, SCN_MAP, SCN_CURRENT = 1, 2, 5, 6, 7, 8, 10
# Track, ObjectState
TRK_ID, TRK_TYPE, TRK_STATES = 1, 2, 3
OS_X, OS_Y, OS_LENGTH, OS_WIDTH, OS_HEADING, OS_VX, OS_VY, OS_VALID = 2, 3, 5, 6, 8, 9, 10, 11
# DynamicMapState, TrafficSignalLaneState
DMS_LANE_STATES = 1
TLS_LANE, TLS_STATE = 1, 2
# map.proto: MapFeature and its oneof
MF_ID, MF_LANE, MF_ROAD_LINE, MF_ROAD_EDGE, MF_CROSSWALK = 1, 3, 4, 5, 8
# LaneCenter
LC_SPEED_MPH, LC_TYPE, LC_POLYLINE, LC_ENTRY, LC_EXIT = 1, 2, 8, 9, 10
LC_LEFT_NEIGHBORS, LC_RIGHT_NEIGHBORS, LC_LEFT_BOUNDARIES, LC_RIGHT_BOUNDARIES = 11, 12, 13, 14
LANE_TYPE_BIKE = 3
# LaneNeighbor, BoundarySegment
LN_FEATURE, LN_SELF_START, LN_SELF_END = 1, 2, 3
BS_START, BS_END, BS_FEATURE = 1, 2, 3
# RoadLine / RoadEdge: polyline = 2; Crosswalk: polygon = 1; MapPoint: x, y = 1, 2
LINE_POLYLINE = 2
CROSSWALK_POLYGON = 1

TRACK_TYPES = {1: AgentType.CAR, 2: AgentType.PEDESTRIAN, 3: AgentType.CYCLIST, 4: AgentType.STATIC}
LIGHT_STATES = {
    0: TrafficLightState.UNKNOWN,
    1: TrafficLightState.RED,  # ARROW_STOP
    2: TrafficLightState.YELLOW,  # ARROW_CAUTION
    3: TrafficLightState.GREEN,  # ARROW_GO
    4: TrafficLightState.RED,  # STOP
    5: TrafficLightState.YELLOW,  # CAUTION
    6: TrafficLightState.GREEN,  # GO
    7: TrafficLightState.RED,  # FLASHING_STOP
    8: TrafficLightState.YELLOW,  # FLASHING_CAUTION
}


def find_units(src: Path) -> list[Path]:
    """TFRecord files: ``src`` itself, or every ``*tfrecord*`` file under it."""
    if src.is_file():
        return [src]
    return sorted(p for p in src.rglob("*tfrecord*") if p.is_file())


def read_file(path: Path) -> Iterator[RawLog]:
    """The scenarios of one TFRecord file, in order. A bad record raises :class:`InputError`
    naming the file, the record and the field."""
    for i, payload in enumerate(iter_records(path)):
        try:
            log = decode_scenario(payload)
        except (ValueError, InputError) as e:  # WireError is a ValueError
            raise InputError(f"{path}: record {i} is not a valid Waymo Scenario ({e})") from None
        yield log


def _msg(raw: int | bytes, where: str) -> dict[int, list[int | bytes]]:
    """A sub-message's fields; ``WireError`` naming ``where`` when it is not one."""
    try:
        return pw.parse(pw.as_bytes(raw))
    except pw.WireError as e:
        raise pw.WireError(f"{where}: {e}") from None


def _check(values: np.ndarray, where: str, limit: float, unit: str, mask: np.ndarray | None = None) -> None:
    try:
        check_values(values, where, limit, unit, mask)
    except InputError as e:
        raise ValueError(str(e)) from None


# ---------------------------------------------------------------------------------------------
# decoding


def _points(raws: list[int | bytes], where: str) -> np.ndarray:
    """(p, 2) x, y of repeated MapPoint messages, finite and within :data:`MAX_COORD_M`."""
    out = np.zeros((len(raws), 2))
    for k, raw in enumerate(raws):
        f = _msg(raw, f"{where}[{k}]")
        try:
            out[k, 0] = pw.as_double(pw.first(f, 1, b"\0" * 8))
            out[k, 1] = pw.as_double(pw.first(f, 2, b"\0" * 8))
        except pw.WireError as e:
            raise pw.WireError(f"{where}[{k}]: {e}") from None
    _check(out, where, MAX_COORD_M, " m")
    return out


def _scalar(f: dict, number: int, decode: Any, default: Any) -> Any:
    v = pw.first(f, number)
    if v is None:
        return default
    try:
        return decode(v)
    except pw.WireError as e:
        raise pw.WireError(f"field {number}: {e}") from None


def _int(f: dict, number: int, default: int = 0) -> int:
    return _scalar(f, number, pw.as_int64, default)


def _float(f: dict, number: int) -> float:
    return _scalar(f, number, pw.as_float, 0.0)


def _double(f: dict, number: int) -> float:
    return _scalar(f, number, pw.as_double, 0.0)


def _decode_tracks(raws: list, n: int):
    ids, types, sizes, states, valid = [], [], [], [], []
    for i, raw in enumerate(raws):
        tr = _msg(raw, f"tracks[{i}]")
        try:
            track_id, track_type = _int(tr, TRK_ID), _int(tr, TRK_TYPE)
        except pw.WireError as e:
            raise pw.WireError(f"tracks[{i}]: {e}") from None
        st_raw = tr.get(TRK_STATES, [])
        if len(st_raw) != n:
            raise ValueError(f"tracks[{i}] (id {track_id}) has {len(st_raw)} states, expected {n}")
        st = np.zeros((n, len(AgentState)))
        ok = np.zeros(n, bool)
        lw = np.zeros((n, 2))
        for k, s_raw in enumerate(st_raw):
            s = _msg(s_raw, f"tracks[{i}] states[{k}]")
            try:
                ok[k] = bool(_int(s, OS_VALID))
                if ok[k]:
                    st[k] = (
                        _double(s, OS_X),
                        _double(s, OS_Y),
                        _float(s, OS_HEADING),
                        _float(s, OS_VX),
                        _float(s, OS_VY),
                    )
                    lw[k] = (_float(s, OS_LENGTH), _float(s, OS_WIDTH))
            except pw.WireError as e:
                raise pw.WireError(f"tracks[{i}] states[{k}]: {e}") from None
        where = f"tracks[{i}] (id {track_id}) states"
        _check(st[:, : AgentState.Y + 1], f"{where} center_x/center_y", MAX_COORD_M, " m", ok)
        _check(st[:, AgentState.HEADING], f"{where} heading", MAX_HEADING_RAD, " rad", ok)
        _check(st[:, AgentState.VX :], f"{where} velocity_x/velocity_y", MAX_SPEED_MPS, " m/s", ok)
        t = TRACK_TYPES.get(track_type, AgentType.STATIC)
        good = ok & (np.isfinite(lw) & (lw > 0) & (lw <= MAX_SIZE_M)).all(axis=1)
        size = np.median(lw[good], axis=0) if good.any() else np.array(DEFAULT_SIZE_M[t])
        ids.append(str(track_id))
        types.append(int(t))
        sizes.append(size)
        states.append(st)
        valid.append(ok)
    return ids, types, np.array(sizes, np.float32).reshape(-1, 2), states, valid


def _segment_half_widths(
    center: np.ndarray, segments: list, lines: dict[int, np.ndarray], sign: float
) -> np.ndarray:
    """Half widths per centre point from BoundarySegment messages (NaN where none applies)."""
    w = np.full(len(center), np.nan)
    nrm = normals(center) * sign
    for raw in segments:
        b = _msg(raw, "boundary segment")
        line = lines.get(_int(b, BS_FEATURE))
        if line is None or len(line) < 2:
            continue
        lo = max(0, _int(b, BS_START))
        hi = min(len(center) - 1, _int(b, BS_END))
        if hi < lo:
            continue
        pts = center[lo : hi + 1]
        a, d = line[:-1], np.diff(line, axis=0)
        dd = np.maximum((d * d).sum(1), 1e-12)
        t = np.clip(((pts[:, None] - a[None]) * d[None]).sum(-1) / dd[None], 0, 1)
        q = a[None] + t[..., None] * d[None]
        v = q - pts[:, None]
        dist = np.linalg.norm(v, axis=-1)
        j = np.argmin(dist, axis=1)
        idx = np.arange(len(pts))
        side = (v[idx, j] * nrm[lo : hi + 1]).sum(1)
        ok = (side > 0.1) & (dist[idx, j] <= MAX_HALF_WIDTH_M)
        w[lo : hi + 1] = np.where(ok, side, w[lo : hi + 1])
    return w


def _best_neighbor(raws: list) -> str | None:
    best, best_len = None, -1
    for raw in raws:
        nb = _msg(raw, "lane neighbor")
        span = _int(nb, LN_SELF_END) - _int(nb, LN_SELF_START)
        if span > best_len:
            best, best_len = str(_int(nb, LN_FEATURE)), span
    return best


def _decode_map(raws: list, map_id: str):
    lane_msgs: list[tuple[int, dict]] = []
    lines: dict[int, np.ndarray] = {}
    areas: list[AreaSpec] = []
    for i, raw in enumerate(raws):
        mf = _msg(raw, f"map_features[{i}]")
        fid = _int(mf, MF_ID)
        where = f"map_features[{i}] (id {fid})"
        if MF_LANE in mf:
            lane_msgs.append((fid, _msg(pw.first(mf, MF_LANE), f"{where} lane")))
        for key, name in ((MF_ROAD_LINE, "road_line"), (MF_ROAD_EDGE, "road_edge")):
            if key in mf:
                line = _msg(pw.first(mf, key), f"{where} {name}")
                lines[fid] = dedupe(_points(line.get(LINE_POLYLINE, []), f"{where} {name} polyline"))
        if MF_CROSSWALK in mf:
            cw = _msg(pw.first(mf, MF_CROSSWALK), f"{where} crosswalk")
            polygon = _points(cw.get(CROSSWALK_POLYGON, []), f"{where} crosswalk polygon")
            areas.append(AreaSpec(f"crosswalk_{fid}", AreaKind.CROSSWALK, polygon))
    lanes: list[LaneSpec] = []
    for fid, lc in lane_msgs:
        raw_pts = _points(lc.get(LC_POLYLINE, []), f"map feature {fid} lane polyline")
        keep = np.ones(len(raw_pts), bool)
        keep[1:] = np.linalg.norm(np.diff(raw_pts, axis=0), axis=1) > 1e-6
        if keep.sum() < 2:
            continue
        # boundary segments index the source polyline: widths first, duplicates dropped after
        left_segs, right_segs = lc.get(LC_LEFT_BOUNDARIES, []), lc.get(LC_RIGHT_BOUNDARIES, [])
        hl = _segment_half_widths(raw_pts, left_segs, lines, 1.0)[keep]
        hr = _segment_half_widths(raw_pts, right_segs, lines, -1.0)[keep]
        center = raw_pts[keep]
        hl, hr = fill_half_width(hl, DEFAULT_HALF_WIDTH_M), fill_half_width(hr, DEFAULT_HALF_WIDTH_M)
        left, right = offset_boundaries(center, hl, hr)
        entry, exit_ = pw.repeated_int64(lc, LC_ENTRY), pw.repeated_int64(lc, LC_EXIT)
        if _int(lc, LC_TYPE) == LANE_TYPE_BIKE:
            kind = LaneKind.BIKE_LANE
        elif not left_segs and not right_segs and entry and exit_:
            kind = LaneKind.CONNECTOR
        else:
            kind = LaneKind.LANE
        mph = _double(lc, LC_SPEED_MPH)
        lanes.append(
            LaneSpec(
                lane_id=str(fid),
                center=center,
                left=left,
                right=right,
                kind=kind,
                speed_limit=mph * MPH_TO_MPS if 0 < mph < 1e3 else float("nan"),
                successors=[str(x) for x in exit_],
                predecessors=[str(x) for x in entry],
                left_neighbor=_best_neighbor(lc.get(LC_LEFT_NEIGHBORS, [])),
                right_neighbor=_best_neighbor(lc.get(LC_RIGHT_NEIGHBORS, [])),
            )
        )
    return build_map(map_id, lanes, areas)


def decode_scenario(payload: bytes) -> RawLog:
    """One serialized ``waymo.open_dataset.Scenario`` as a :class:`RawLog`.

    Raises ``ValueError`` (or :class:`~int2planner.sources.protowire.WireError`) naming the field."""
    s = pw.parse(payload)
    try:
        scenario_id = pw.as_str(pw.first(s, SCN_ID, b""))
    except pw.WireError as e:
        raise pw.WireError(f"scenario_id: {e}") from None
    if not scenario_id:
        raise ValueError("no scenario_id")
    try:
        t = check_timestamps(pw.repeated_double(s, SCN_TIMESTAMPS), "timestamps_seconds")
    except pw.WireError as e:
        raise pw.WireError(f"timestamps_seconds: {e}") from None
    except InputError as e:
        raise ValueError(str(e)) from None
    n = len(t)
    track_raws = s.get(SCN_TRACKS, [])
    sdc = _int(s, SCN_SDC, -1)
    if not 0 <= sdc < len(track_raws):
        raise ValueError(f"sdc_track_index {sdc} outside the {len(track_raws)} tracks")
    try:
        check_agent_steps(len(track_raws), n, "tracks")
    except InputError as e:
        raise ValueError(str(e)) from None
    ids, types, sizes, states, valid = _decode_tracks(track_raws, n)
    if len(set(ids)) != len(ids):
        raise ValueError("tracks: duplicate track ids")
    map_data = _decode_map(s.get(SCN_MAP, []), map_id=f"waymo_{scenario_id}")
    # traffic lights
    dyn = s.get(SCN_DYNAMIC, [])
    per_lane: dict[int, np.ndarray] = {}
    if dyn and len(dyn) != n:
        raise ValueError(f"{len(dyn)} dynamic map states, expected {n}")
    for k, raw in enumerate(dyn):
        for ls_raw in _msg(raw, f"dynamic_map_states[{k}]").get(DMS_LANE_STATES, []):
            ls = _msg(ls_raw, f"dynamic_map_states[{k}] lane_states")
            lane = map_data.lane_index.get(str(_int(ls, TLS_LANE)))
            if lane is None:
                continue
            arr = per_lane.setdefault(lane, np.zeros(n, np.int8))
            arr[k] = int(LIGHT_STATES.get(_int(ls, TLS_STATE), TrafficLightState.UNKNOWN))
    lanes_tl = sorted(per_lane)
    st = np.stack(states)
    st[..., AgentState.HEADING] = wrap_angle(st[..., AgentState.HEADING])
    return RawLog(
        log_id=scenario_id,
        source=SOURCE,
        map=map_data,
        timestamps_s=t - t[0],
        agent_ids=np.array(ids, dtype=str),
        agent_types=np.array(types, np.int8),
        length=sizes[:, 0],
        width=sizes[:, 1],
        states=st,
        valid=np.stack(valid),
        ego_index=sdc,
        tl_lane_index=np.array(lanes_tl, np.int32),
        tl_states=np.stack([per_lane[i] for i in lanes_tl]) if lanes_tl else np.zeros((0, n), np.int8),
    )
