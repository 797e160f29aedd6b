"""Routing on a map's lane graph: shortest lane sequences, secondary routes, lane matching.

The graph's nodes are the drivable lanes (lanes and junction connectors). Edges are
successor links (cost: the length of the lane entered) and lane changes to a same-direction
neighbour (cost: the neighbour's length plus a penalty). Shortest paths use scipy's Dijkstra.
Shared by the SUMO generator and the real-data adapters, so both give routes of one meaning.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from int2planner.geometry import angle_diff
from int2planner.scenario.containers import MapData, Ragged
from int2planner.scenario.types import LaneKind

LANE_CHANGE_PENALTY_M = 10.0


@dataclass(frozen=True)
class LaneGraph:
    """A routing view of a :class:`MapData` (built once per map)."""

    map: MapData

    @cached_property
    def drivable(self) -> np.ndarray:
        """(L,) bool, lanes a vehicle may drive on."""
        return np.isin(self.map.kind, [LaneKind.LANE, LaneKind.CONNECTOR])

    def _matrix(self, lane_cost: np.ndarray, lane_change_penalty: float) -> csr_matrix:
        m = self.map
        n = m.num_lanes
        src = m.successors.item_index
        dst = m.successors.values
        keep = self.drivable[src] & self.drivable[dst]
        rows = [src[keep]]
        cols = [dst[keep]]
        costs = [lane_cost[dst[keep]]]
        for nb in (m.left_neighbor, m.right_neighbor):
            i = np.flatnonzero((nb >= 0) & self.drivable)
            j = nb[i]
            ok = self.drivable[j]
            rows.append(i[ok])
            cols.append(j[ok])
            costs.append(lane_cost[j[ok]] * 0.5 + lane_change_penalty)
        r, c, w = np.concatenate(rows), np.concatenate(cols), np.concatenate(costs)
        w = np.maximum(w, 1e-3)  # scipy treats explicit zeros as missing edges
        return csr_matrix((w, (r, c)), shape=(n, n))

    @cached_property
    def _default_matrix(self) -> csr_matrix:
        return self._matrix(np.maximum(self.map.lane_length, 0.1), LANE_CHANGE_PENALTY_M)

    def shortest_path(
        self,
        start: int,
        goals: np.ndarray | list[int],
        lane_cost: np.ndarray | None = None,
        lane_change_penalty: float = LANE_CHANGE_PENALTY_M,
    ) -> list[int]:
        """Lane indices from ``start`` to the nearest of ``goals`` (both included); [] if none."""
        goals = np.asarray(goals, dtype=np.int64)
        if goals.size == 0:
            return []
        if lane_cost is None and lane_change_penalty == LANE_CHANGE_PENALTY_M:
            graph = self._default_matrix
        else:
            cost = np.maximum(self.map.lane_length, 0.1) if lane_cost is None else lane_cost
            graph = self._matrix(cost, lane_change_penalty)
        dist, pred = dijkstra(graph, indices=start, return_predecessors=True)
        reach = goals[np.isfinite(dist[goals])]
        if reach.size == 0:
            return []
        node = int(reach[np.argmin(dist[reach])])
        path = [node]
        while node != start:
            node = int(pred[node])
            if node < 0:
                return []
            path.append(node)
        return path[::-1]

    def forward(self, start: int, max_length_m: float, prefer: set[int] | None = None) -> list[int]:
        """Follow successors from ``start`` for ``max_length_m``, preferring lanes in ``prefer``
        and otherwise the straightest successor."""
        m = self.map
        seq = [start]
        length = float(m.lane_length[start])
        seen = {start}
        while length < max_length_m:
            succ = [int(s) for s in m.successors[seq[-1]] if self.drivable[s] and s not in seen]
            if not succ:
                break
            pick = [s for s in succ if prefer and s in prefer]
            nxt = pick[0] if pick else min(succ, key=lambda s: abs(self._turn(seq[-1], s)))
            seq.append(nxt)
            seen.add(nxt)
            length += float(m.lane_length[nxt])
        return seq

    def _turn(self, a: int, b: int) -> float:
        pa, pb = self.map.centerline[a], self.map.centerline[b]
        ha = np.arctan2(*(pa[-1] - pa[-2])[::-1])
        hb = np.arctan2(*(pb[-1] - pb[0])[::-1]) if len(pb) > 1 else ha
        return float(angle_diff(hb, ha))

    def secondary_routes(
        self,
        primary: list[int],
        goals: np.ndarray | list[int],
        max_length_m: float = 300.0,
        num_alternatives: int = 2,
    ) -> list[list[int]]:
        """Secondary routes for a primary route (the paper's Fig. 2).

        1. parallel lanes: from each same-direction neighbour of the primary's first lanes, the
           route that keeps that lane (lane changes strongly penalised) towards the goals, or
           else just follows it forward;
        2. alternatives: shortest paths from the start after the lanes already used are made
           three times as expensive (the penalty method for diverse paths), kept when at least
           30% of their length is new.

        All are cut to ``max_length_m``; duplicates of the primary or of each other are dropped.
        """
        m = self.map
        length = m.lane_length
        out: list[list[int]] = []
        seen = {tuple(cut_route(m, primary, max_length_m))}
        used = set(primary)
        starts: list[int] = []
        for first in primary[:2]:
            for nb_arr in (m.left_neighbor, m.right_neighbor):
                nb = int(nb_arr[first])
                while nb >= 0 and nb not in primary and nb not in starts and self.drivable[nb]:
                    starts.append(nb)
                    nb = int(nb_arr[nb])
        for s in starts:
            path = self.shortest_path(s, goals, lane_change_penalty=200.0)
            if not path:
                path = self.forward(s, max_length_m)
            path = cut_route(m, path, max_length_m)
            if tuple(path) not in seen:
                seen.add(tuple(path))
                out.append(path)
                used.update(path)
        cost = np.maximum(length, 0.1).copy()
        penalised = set(primary)
        for _ in range(num_alternatives):
            cost[list(penalised)] *= 3.0
            path = self.shortest_path(primary[0], goals, lane_cost=cost)
            if not path:
                break
            path = cut_route(m, path, max_length_m)
            new_len = sum(length[i] for i in path if i not in used)
            total = max(sum(length[i] for i in path), 1e-6)
            penalised = set(path)
            if new_len / total >= 0.3 and tuple(path) not in seen:
                seen.add(tuple(path))
                out.append(path)
                used.update(path)
        return out


def cut_route(m: MapData, lanes: list[int], max_length_m: float) -> list[int]:
    """The shortest prefix of ``lanes`` whose length reaches ``max_length_m``."""
    total = 0.0
    for k, lane in enumerate(lanes):
        total += float(m.lane_length[lane])
        if total >= max_length_m:
            return list(lanes[: k + 1])
    return list(lanes)


def _slice_polyline(pts: np.ndarray, f0: float, f1: float) -> np.ndarray:
    """The part of polyline ``pts`` (P, 2) between fractions ``f0`` <= ``f1`` of its length."""
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    total = max(float(s[-1]), 1e-9)
    a, b = f0 * total, f1 * total
    inner = pts[(s > a) & (s < b)]
    ends = np.stack([np.interp([a, b], s, pts[:, 0]), np.interp([a, b], s, pts[:, 1])], axis=1)
    return np.concatenate([ends[:1], inner, ends[1:]])


def route_polyline(
    m: MapData, lanes: list[int] | np.ndarray, return_owner: bool = False
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """(P, 2) the centrelines of ``lanes`` joined into one continuous polyline.

    Consecutive lanes are successors, or same-direction neighbours (a lane change): then the
    polyline leaves the first lane halfway along it and joins the neighbour at the same fraction,
    instead of jumping back to the neighbour's start. With ``return_owner``, also the (P,) lane
    index of each point.
    """
    lanes = [int(i) for i in lanes]
    if not lanes:
        empty = np.zeros((0, 2))
        return (empty, np.zeros(0, np.int64)) if return_owner else empty
    parts: list[np.ndarray] = []
    owners: list[np.ndarray] = []
    start = 0.0
    for k, lane in enumerate(lanes):
        nxt = lanes[k + 1] if k + 1 < len(lanes) else None
        change = nxt is not None and nxt in (int(m.left_neighbor[lane]), int(m.right_neighbor[lane]))
        end = max(start, 0.5) if change else 1.0
        piece = _slice_polyline(m.centerline[lane], start, end)
        parts.append(piece)
        owners.append(np.full(len(piece), lane, np.int64))
        start = end if change else 0.0
    pts = np.concatenate(parts)
    owner = np.concatenate(owners)
    keep = np.ones(len(pts), bool)
    keep[1:] = np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-6
    return (pts[keep], owner[keep]) if return_owner else pts[keep]


def nearest_lanes(
    m: MapData,
    xy: np.ndarray,
    heading: float | None = None,
    candidates: np.ndarray | None = None,
    max_heading_diff: float = np.pi / 3,
) -> tuple[np.ndarray, np.ndarray]:
    """Lanes ordered by distance from point ``xy`` (2,) [m].

    Only ``candidates`` (default: drivable lanes) whose direction at the nearest point is within
    ``max_heading_diff`` of ``heading`` (if given) are considered. Returns (lane indices (k,),
    distances (k,) [m]), nearest first.
    """
    if candidates is None:
        candidates = np.flatnonzero(np.isin(m.kind, [LaneKind.LANE, LaneKind.CONNECTOR]))
    pts = m.centerline.values
    owner = m.centerline.item_index
    seg_ok = owner[1:] == owner[:-1]
    a, b = pts[:-1][seg_ok], pts[1:][seg_ok]
    seg_owner = owner[1:][seg_ok]
    sel = np.isin(seg_owner, candidates)
    a, b, seg_owner = a[sel], b[sel], seg_owner[sel]
    if len(a) == 0:
        return np.zeros(0, np.int64), np.zeros(0)
    d = b - a
    t = np.clip(np.einsum("ij,ij->i", xy - a, d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-12), 0, 1)
    proj = a + t[:, None] * d
    dist = np.linalg.norm(proj - xy, axis=1)
    if heading is not None:
        seg_h = np.arctan2(d[:, 1], d[:, 0])
        dh = np.abs(angle_diff(seg_h, heading))
        dist = np.where(dh <= max_heading_diff, dist, np.inf)
    best = np.full(m.num_lanes, np.inf)
    np.minimum.at(best, seg_owner, dist)
    order = np.argsort(best)
    order = order[np.isfinite(best[order])]
    return order, best[order]


def ragged_int(items: list[list[int]]) -> Ragged:
    return Ragged.from_list([np.asarray(x, np.int32) for x in items], np.int32)
