"""What the feature builder computes once per map or route and reuses at every step.

- :class:`MapIndex`: every lane of a map cut into pieces of ``polyline_length_m`` resampled to
  ``Np`` points, and a KD-tree of the pieces' centres, so that a step measures the distance to the
  ego only for the pieces the tree says may be in range;
- :class:`RouteGeometry`: one route's lanes joined into one polyline (points, arc lengths, lanes,
  unit tangents of its segments); :class:`RouteSet`: all of a route's lane sequences, their
  segments stacked so that one step projects the ego onto every one of them at once;
- :class:`IdentityCache`: a small LRU cache keyed on the identity of the objects a value was
  computed from (maps and routes are frozen containers; holding them keeps their ids from being
  reused while an entry lives).

Every function here computes what the per-step code computed before it was cached, with the same
floating-point operations, so the features are bit-identical (``tests/test_features.py``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np
from scipy.spatial import cKDTree

from int2planner.geometry import arc_length, to_frame
from int2planner.scenario.containers import MapData
from int2planner.scenario.lanegraph import route_polyline

V = TypeVar("V")

REACH_MARGIN_M = 1e-3  # added to the KD-tree radius, far above rounding in the centre distances


@dataclass(frozen=True)
class MapSegments:
    """Every lane of a map cut into pieces of ``polyline_length_m`` resampled to ``Np`` points
    (global frame): ``xy``/``direction`` (S, Np, 2), ``left_width``/``right_width`` (S, Np),
    ``lane`` (S,) int64."""

    xy: np.ndarray
    direction: np.ndarray
    left_width: np.ndarray
    right_width: np.ndarray
    lane: np.ndarray


def cut_points(length: float, piece_m: float, num_points: int) -> np.ndarray:
    """(n, Np) arc lengths of ``n`` pieces of at most ``piece_m`` covering [0, length]."""
    n = max(1, int(np.ceil(length / piece_m - 1e-6)))
    starts = np.arange(n) * piece_m
    ends = np.minimum(starts + piece_m, length)
    return starts[:, None] + (ends - starts)[:, None] * np.linspace(0.0, 1.0, num_points)[None]


def _row_cumsum(values: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Cumulative sums of ``values`` restarting at every ``offsets`` boundary, each row summed in
    order from its start (as ``np.cumsum`` of the row alone: bit-identical). Rows are padded into
    blocks of similar length so that one long row does not pad all the others."""
    lengths = np.diff(offsets)
    out = np.empty(len(values))
    order = np.argsort(lengths, kind="stable")
    lo = 0
    while lo < len(order):
        width = int(lengths[order[lo]])
        hi = int(np.searchsorted(lengths[order], 2 * max(width, 1), side="right"))
        rows = order[lo:hi]
        w = int(lengths[rows].max()) if len(rows) else 0
        if w > 0:
            col = np.arange(w)
            inside = col[None] < lengths[rows][:, None]
            idx = offsets[rows][:, None] + col[None]
            block = np.zeros((len(rows), w))
            block[inside] = values[idx[inside]]
            out[idx[inside]] = np.cumsum(block, axis=1)[inside]
        lo = hi
    return out


def _search_right(s: np.ndarray, start: np.ndarray, stop: np.ndarray, x: np.ndarray) -> np.ndarray:
    """For each query ``x[q]``: the number of ``s[start[q]:stop[q]]`` (sorted) that are <= it,
    plus ``start[q]`` (``np.searchsorted(..., side="right")`` per row, vectorised)."""
    lo, hi = start.copy(), stop.copy()
    while True:
        open_ = lo < hi
        if not open_.any():
            return lo
        mid = (lo + hi) >> 1
        right = open_ & (x >= s[np.minimum(mid, len(s) - 1)])
        lo = np.where(right, mid + 1, lo)
        hi = np.where(open_ & ~right, mid, hi)


