"""SUMO road networks: generating them (netgenerate) and reading them into :class:`MapData`.

Generated networks have multi-lane roads with turn lanes, traffic lights, sidewalks and
pedestrian crossings. Any ``.net.xml`` (including one converted from OpenStreetMap with
netconvert) can be read.
"""

from __future__ import annotations

import gzip
import hashlib
import xml.sax
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from int2planner.errors import InputError
from int2planner.scenario.containers import MapData, Ragged
from int2planner.scenario.types import AreaKind, LaneKind
from int2planner.sources.sumo import tools
from int2planner.sources.sumo.demand import CAR_MIN_DISTANCE_M
from int2planner.sources.sumo.netcheck import check_network

NETWORK_KINDS = ("grid", "random", "spider")
VEHICLE_CLASSES = {"passenger", "bus", "truck", "trailer", "delivery", "coach", "taxi", "private", "evehicle"}


def generate_network(kind: str, seed: int, out: Path, grid_size: int = 5) -> Path:
    """Generate a network of ``kind`` (grid / random / spider) with sizes varied by ``seed``."""
    if kind not in NETWORK_KINDS:
        raise InputError(
            f"--network {kind}: unknown network kind, expected one of {', '.join(NETWORK_KINDS)} "
            "or a path to a .net.xml file"
        )
    rng = np.random.default_rng([seed, 7])
    common = [
        "--default.lanenumber",
        str(int(rng.choice([2, 2, 3]))),
        "--default.speed",
        f"{float(rng.choice([11.11, 13.89, 13.89, 16.67])):.2f}",
        "--turn-lanes",
        "1",
        "--turn-lanes.length",
        f"{float(rng.uniform(30, 50)):.1f}",
        "--default-junction-type",
        "traffic_light",
        "--tls.guess",
        "true",
        "--tls.default-type",
        "static",
        "--sidewalks.guess",
        "true",
        "--crossings.guess",
        "true",
        "--junctions.limit-turn-speed",
        "3.0",  # lateral acceleration in turns [m/s^2]: within nuPlan's comfort bounds
        "--no-turnarounds",
        "true",
        "--seed",
        str(seed),
        "--no-warnings",
        "true",
        "-o",
        str(out),
    ]
    if kind == "grid":
        spec = [
            "--grid",
            "--grid.number",
            str(grid_size),
            "--grid.length",
            f"{float(rng.uniform(90, 140)):.1f}",
            "--grid.attach-length",
            "80",
        ]
    elif kind == "random":
        spec = [
            "--rand",
            "--rand.iterations",
            str(int(rng.integers(25, 45))),
            "--rand.bidi-probability",
            "1.0",
            "--rand.min-distance",
            "80",
            "--rand.max-distance",
            "200",
            "--rand.min-angle",
            "60",
            "--rand.connectivity",
            "0.9",
            "--rand.random-lanenumber",
            "false",
        ]
    else:
        spec = [
            "--spider",
            "--spider.arm-number",
            str(int(rng.integers(5, 8))),
            "--spider.circle-number",
            str(int(rng.integers(3, 5))),
            "--spider.space-radius",
            f"{float(rng.uniform(80, 120)):.1f}",
            "--spider.omit-center",
            "true",
        ]
    tools.run([tools.binary("netgenerate"), *spec, *common], f"netgenerate --{kind}")
    return out


def check_network_file(path: Path) -> None:
    """Raise InputError unless ``path`` is a readable SUMO network with drivable lanes and room
    for car trips (:func:`~int2planner.sources.sumo.netcheck.check_network`), before SUMO or
    sumolib reads it."""
    if not path.exists():
        raise InputError(f"--network {path}: file not found")
    if not path.is_file():
        raise InputError(f"--network {path}: not a file")
    if not (path.name.endswith(".net.xml") or path.name.endswith(".net.xml.gz")):
        raise InputError(f"--network {path}: expected a SUMO .net.xml file")
    check_network(path, CAR_MIN_DISTANCE_M)


def file_digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16]


@dataclass
class NetworkInfo:
    """A network read into a :class:`MapData`, with SUMO-id lookups kept for recording."""

    map: MapData
    lane_index: dict[str, int]
    edge_lanes: dict[str, list[int]] = field(default_factory=dict)  # edge id -> drivable lane indices
    lane_edge: list[str] = field(default_factory=list)  # lane index -> edge id
    offset: tuple[float, float] = (0.0, 0.0)


def _offset_polyline(pts: np.ndarray, d: float) -> np.ndarray:
    """(P, 2) -> (P, 2) the polyline shifted ``d`` metres to its left (miter-free normals)."""
    seg = np.diff(pts, axis=0)
    n = np.linalg.norm(seg, axis=1, keepdims=True)
    seg = seg / np.maximum(n, 1e-9)
    normal_seg = np.stack([-seg[:, 1], seg[:, 0]], axis=1)
    normals = np.zeros_like(pts)
    normals[:-1] += normal_seg
    normals[1:] += normal_seg
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-9)
    return pts + d * normals


def _lane_kind(edge_function: str, allowed: set[str]) -> LaneKind:
    if edge_function == "crossing":
        return LaneKind.CROSSWALK
    if allowed & VEHICLE_CLASSES:
        return LaneKind.CONNECTOR if edge_function == "internal" else LaneKind.LANE
    if "bicycle" in allowed:
        return LaneKind.BIKE_LANE
    return LaneKind.SIDEWALK


# the latest network read, by (sha256 of the file, map id): generate reads one user network
# for its check and again in every run (from a copy); the result is not modified by its users
_READ_CACHE: dict[tuple[str, str], NetworkInfo] = {}


