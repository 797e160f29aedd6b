"""Building a :class:`MapData` from a source's lanes: geometry helpers and connectivity.

Sources describe lanes in different ways (AV2: left and right boundaries with their own points;
Waymo: a centreline with references to boundary features; ScenarioNet/nuScenes: a centreline
and a polygon). :class:`MapData` wants a centreline and two boundaries sharing point offsets,
so every source ends in :class:`LaneSpec` (all three polylines with the same number of points)
and :func:`build_map` turns a list of them into arrays, with ids resolved to indices, links to
lanes outside the map dropped, successor/predecessor links made symmetric, and neighbours kept
only when they run in the same direction.

Where a source has no connectivity, :func:`infer_connectivity` derives it geometrically: lane
``b`` succeeds lane ``a`` when ``b`` starts within :data:`JOIN_TOLERANCE_M` of ``a``'s end with a
compatible heading; ``b`` is ``a``'s left (right) neighbour when, at several stations along
``a``, ``b`` is the nearest same-direction lane 2-5.5 m to the left (right).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from int2planner.geometry import angle_diff
from int2planner.scenario.containers import MapData, Ragged
from int2planner.scenario.types import AreaKind, LaneKind

DEFAULT_HALF_WIDTH_M = 1.75
MAX_HALF_WIDTH_M = 4.0
JOIN_TOLERANCE_M = 1.0
JOIN_MAX_HEADING_RAD = np.pi / 4
NEIGHBOR_MIN_M = 2.0
NEIGHBOR_MAX_M = 5.5
NEIGHBOR_MAX_HEADING_RAD = np.pi / 6


@dataclass
class LaneSpec:
    """One lane in source terms; ``center``, ``left``, ``right``: (p, 2) with the same ``p``."""

    lane_id: str
    center: np.ndarray
    left: np.ndarray
    right: np.ndarray
    kind: LaneKind = LaneKind.LANE
    speed_limit: float = float("nan")
    successors: list[str] = field(default_factory=list)
    predecessors: list[str] = field(default_factory=list)
    left_neighbor: str | None = None
    right_neighbor: str | None = None


@dataclass
class AreaSpec:
    area_id: str
    kind: AreaKind
    polygon: np.ndarray  # (q, 2)


# ---------------------------------------------------------------------------------------------
# geometry


def dedupe(pts: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """Consecutive duplicate points removed (the first point kept)."""
    pts = np.asarray(pts, np.float64)[:, :2]
    if len(pts) < 2:
        return pts
    keep = np.ones(len(pts), bool)
    keep[1:] = np.linalg.norm(np.diff(pts, axis=0), axis=1) > eps
    return pts[keep]


def polyline_length(pts: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()) if len(pts) > 1 else 0.0


def resample(pts: np.ndarray, n: int) -> np.ndarray:
    """(n, 2) points equally spaced in arc length along polyline ``pts``."""
    pts = dedupe(pts)
    if len(pts) == 1:
        return np.repeat(pts, n, axis=0)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    u = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(u, s, pts[:, 0]), np.interp(u, s, pts[:, 1])], axis=1)


def num_points(length_m: float, spacing_m: float = 1.0) -> int:
    return max(2, int(np.ceil(length_m / spacing_m)) + 1)


def lane_from_boundaries(left: np.ndarray, right: np.ndarray, spacing_m: float = 1.0):
    """(center, left, right) with one point count from boundaries given with their own points."""
    left, right = dedupe(left), dedupe(right)
    n = num_points(0.5 * (polyline_length(left) + polyline_length(right)), spacing_m)
    lft, rgt = resample(left, n), resample(right, n)
    return 0.5 * (lft + rgt), lft, rgt


def normals(center: np.ndarray) -> np.ndarray:
    """(p, 2) unit left normals of a polyline (central differences)."""
    d = np.gradient(center, axis=0) if len(center) > 1 else np.array([[1.0, 0.0]])
    d = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    return np.stack([-d[:, 1], d[:, 0]], axis=1)


def offset_boundaries(
    center: np.ndarray, half_left: np.ndarray | float, half_right: np.ndarray | float
) -> tuple[np.ndarray, np.ndarray]:
    """Left and right boundaries at the given half widths [m] from ``center``."""
    nrm = normals(center)
    hl = np.broadcast_to(np.asarray(half_left, np.float64), (len(center),))[:, None]
    hr = np.broadcast_to(np.asarray(half_right, np.float64), (len(center),))[:, None]
    return center + hl * nrm, center - hr * nrm


def ray_distances(center: np.ndarray, polygon: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distances [m] from each centre point along its left / right normal to a polygon's outline.

    NaN where the normal meets no edge within :data:`MAX_HALF_WIDTH_M`.
    """
    poly = dedupe(polygon)
    if len(poly) < 3:
        nan = np.full(len(center), np.nan)
        return nan, nan.copy()
    a = poly
    b = np.roll(poly, -1, axis=0)
    e = b - a  # (E, 2)
    nrm = normals(center)  # (p, 2)
    out = []
    for sign in (1.0, -1.0):
        r = sign * nrm  # ray directions (p, 2)
        # center + t r = a + u e  -> solve per (point, edge)
        denom = r[:, None, 0] * e[None, :, 1] - r[:, None, 1] * e[None, :, 0]  # (p, E)
        diff = a[None] - center[:, None]  # (p, E, 2)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (diff[..., 0] * e[None, :, 1] - diff[..., 1] * e[None, :, 0]) / denom
            u = (diff[..., 0] * r[:, None, 1] - diff[..., 1] * r[:, None, 0]) / denom
        hit = (np.abs(denom) > 1e-12) & (t > 0.05) & (t <= MAX_HALF_WIDTH_M) & (u >= 0) & (u <= 1)
        tt = np.where(hit, t, np.inf).min(axis=1)
        out.append(np.where(np.isfinite(tt), tt, np.nan))
    return out[0], out[1]


