"""Map matching: which lanes a logged trajectory drove along, and the route that follows from it.

:func:`match_trajectory` is a small hidden-Markov map matcher (Newson & Krumm style): at each
sample of the trajectory the candidate states are the drivable lanes near it whose direction
agrees with the heading; a candidate costs its squared distance and heading error, and moving
from one lane to another costs by how the lane graph links them (the same lane < a successor <
a lane change < two hops; anything else is a "break" that costs much but keeps the matcher
going on maps with missing links). Viterbi picks the cheapest sequence.

:func:`recover_route` turns a matched sequence into a :class:`Route`: consecutive matched lanes
are joined through the lane graph, the route goes on past the end of the log along the
straightest successors until it is :data:`ROUTE_LENGTH_M` long (so that route intention points
every 4 m have road to sit on), the destination is the last logged position projected on its
lane, and the secondary routes come from :meth:`LaneGraph.secondary_routes`. Shared by the
real-data adapters and usable for any logged trajectory (e.g. a SUMO ego's).
"""

from __future__ import annotations

import numpy as np

from int2planner.geometry import angle_diff
from int2planner.scenario.containers import MapData, Ragged, Route
from int2planner.scenario.lanegraph import LaneGraph, cut_route, ragged_int

ROUTE_LENGTH_M = 300.0
SIGMA_DIST_M = 1.5
SIGMA_HEADING_RAD = 0.4
SEARCH_RADIUS_M = 6.0
MAX_HEADING_DIFF_RAD = np.pi / 3
MAX_CANDIDATES = 8
SAMPLE_SPACING_M = 1.0
COST_SUCCESSOR = 0.5
COST_LANE_CHANGE = 4.0
COST_TWO_HOPS = 6.0
COST_BREAK = 60.0