def read_network(path: Path, map_id: str) -> NetworkInfo:
    """Read a SUMO network into a MapData (lanes, connectors, crossings, sidewalks, walking areas,
    junction polygons) with successors, predecessors and neighbours. A file with the same content
    and ``map_id`` as the previous call is not parsed again (its NetworkInfo is returned)."""
    try:
        key = (hashlib.sha256(path.read_bytes()).hexdigest(), map_id)
    except OSError:
        key = None
    if key is not None and key in _READ_CACHE:
        return _READ_CACHE[key]
    info = _read_network(path, map_id)
    _READ_CACHE.clear()
    if key is not None:
        _READ_CACHE[key] = info
    return info


def _read_network(path: Path, map_id: str) -> NetworkInfo:
    import sumolib

    try:
        net = sumolib.net.readNet(str(path), withInternal=True, withPedestrianConnections=True)
    except (xml.sax.SAXException, OSError, gzip.BadGzipFile, EOFError) as e:
        raise InputError(f"--network {path}: malformed SUMO network ({e})") from None
    except Exception as e:  # sumolib raises assorted errors on structurally broken networks
        raise InputError(f"--network {path}: malformed SUMO network ({type(e).__name__}: {e})") from None

    lane_ids: list[str] = []
    centers: list[np.ndarray] = []
    lefts: list[np.ndarray] = []
    rights: list[np.ndarray] = []
    kinds: list[int] = []
    speeds: list[float] = []
    lane_edge: list[str] = []
    area_ids: list[str] = []
    area_polys: list[np.ndarray] = []
    area_kinds: list[int] = []
    sumo_lanes = []
    for edge in net.getEdges(withInternal=True):
        func = edge.getFunction()
        for lane in edge.getLanes():
            shape = np.asarray(lane.getShape(), dtype=np.float64)[:, :2]
            if func == "walkingarea":
                if len(shape) >= 3:
                    area_ids.append(lane.getID())
                    area_polys.append(shape)
                    area_kinds.append(AreaKind.WALKING_AREA)
                continue
            keep = np.ones(len(shape), bool)
            keep[1:] = np.linalg.norm(np.diff(shape, axis=0), axis=1) > 1e-3
            shape = shape[keep]
            if len(shape) < 2:
                continue
            half = lane.getWidth() / 2.0
            lane_ids.append(lane.getID())
            centers.append(shape)
            lefts.append(_offset_polyline(shape, half))
            rights.append(_offset_polyline(shape, -half))
            allowed = set(lane.getPermissions())
            if "all" in allowed:  # sumolib keeps allow="all" as the word itself
                allowed = set(sumolib.net.lane.SUMO_VEHICLE_CLASSES)
            kinds.append(_lane_kind(func, allowed))
            speeds.append(lane.getSpeed())
            lane_edge.append(edge.getID())
            sumo_lanes.append(lane)
    for node in net.getNodes():
        shape = np.asarray(node.getShape(), dtype=np.float64)
        if shape.ndim == 2 and len(shape) >= 3:
            area_ids.append(f"junction:{node.getID()}")
            area_polys.append(shape[:, :2])
            area_kinds.append(AreaKind.JUNCTION)
    if not any(LaneKind(k).is_drivable for k in kinds):
        raise InputError(f"--network {path}: the network has no lanes that vehicles may drive on")

    index = {lid: i for i, lid in enumerate(lane_ids)}
    succ: list[list[int]] = [[] for _ in lane_ids]
    for i, lane in enumerate(sumo_lanes):
        for c in lane.getOutgoing():
            target = c.getViaLaneID() or c.getToLane().getID()
            j = index.get(target)
            if j is not None and j not in succ[i]:
                succ[i].append(j)
    pred: list[list[int]] = [[] for _ in lane_ids]
    for i, js in enumerate(succ):
        for j in js:
            pred[j].append(i)
    left = np.full(len(lane_ids), -1, np.int32)
    right = np.full(len(lane_ids), -1, np.int32)
    edge_lanes: dict[str, list[int]] = {}
    for i, lane in enumerate(sumo_lanes):
        if kinds[i] != LaneKind.LANE:
            continue
        edge_lanes.setdefault(lane_edge[i], []).append(i)
        for nb_index, arr in ((lane.getIndex() + 1, left), (lane.getIndex() - 1, right)):
            nb_id = f"{lane.getEdge().getID()}_{nb_index}"
            j = index.get(nb_id)
            if j is not None and kinds[j] == LaneKind.LANE:
                arr[i] = j

    center = Ragged.from_list(centers, np.float64, width=2)
    m = MapData(
        map_id=map_id,
        lane_ids=np.array(lane_ids),
        centerline=center,
        left_boundary=Ragged(np.concatenate(lefts), center.offsets),
        right_boundary=Ragged(np.concatenate(rights), center.offsets),
        kind=np.array(kinds, np.int8),
        speed_limit=np.array(speeds, np.float32),
        successors=Ragged.from_list([np.array(s, np.int32) for s in succ], np.int32),
        predecessors=Ragged.from_list([np.array(p, np.int32) for p in pred], np.int32),
        left_neighbor=left,
        right_neighbor=right,
        area_ids=np.array(area_ids) if area_ids else np.zeros(0, "<U1"),
        area_kind=np.array(area_kinds, np.int8),
        area_polygons=Ragged.from_list(area_polys, np.float64, width=2),
    )
    m.validate()
    return NetworkInfo(
        map=m,
        lane_index=index,
        edge_lanes=edge_lanes,
        lane_edge=lane_edge,
        offset=tuple(net.getLocationOffset()),
    )