def fill_half_width(w: np.ndarray, default: float = DEFAULT_HALF_WIDTH_M) -> np.ndarray:
    """NaN half widths replaced by the lane's median known one (or ``default``)."""
    w = np.asarray(w, np.float64)
    known = w[np.isfinite(w)]
    fill = float(np.median(known)) if known.size else default
    return np.where(np.isfinite(w), w, fill)


def project_points(points: np.ndarray, line: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest points on polyline ``line`` to each of ``points``: (projections (p, 2), distances (p,))."""
    line = dedupe(line)
    if len(line) == 1:
        q = np.repeat(line, len(points), axis=0)
        return q, np.linalg.norm(points - q, axis=1)
    a, d = line[:-1], np.diff(line, axis=0)
    dd = np.maximum((d * d).sum(1), 1e-12)
    t = np.clip(((points[:, None] - a[None]) * d[None]).sum(-1) / dd[None], 0, 1)  # (p, K)
    q = a[None] + t[..., None] * d[None]
    dist = np.linalg.norm(q - points[:, None], axis=-1)
    j = np.argmin(dist, axis=1)
    idx = np.arange(len(points))
    return q[idx, j], dist[idx, j]


def heading_at_start(pts: np.ndarray) -> float:
    d = pts[min(1, len(pts) - 1)] - pts[0]
    return float(np.arctan2(d[1], d[0]))


def heading_at_end(pts: np.ndarray) -> float:
    d = pts[-1] - pts[max(0, len(pts) - 2)]
    return float(np.arctan2(d[1], d[0]))


def _angle_diff(a: float | np.ndarray, b: float | np.ndarray) -> np.ndarray:
    return np.abs(angle_diff(a, b))


# ---------------------------------------------------------------------------------------------
# connectivity


def infer_connectivity(lanes: list[LaneSpec], drivable_only: bool = True) -> None:
    """Fill successors, predecessors and neighbours of ``lanes`` in place from their geometry.

    Only lanes whose lists are empty (or neighbours ``None``) are filled.
    """
    if not lanes:
        return
    starts = np.array([ln.center[0] for ln in lanes])
    ends = np.array([ln.center[-1] for ln in lanes])
    h_start = np.array([heading_at_start(ln.center) for ln in lanes])
    h_end = np.array([heading_at_end(ln.center) for ln in lanes])
    ok = np.array([(ln.kind.is_drivable or not drivable_only) for ln in lanes])
    gap = np.linalg.norm(ends[:, None] - starts[None], axis=-1)  # (a, b)
    turn = _angle_diff(h_end[:, None], h_start[None])
    link = (gap <= JOIN_TOLERANCE_M) & (turn <= JOIN_MAX_HEADING_RAD) & ok[:, None] & ok[None]
    np.fill_diagonal(link, False)
    fill_succ = [not ln.successors for ln in lanes]
    fill_pred = [not ln.predecessors for ln in lanes]
    for a, b in zip(*np.nonzero(link)):
        if fill_succ[a]:
            lanes[a].successors.append(lanes[b].lane_id)
        if fill_pred[b]:
            lanes[b].predecessors.append(lanes[a].lane_id)
    _infer_neighbors(lanes, ok)


def _infer_neighbors(lanes: list[LaneSpec], ok: np.ndarray) -> None:
    # all segments of eligible lanes
    seg_a, seg_d, seg_own = [], [], []
    for i, ln in enumerate(lanes):
        if ok[i] and len(ln.center) > 1:
            seg_a.append(ln.center[:-1])
            seg_d.append(np.diff(ln.center, axis=0))
            seg_own.append(np.full(len(ln.center) - 1, i))
    if not seg_a:
        return
    a, d, own = np.concatenate(seg_a), np.concatenate(seg_d), np.concatenate(seg_own)
    dd = np.maximum((d * d).sum(1), 1e-12)
    seg_h = np.arctan2(d[:, 1], d[:, 0])
    for i, ln in enumerate(lanes):
        if not ok[i] or (ln.left_neighbor is not None and ln.right_neighbor is not None):
            continue
        c = ln.center
        nrm = normals(c)
        votes: dict[str, dict[int, int]] = {"left": {}, "right": {}}
        stations = np.unique(np.clip(np.round(np.array([0.25, 0.5, 0.75]) * (len(c) - 1)), 0, len(c) - 1))
        for k in stations.astype(int):
            p = c[k]
            h = float(np.arctan2(*(c[min(k + 1, len(c) - 1)] - c[max(k - 1, 0)])[::-1]))
            t = np.clip(((p - a) * d).sum(1) / dd, 0, 1)
            q = a + t[:, None] * d
            v = q - p
            dist = np.linalg.norm(v, axis=1)
            side = v @ nrm[k]  # > 0: left
            same_dir = (own != i) & (_angle_diff(seg_h, h) <= NEIGHBOR_MAX_HEADING_RAD)
            # per lane: its nearest same-direction segment decides (not any far segment of it)
            order = np.flatnonzero(same_dir)
            order = order[np.lexsort((dist[order], own[order]))]
            first = np.ones(len(order), bool)
            first[1:] = own[order][1:] != own[order][:-1]
            best = order[first]
            ok_b = (dist[best] >= NEIGHBOR_MIN_M) & (dist[best] <= NEIGHBOR_MAX_M)
            ok_b &= np.abs(side[best]) >= 0.8 * dist[best]
            best = best[ok_b]
            for name, sel in (("left", side[best] > 0), ("right", side[best] < 0)):
                if sel.any():
                    pick = best[sel][np.argmin(dist[best[sel]])]
                    j = int(own[pick])
                    votes[name][j] = votes[name].get(j, 0) + 1
        need = 2 if len(stations) >= 2 else 1
        for name in ("left", "right"):
            if getattr(ln, f"{name}_neighbor") is None and votes[name]:
                j, count = max(votes[name].items(), key=lambda kv: kv[1])
                if count >= need:
                    setattr(ln, f"{name}_neighbor", lanes[j].lane_id)


# ---------------------------------------------------------------------------------------------
# assembly


def _direction_at(pts: np.ndarray, k: int) -> float:
    d = pts[min(k + 1, len(pts) - 1)] - pts[max(k - 1, 0)]
    return float(np.arctan2(d[1], d[0]))


def _same_direction(a: LaneSpec, b: LaneSpec) -> bool:
    """True when lane ``b`` runs within 60 degrees of ``a``'s direction where they are closest."""
    if len(a.center) < 2 or len(b.center) < 2:
        return False
    _, dist = project_points(a.center, b.center)
    k = int(np.argmin(dist))
    j = int(np.argmin(np.linalg.norm(b.center - a.center[k], axis=1)))
    return bool(_angle_diff(_direction_at(a.center, k), _direction_at(b.center, j)) <= np.pi / 3)


def build_map(map_id: str, lanes: list[LaneSpec], areas: list[AreaSpec] | None = None) -> MapData:
    """Assemble and validate a :class:`MapData` (see the module docstring)."""
    areas = areas or []
    lanes = [ln for ln in lanes if len(dedupe(ln.center)) >= 2]
    if not lanes:
        raise ValueError(f"map {map_id!r}: no lane with at least 2 distinct points")
    index: dict[str, int] = {}
    for i, ln in enumerate(lanes):
        if ln.lane_id in index:
            raise ValueError(f"map {map_id!r}: duplicate lane id {ln.lane_id!r}")
        index[ln.lane_id] = i
    n = len(lanes)
    succ: list[set[int]] = [set() for _ in range(n)]
    pred: list[set[int]] = [set() for _ in range(n)]
    for i, ln in enumerate(lanes):
        for s in ln.successors:
            j = index.get(str(s))
            if j is not None and j != i:
                succ[i].add(j)
                pred[j].add(i)
        for p in ln.predecessors:
            j = index.get(str(p))
            if j is not None and j != i:
                pred[i].add(j)
                succ[j].add(i)
    left = np.full(n, -1, np.int32)
    right = np.full(n, -1, np.int32)
    for i, ln in enumerate(lanes):
        for arr, nb in ((left, ln.left_neighbor), (right, ln.right_neighbor)):
            j = index.get(str(nb)) if nb is not None else None
            if j is not None and j != i and _same_direction(ln, lanes[j]):
                arr[i] = j
    for ln in lanes:
        if not (len(ln.center) == len(ln.left) == len(ln.right)):
            raise ValueError(
                f"map {map_id!r}: lane {ln.lane_id!r} has {len(ln.center)} centre, {len(ln.left)} left "
                f"and {len(ln.right)} right points; expected equal counts"
            )
    center = Ragged.from_list([ln.center[:, :2] for ln in lanes], np.float64, width=2)
    areas = [a for a in areas if len(dedupe(a.polygon)) >= 3]
    m = MapData(
        map_id=map_id,
        lane_ids=np.array([ln.lane_id for ln in lanes], dtype=str),
        centerline=center,
        left_boundary=Ragged(
            np.concatenate([ln.left[:, :2] for ln in lanes]).astype(np.float64), center.offsets
        ),
        right_boundary=Ragged(
            np.concatenate([ln.right[:, :2] for ln in lanes]).astype(np.float64), center.offsets
        ),
        kind=np.array([int(ln.kind) for ln in lanes], np.int8),
        speed_limit=np.array([ln.speed_limit for ln in lanes], np.float32),
        successors=Ragged.from_list([np.array(sorted(s), np.int32) for s in succ], np.int32),
        predecessors=Ragged.from_list([np.array(sorted(p), np.int32) for p in pred], np.int32),
        left_neighbor=left,
        right_neighbor=right,
        area_ids=np.array([a.area_id for a in areas], dtype=str) if areas else np.zeros(0, dtype="<U1"),
        area_kind=np.array([int(a.kind) for a in areas], np.int8),
        area_polygons=Ragged.from_list([dedupe(a.polygon) for a in areas], np.float64, width=2),
    )
    m.validate()
    return m
