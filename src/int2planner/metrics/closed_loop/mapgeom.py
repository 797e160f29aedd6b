"""Map geometry for the metrics: lane polygons, the drivable area and lane lookups (shapely)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import shapely

from int2planner.geometry import angle_diff
from int2planner.scenario.containers import MapData
from int2planner.scenario.types import AreaKind, LaneKind

_CACHE: dict[int, MapGeometry] = {}


def map_geometry(m: MapData) -> MapGeometry:
    """The (cached) :class:`MapGeometry` of a map object."""
    key = id(m)
    g = _CACHE.get(key)
    if g is None or g.map is not m:
        if len(_CACHE) > 8:
            _CACHE.clear()
        g = _CACHE[key] = MapGeometry(m)
    return g


@dataclass(frozen=True, eq=False)
class MapGeometry:
    """Shapely views of a :class:`MapData`, built lazily once per map.

    Drivable lanes are the lanes and junction connectors; a lane's polygon is its left boundary
    followed by its reversed right boundary. The drivable area is the union of the drivable lane
    polygons and the junction (and drivable) area polygons.
    """

    map: MapData

    @cached_property
    def drivable_lanes(self) -> np.ndarray:
        """(D,) indices of the drivable lanes."""
        return np.flatnonzero(np.isin(self.map.kind, [LaneKind.LANE, LaneKind.CONNECTOR]))

    @cached_property
    def lane_polygons(self) -> np.ndarray:
        """(D,) shapely polygons of the drivable lanes (:func:`lane_polygon`)."""
        m = self.map
        polys = [lane_polygon(m.left_boundary[i], m.right_boundary[i]) for i in self.drivable_lanes]
        return np.array(polys, dtype=object)

    @cached_property
    def lane_tree(self) -> shapely.STRtree:
        return shapely.STRtree(self.lane_polygons)

    @cached_property
    def junctions(self) -> shapely.Geometry:
        keep = np.isin(self.map.area_kind, [AreaKind.JUNCTION])
        return self._areas(keep)

    def _areas(self, keep: np.ndarray) -> shapely.Geometry:
        polys = []
        for i in np.flatnonzero(keep):
            p = shapely.Polygon(self.map.area_polygons[int(i)])
            polys.append(p if p.is_valid else shapely.make_valid(p).buffer(0))
        return shapely.union_all(polys) if polys else shapely.Polygon()

    @cached_property
    def drivable_area(self) -> shapely.Geometry:
        areas = self._areas(np.isin(self.map.area_kind, [AreaKind.JUNCTION, AreaKind.DRIVABLE]))
        area = shapely.union_all([*self.lane_polygons.tolist(), areas])
        shapely.prepare(area)
        return area

    @cached_property
    def centerlines(self) -> list[shapely.LineString]:
        """Centreline of every map lane (all kinds), by lane index."""
        return [shapely.LineString(self.map.centerline[i]) for i in range(self.map.num_lanes)]

    def distance_outside(self, points: np.ndarray) -> np.ndarray:
        """(...,) distance [m] of ``points`` (..., 2) from the drivable area (0 inside)."""
        pts = shapely.points(points.reshape(-1, 2))
        return shapely.distance(self.drivable_area, pts).reshape(points.shape[:-1])

    def in_junction(self, points: np.ndarray) -> np.ndarray:
        """(...,) bool, points (..., 2) inside a junction area."""
        pts = shapely.points(points.reshape(-1, 2))
        return shapely.intersects(self.junctions, pts).reshape(points.shape[:-1])

    def lanes_containing(self, points: np.ndarray) -> list[set[int]]:
        """For each of the points (P, 2), the set of drivable lane indices whose polygon holds it."""
        pts = shapely.points(points.reshape(-1, 2))
        hit_pt, hit_lane = self.lane_tree.query(pts, predicate="intersects")
        out: list[set[int]] = [set() for _ in range(len(pts))]
        lanes = self.drivable_lanes[hit_lane]
        for p, lane in zip(hit_pt.tolist(), lanes.tolist()):
            out[p].add(int(lane))
        return out

    def lane_heading_at(self, lane: int, point: np.ndarray) -> float:
        """Direction [rad] of ``lane``'s centreline at the point nearest ``point`` (2,)."""
        line = self.centerlines[lane]
        s = line.project(shapely.Point(point))
        a = line.interpolate(max(s - 0.5, 0.0))
        b = line.interpolate(min(s + 0.5, line.length))
        return float(np.arctan2(b.y - a.y, b.x - a.x))

    def station(self, lane: int, point: np.ndarray) -> float:
        """Arc length [m] along ``lane``'s centreline of the point nearest ``point`` (2,)."""
        return float(self.centerlines[lane].project(shapely.Point(point)))

    def connected(self, a: int, b: int) -> bool:
        """Whether lane ``b`` is a successor or predecessor of lane ``a``."""
        m = self.map
        return b in m.successors[a] or b in m.predecessors[a]