def _segments(m: MapData, lanes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Segments (start (K, 2), direction (K, 2), owner lane (K,)) of the given lanes."""
    pts = m.centerline.values
    owner = m.centerline.item_index
    ok = owner[1:] == owner[:-1]
    a, b, own = pts[:-1][ok], pts[1:][ok], owner[1:][ok]
    sel = np.isin(own, lanes)
    return a[sel], (b - a)[sel], own[sel]


def project_to_lanes(
    m: MapData, xy: np.ndarray, lanes: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Project each point of (n, 2) ``xy`` on each lane of ``lanes`` (k,).

    Returns (distance (n, k) [m], lane direction at the nearest point (n, k) [rad], projected
    point (n, k, 2) [m]); inf distance for a lane without segments.
    """
    a, d, own = _segments(m, lanes)
    n, k = len(xy), len(lanes)
    dist = np.full((n, k), np.inf)
    head = np.zeros((n, k))
    proj = np.zeros((n, k, 2))
    if len(a) == 0:
        return dist, head, proj
    col = np.searchsorted(lanes, own) if np.all(np.diff(lanes) > 0) else _index_of(lanes, own)
    dd = np.maximum(np.einsum("ij,ij->i", d, d), 1e-12)
    seg_h = np.arctan2(d[:, 1], d[:, 0])
    for i, p in enumerate(xy):
        t = np.clip(np.einsum("ij,ij->i", p - a, d) / dd, 0.0, 1.0)
        q = a + t[:, None] * d
        e = np.linalg.norm(q - p, axis=1)
        order = np.lexsort((e, col))  # per lane, nearest segment first
        first = np.ones(len(order), bool)
        first[1:] = col[order][1:] != col[order][:-1]
        best = order[first]
        dist[i, col[best]] = e[best]
        head[i, col[best]] = seg_h[best]
        proj[i, col[best]] = q[best]
    return dist, head, proj


def _index_of(lanes: np.ndarray, own: np.ndarray) -> np.ndarray:
    lookup = {int(v): i for i, v in enumerate(lanes.tolist())}
    return np.array([lookup[int(o)] for o in own], dtype=np.int64)


def _sample(xy: np.ndarray, heading: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points of the trajectory at least ``spacing`` apart (the first and the last always kept)."""
    keep = [0]
    for i in range(1, len(xy)):
        if np.linalg.norm(xy[i] - xy[keep[-1]]) >= spacing:
            keep.append(i)
    if keep[-1] != len(xy) - 1 and np.linalg.norm(xy[-1] - xy[keep[-1]]) > 1e-3:
        keep.append(len(xy) - 1)
    idx = np.asarray(keep)
    return xy[idx], heading[idx]


class _Links:
    """Transition costs between lanes from the graph's successor and neighbour links."""

    def __init__(self, m: MapData, drivable: np.ndarray):
        self.m = m
        self.drivable = drivable
        self._one: dict[int, dict[int, float]] = {}

    def one_hop(self, a: int) -> dict[int, float]:
        if a not in self._one:
            m = self.m
            hop: dict[int, float] = {}
            for s in m.successors[a].tolist():
                if self.drivable[s]:
                    hop[int(s)] = COST_SUCCESSOR
            for nb in (int(m.left_neighbor[a]), int(m.right_neighbor[a])):
                if nb >= 0 and self.drivable[nb]:
                    hop.setdefault(nb, COST_LANE_CHANGE)
            self._one[a] = hop
        return self._one[a]

    def cost(self, a: int, b: int) -> float:
        if a == b:
            return 0.0
        one = self.one_hop(a)
        if b in one:
            return one[b]
        for mid in one:
            if b in self.one_hop(mid):
                return COST_TWO_HOPS
        return COST_BREAK


def match_trajectory(
    graph: LaneGraph,
    xy: np.ndarray,
    heading: np.ndarray,
    spacing_m: float = SAMPLE_SPACING_M,
) -> list[int]:
    """Lane indices a trajectory (n, 2) [m] with headings (n,) [rad] drove along, in order.

    Consecutive duplicates are removed; the first lane is the one at ``xy[0]``. Raises
    ``ValueError`` when the map has no drivable lane.
    """
    m = graph.map
    drivable = np.flatnonzero(graph.drivable)
    if drivable.size == 0:
        raise ValueError(f"map {m.map_id!r}: no drivable lane to match the ego's route to")
    pts, hs = _sample(np.asarray(xy, np.float64), np.asarray(heading, np.float64), spacing_m)
    dist, lane_h, _ = project_to_lanes(m, pts, drivable)
    dh = np.abs(angle_diff(lane_h, hs[:, None]))
    emission = (dist / SIGMA_DIST_M) ** 2 + (dh / SIGMA_HEADING_RAD) ** 2
    cand_list: list[np.ndarray] = []
    for i in range(len(pts)):
        ok = (dist[i] <= SEARCH_RADIUS_M) & (dh[i] <= MAX_HEADING_DIFF_RAD)
        c = np.flatnonzero(ok)
        if c.size == 0:  # off the map or against every lane: the nearest lanes in any case
            c = np.flatnonzero(np.isfinite(emission[i]))
        c = c[np.argsort(emission[i, c])][:MAX_CANDIDATES]
        cand_list.append(c)
    links = _Links(m, graph.drivable)
    cost = emission[0, cand_list[0]]
    back: list[np.ndarray] = []
    for i in range(1, len(pts)):
        prev, cur = drivable[cand_list[i - 1]], drivable[cand_list[i]]
        trans = np.array([[links.cost(int(a), int(b)) for b in cur] for a in prev])
        total = cost[:, None] + trans  # (prev, cur)
        arg = np.argmin(total, axis=0)
        back.append(arg)
        cost = total[arg, np.arange(len(cur))] + emission[i, cand_list[i]]
    j = int(np.argmin(cost))
    seq = [int(drivable[cand_list[-1][j]])]
    for i in range(len(pts) - 1, 0, -1):
        j = int(back[i - 1][j])
        seq.append(int(drivable[cand_list[i - 1][j]]))
    seq.reverse()
    out: list[int] = []
    for lane in seq:
        if not out or out[-1] != lane:
            out.append(lane)
    return out


def connect(graph: LaneGraph, lanes: list[int]) -> list[int]:
    """Join consecutive lanes through the lane graph where they are not directly linked."""
    m = graph.map
    out: list[int] = lanes[:1]
    for b in lanes[1:]:
        a = out[-1]
        direct = b in m.successors[a].tolist() or b in (int(m.left_neighbor[a]), int(m.right_neighbor[a]))
        if not direct:
            path = graph.shortest_path(a, [b])
            if len(path) > 2:
                out.extend(p for p in path[1:-1] if p not in out)
        if b not in out:
            out.append(b)
    return out


def _direction(pts: np.ndarray, from_end: bool, span_m: float) -> float:
    """Direction [rad] of the first (or last) ``span_m`` of a polyline."""
    p = pts[::-1] if from_end else pts
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    k = int(min(max(np.searchsorted(s, span_m), 1), len(p) - 1))
    d = p[k] - p[0]
    if from_end:
        d = -d
    return float(np.arctan2(d[1], d[0]))


def entry_turn(m: MapData, a: int, b: int, span_m: float = 5.0) -> float:
    """Heading change [rad] from the last ``span_m`` of lane ``a`` to the first ``span_m`` of ``b``."""
    ha = _direction(m.centerline[a], True, span_m)
    hb = _direction(m.centerline[b], False, span_m)
    return float(angle_diff(hb, ha))


def extend_forward(graph: LaneGraph, route: list[int], length_m: float) -> list[int]:
    """``route`` continued along its straightest successors until it is ``length_m`` long."""
    m = graph.map
    out = list(route)
    total = float(m.lane_length[out].sum())
    seen = set(out)
    while total < length_m:
        succ = [int(s) for s in m.successors[out[-1]].tolist() if graph.drivable[s] and s not in seen]
        if not succ:
            break
        nxt = min(succ, key=lambda s: abs(entry_turn(m, out[-1], s)))
        out.append(nxt)
        seen.add(nxt)
        total += float(m.lane_length[nxt])
    return out


def _same_direction_chain(m: MapData, lane: int) -> list[int]:
    out = [lane]
    for nb_arr in (m.left_neighbor, m.right_neighbor):
        nb = int(nb_arr[lane])
        while nb >= 0 and nb not in out:
            out.append(nb)
            nb = int(nb_arr[nb])
    return out


def recover_route(
    graph: LaneGraph,
    xy: np.ndarray,
    heading: np.ndarray,
    length_m: float = ROUTE_LENGTH_M,
) -> Route:
    """The ego's :class:`Route` from its logged trajectory from t0 on: (n, 2) [m], (n,) [rad]."""
    m = graph.map
    matched = match_trajectory(graph, xy, heading)
    primary = connect(graph, matched)
    primary = extend_forward(graph, primary, length_m)
    last = matched[-1]
    _, _, proj = project_to_lanes(m, np.asarray(xy[-1:], np.float64), np.array([last]))
    destination = proj[0, 0].astype(np.float64)
    goals = _same_direction_chain(m, last)
    secondary = graph.secondary_routes(primary, goals, max_length_m=length_m)
    secondary = [cut_route(m, extend_forward(graph, s, length_m), length_m) for s in secondary if s]
    return Route(
        primary=np.asarray(primary, np.int32),
        secondary=ragged_int(secondary)
        if secondary
        else Ragged(np.zeros(0, np.int32), np.zeros(1, np.int64)),
        destination=destination,
    )