def _interp_at(s: np.ndarray, y: np.ndarray, j: np.ndarray, last: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``np.interp`` of ``x`` within rows of ``(s, y)``: ``j`` the index of the last ``s <= x`` of
    the row (>= the row's start), ``last`` the row's last index; the arithmetic of numpy's own
    loop (the end value at and beyond the last point, the point's value on a point, else
    ``slope * (x - s[j]) + y[j]``)."""
    nxt = np.minimum(j + 1, last)
    with np.errstate(divide="ignore", invalid="ignore"):
        slope = (y[nxt] - y[j]) / (s[nxt] - s[j])
        inner = slope * (x - s[j]) + y[j]
    return np.where(x >= s[last], y[last], np.where(x == s[j], y[j], inner))


def segment_map(m: MapData, piece_m: float, num_points: int) -> MapSegments:
    """Every lane cut into pieces (vectorised over all lanes of the map).

    Per lane: points closer than 1e-6 m along the lane to the previous one are dropped, the lane's
    arc length is cut into pieces of at most ``piece_m`` (:func:`cut_points`), positions and
    widths are interpolated at ``num_points`` arc lengths per piece, directions are the unit
    tangent of the segment each lies on. A lane left with one point (no direction) becomes two
    coincident points 1e-6 m apart along its arc length.
    """
    pts = m.centerline.values
    off = m.centerline.offsets.astype(np.int64)
    n_lanes = m.num_lanes
    counts = np.diff(off)
    if np.any(counts == 0):
        raise ValueError("map.centerline: a lane without points")
    lane_of = m.centerline.item_index
    first = np.zeros(len(pts), bool)
    first[off[:-1]] = True
    step = np.zeros(len(pts))
    if len(pts) > 1:
        step[1:] = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    # arc_length per lane: s[0] = 0, s[1:] = cumsum of the lane's segment lengths
    seg_off = np.zeros(n_lanes + 1, np.int64)
    np.cumsum(counts - 1, out=seg_off[1:])
    inner = ~first
    s = np.zeros(len(pts))
    s[inner] = _row_cumsum(step[inner], seg_off)
    # a point is kept when it lies more than 1e-6 m along the lane after the previous point
    keep = first.copy()
    keep[1:] |= inner[1:] & (np.diff(s) > 1e-6)
    kp, ks, kl = pts[keep], s[keep], lane_of[keep]
    left = np.linalg.norm(m.left_boundary.values[keep] - kp, axis=1)
    right = np.linalg.norm(m.right_boundary.values[keep] - kp, axis=1)
    count = np.bincount(kl, minlength=n_lanes)
    koff = np.zeros(n_lanes + 1, np.int64)
    np.cumsum(count, out=koff[1:])
    bad = np.flatnonzero(count < 2)
    if len(bad):  # degenerate lanes: two points [p0, p0] at arc lengths [0, 1e-6]
        rows: list[int] = []
        for i in range(n_lanes):
            rows.extend([koff[i]] * 2 if count[i] < 2 else range(koff[i], koff[i + 1]))
        rows_a = np.asarray(rows, np.int64)
        kp, left, right, kl = kp[rows_a], left[rows_a], right[rows_a], kl[rows_a]
        ks = ks[rows_a].copy()
        count = np.where(count < 2, 2, count)
        koff = np.zeros(n_lanes + 1, np.int64)
        np.cumsum(count, out=koff[1:])
        ks[koff[bad]] = 0.0
        ks[koff[bad] + 1] = 1e-6
    length = ks[koff[1:] - 1]
    n_pieces = np.maximum(1, np.ceil(length / piece_m - 1e-6).astype(np.int64))
    piece_lane = np.repeat(np.arange(n_lanes), n_pieces)
    pstart = np.zeros(n_lanes + 1, np.int64)
    np.cumsum(n_pieces, out=pstart[1:])
    k = np.arange(len(piece_lane)) - pstart[piece_lane]
    starts = k * piece_m
    ends = np.minimum(starts + piece_m, length[piece_lane])
    at = starts[:, None] + (ends - starts)[:, None] * np.linspace(0.0, 1.0, num_points)[None]
    q_lane = np.repeat(piece_lane, num_points)
    x = at.reshape(-1)
    lo, last = koff[q_lane], koff[q_lane + 1] - 1
    j = np.maximum(_search_right(ks, lo, last + 1, x) - 1, lo)
    xy = np.stack([_interp_at(ks, kp[:, 0], j, last, x), _interp_at(ks, kp[:, 1], j, last, x)], axis=-1)
    seg = np.diff(kp, axis=0)  # row r: kept point r -> r + 1 (crosses lanes at lane ends: unused)
    unit = seg / np.maximum(np.linalg.norm(seg, axis=1, keepdims=True), 1e-9)
    k_seg = np.clip(j, lo, last - 1)  # tangent_at: the segment of the last point <= x, clamped
    shape = (len(piece_lane), num_points)
    return MapSegments(
        xy=xy.reshape((*shape, 2)),
        direction=unit[k_seg].reshape((*shape, 2)),
        left_width=_interp_at(ks, left, j, last, x).reshape(shape),
        right_width=_interp_at(ks, right, j, last, x).reshape(shape),
        lane=piece_lane.astype(np.int64),
    )


@dataclass(frozen=True)
class MapIndex:
    """A map's pieces and a KD-tree of their centres (the mean of each piece's points);
    ``reach`` [m] bounds the distance from any piece's centre to its points."""

    segments: MapSegments
    tree: cKDTree
    reach: float

    @staticmethod
    def build(m: MapData, piece_m: float, num_points: int) -> MapIndex:
        seg = segment_map(m, piece_m, num_points)
        centre = seg.xy.mean(axis=1)
        reach = float(np.linalg.norm(seg.xy - centre[:, None], axis=-1).max()) if len(centre) else 0.0
        return MapIndex(seg, cKDTree(centre), reach)

    def within(self, xy: np.ndarray, range_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Pieces with a point within ``range_m`` of ``xy`` (2,): (indices ascending (n,), their
        distance (n,) [m], the nearest of their points) -- those of
        ``norm(xy_all - xy).min(axis=1) <= range_m`` over all pieces, with the same values."""
        cand = self.tree.query_ball_point(xy, range_m + self.reach + REACH_MARGIN_M, return_sorted=True)
        cand = np.asarray(cand, dtype=np.int64)
        d = np.linalg.norm(self.segments.xy[cand] - xy, axis=-1).min(axis=1)
        ok = d <= range_m
        return cand[ok], d[ok]


@dataclass(frozen=True)
class RouteGeometry:
    """One route's lanes joined (lane changes cross over halfway, see
    :func:`int2planner.scenario.lanegraph.route_polyline`): ``points`` (P, 2), arc lengths ``s``
    (P,), ``owner`` (P,) the lane of each point's incoming segment, ``unit`` (P - 1, 2) the unit
    tangents of the segments (:func:`int2planner.geometry.tangent_at`)."""

    points: np.ndarray
    s: np.ndarray
    owner: np.ndarray
    unit: np.ndarray

    @staticmethod
    def build(m: MapData, lanes: np.ndarray) -> RouteGeometry:
        pts, owner = route_polyline(m, lanes, return_owner=True)
        if len(pts) < 2:
            pts = np.concatenate([pts, pts + 1e-3])
            owner = np.concatenate([owner, owner])
        seg = np.diff(pts, axis=0)
        unit = seg / np.maximum(np.linalg.norm(seg, axis=1, keepdims=True), 1e-9)
        return RouteGeometry(points=pts, s=arc_length(pts), owner=owner, unit=unit)

    def tangent_at(self, at: np.ndarray) -> np.ndarray:
        """(..., 2) unit tangents at arc lengths ``at`` (...,), as :func:`tangent_at`."""
        k = np.clip(np.searchsorted(self.s, at.reshape(-1), side="right") - 1, 0, len(self.unit) - 1)
        return self.unit[k].reshape((*at.shape, 2))


@dataclass(frozen=True)
class RouteSet:
    """The non-empty lane sequences of a route, primary first, joined (:class:`RouteGeometry`),
    with their segments stacked so that one step projects the ego onto all of them at once.

    ``offsets`` (R + 1,) of the routes' points in ``points`` (sum P, 2);
    per segment (sum (P - 1)): start ``a``, vector ``d``, squared length ``dd`` (at least 1e-12),
    arc length of the start ``s_start``, route ``seg_route``; ``seg_offsets`` (R + 1,).
    """

    routes: list[RouteGeometry]
    points: np.ndarray
    offsets: np.ndarray
    a: np.ndarray
    d: np.ndarray
    dd: np.ndarray
    s_start: np.ndarray
    seg_route: np.ndarray
    seg_offsets: np.ndarray

    @staticmethod
    def build(m: MapData, lane_sequences: list[np.ndarray]) -> RouteSet:
        seqs = [np.asarray(r) for r in lane_sequences]
        seqs = [r for r in seqs if len(r)]
        routes = [RouteGeometry.build(m, lanes) for lanes in seqs]
        n = len(routes)
        offsets = np.zeros(n + 1, np.int64)
        seg_offsets = np.zeros(n + 1, np.int64)
        np.cumsum([len(g.points) for g in routes], out=offsets[1:])
        np.cumsum([len(g.points) - 1 for g in routes], out=seg_offsets[1:])
        cat = lambda xs, shape: np.concatenate(xs) if xs else np.zeros(shape)  # noqa: E731
        a = cat([g.points[:-1] for g in routes], (0, 2))
        d = cat([g.points[1:] - g.points[:-1] for g in routes], (0, 2))
        return RouteSet(
            routes=routes,
            points=cat([g.points for g in routes], (0, 2)),
            offsets=offsets,
            a=a,
            d=d,
            dd=np.maximum(np.einsum("ij,ij->i", d, d), 1e-12),
            s_start=cat([g.s[:-1] for g in routes], (0,)),
            seg_route=np.repeat(np.arange(n), np.diff(seg_offsets)),
            seg_offsets=seg_offsets,
        )

    def project(self, xy: np.ndarray) -> np.ndarray:
        """(R,) arc length [m] of the nearest point of each route to ``xy`` (2,): what
        :func:`int2planner.geometry.project_to_polyline` returns per route, bit for bit (the
        first nearest segment of each route)."""
        if not self.routes:
            return np.zeros(0)
        t = np.clip(np.einsum("ij,ij->i", xy - self.a, self.d) / self.dd, 0.0, 1.0)
        proj = self.a + t[:, None] * self.d
        dist = np.linalg.norm(proj - xy, axis=1)
        best = np.minimum.reduceat(dist, self.seg_offsets[:-1])
        at_best = np.flatnonzero(dist == best[self.seg_route])
        k = at_best[np.searchsorted(self.seg_route[at_best], np.arange(len(self.routes)))]
        return self.s_start[k] + t[k] * np.sqrt(self.dd[k])

    def points_in(self, origin: np.ndarray) -> list[np.ndarray]:
        """Each route's points in the frame of ``origin`` (3,) (one transform for all)."""
        local = to_frame(self.points, origin)
        return [local[lo:hi] for lo, hi in zip(self.offsets[:-1], self.offsets[1:])]


class IdentityCache(Generic[V]):
    """At most ``size`` values, each keyed on the identity of a tuple of objects, least recently
    used dropped first. Entries hold their key objects: an id is not reused while they live."""

    def __init__(self, size: int):
        self.size = size
        self._entries: dict[tuple[int, ...], tuple[tuple[object, ...], V]] = {}

    def get(self, keys: tuple[object, ...], make: Callable[[], V]) -> V:
        k = tuple(id(o) for o in keys)
        hit = self._entries.pop(k, None)
        if hit is not None and all(a is b for a, b in zip(hit[0], keys)):
            self._entries[k] = hit  # most recently used last
            return hit[1]
        value = make()
        while len(self._entries) >= self.size:
            self._entries.pop(next(iter(self._entries)))
        self._entries[k] = (keys, value)
        return value

    def __len__(self) -> int:
        return len(self._entries)

    def __getstate__(self) -> dict:
        return {"size": self.size, "_entries": {}}  # ids mean nothing in another process

    def clear(self) -> None:
        self._entries.clear()


__all__ = [
    "IdentityCache",
    "MapIndex",
    "MapSegments",
    "RouteGeometry",
    "RouteSet",
    "cut_points",
    "segment_map",
]