def lane_polygon(left: np.ndarray, right: np.ndarray) -> shapely.Geometry:
    """A lane's area from its boundaries (P, 2) and (Q, 2): the ring left + reversed right.

    Where that ring crosses itself (a turn tighter than half the lane's width folds the inner
    boundary over, as on some OpenStreetMap junction connectors), repairing the ring alone drops
    part of the lane, centreline included; then the lane is also the union of the quadrilaterals
    between consecutive boundary points (their convex hulls), which always cover the centreline.
    """
    ring = np.concatenate([left, right[::-1]])
    p = shapely.Polygon(ring)
    if p.is_valid:
        return p
    p = shapely.make_valid(p).buffer(0)
    if len(left) != len(right):
        return p
    quads = np.stack([left[:-1], left[1:], right[1:], right[:-1]], axis=1)  # (P-1, 4, 2)
    hulls = shapely.convex_hull(shapely.multipoints(quads))
    return shapely.union_all([p, *hulls.tolist()])


def driven_lanes(geom: MapGeometry, xy: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """(F,) the lane a vehicle at centres ``xy`` (F, 2) with ``heading`` (F,) is on at each frame
    (-1 if none): among the drivable lanes holding the centre, the previous frame's lane if still
    one of them, otherwise the one whose direction is closest to the heading."""
    sets = geom.lanes_containing(xy)
    out = np.full(len(xy), -1, np.int64)
    prev = -1
    for f, cand in enumerate(sets):
        if not cand:
            prev = -1
            continue
        if prev in cand:
            out[f] = prev
            continue
        if len(cand) == 1:
            best = next(iter(cand))
        else:
            diffs = {c: abs(angle_diff(geom.lane_heading_at(c, xy[f]), heading[f])) for c in cand}
            best = min(sorted(diffs), key=lambda c: diffs[c])
        out[f] = prev = best
    return out


def in_single_or_connected_lanes(geom: MapGeometry, corners: np.ndarray) -> np.ndarray:
    """(F,) bool: the ego's four corners (F, 4, 2) lie in one common lane, or the front corners
    share a lane connected to one the rear corners share (nuPlan's "common or connected route
    objects"); False when any corner is outside every drivable lane (e.g. mid lane change)."""
    from int2planner.geometry import Corner

    f = corners.shape[0]
    sets = geom.lanes_containing(corners.reshape(-1, 2))
    out = np.zeros(f, bool)
    for i in range(f):
        s = sets[4 * i : 4 * i + 4]
        if any(not x for x in s):
            continue
        if set.intersection(*s):
            out[i] = True
            continue
        front = s[Corner.FRONT_LEFT] & s[Corner.FRONT_RIGHT]
        rear = s[Corner.REAR_LEFT] & s[Corner.REAR_RIGHT]
        out[i] = any(geom.connected(r, fr) for r in rear for fr in front)
    return out
