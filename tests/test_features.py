"""Feature path: one path for recorded and live inputs, ego frame, named columns, intention points."""

from __future__ import annotations

import pickle
from dataclasses import fields, replace

import numpy as np
import pytest

from int2planner.features import (
    EGO_ROW,
    AgentFeature,
    EgoIntention,
    FeatureBuilder,
    FeatureConfig,
    IntentionPoints,
    MapFeature,
    PlannerFeatures,
    RouteFeature,
    collate,
    fit_intention_points,
    route_intention_points,
)
from int2planner.features.columns import LANE_KIND_COLUMN, MAP_TL_COLUMN, ROUTE_TL_COLUMN
from int2planner.features.intentions import RoutePath, agent_intentions_in_ego_frame, endpoints_in_own_frame
from int2planner.features.mapcache import segment_map
from int2planner.geometry import (
    arc_length,
    interp_polyline,
    project_to_polyline,
    rotate_to_frame,
    tangent_at,
    to_frame,
)
from int2planner.model import get_preset
from int2planner.planners import (
    PlannerInitialization,
    PlannerInput,
    planner_input_from_scenario,
)
from int2planner.scenario import AgentTracks, AgentType, LaneKind, TrafficLights, TrafficLightState
from int2planner.scenario.containers import MapData, Ragged, Route, Scenario
from int2planner.scenario.lanegraph import route_polyline
from int2planner.scenario.types import AgentState
from synthetic_scenes import make_map, make_scenario

TINY = get_preset("tiny").features


def _arc_path(radius: float, angle: float, s0: float = 0.0) -> RoutePath:
    t = np.linspace(0.0, angle, 400)
    pts = np.stack([radius * np.sin(t), radius * (1 - np.cos(t))], axis=1)  # a left turn from (0, 0)
    return RoutePath(points=pts, s=arc_length(pts), s0=s0)


def test_route_intention_points_are_4m_apart_along_a_curve_and_capped_at_64():
    radius = 50.0
    path = _arc_path(radius, np.deg2rad(300))  # ~262 m: more than 64 x 4 m
    pts, valid = route_intention_points([path], spacing_m=4.0, range_m=1000.0, max_points=64)
    assert valid.sum() == 64 and valid.all()
    chord = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    # consecutive points 4 m apart along the arc: chord = 2 R sin(4 / (2 R))
    np.testing.assert_allclose(chord, 2 * radius * np.sin(4.0 / (2 * radius)), rtol=1e-4)
    np.testing.assert_allclose(pts[0], [0.0, 0.0], atol=1e-9)  # starts at the ego's projection
    assert np.allclose(np.linalg.norm(pts - [0.0, radius], axis=1), radius, atol=1e-3)  # on the arc


def test_route_intention_points_start_at_projection_and_stop_at_range():
    path = _arc_path(50.0, np.deg2rad(90), s0=10.0)
    pts, valid = route_intention_points([path], spacing_m=4.0, range_m=40.0, max_points=64)
    assert valid.sum() == 11  # s0 + 0, 4, ..., 40
    s_of = [project_to_polyline(path.points, path.s, p)[0] for p in pts[valid]]
    np.testing.assert_allclose(s_of, 10.0 + 4.0 * np.arange(11), atol=1e-2)


def test_secondary_route_sharing_the_primary_prefix_adds_no_duplicates():
    primary = _arc_path(50.0, np.deg2rad(60))
    same = _arc_path(50.0, np.deg2rad(60))
    _, valid = route_intention_points([primary, same], 4.0, 40.0, 64)
    assert valid.sum() == 11


def test_recorded_and_live_inputs_give_identical_features():
    sc = make_scenario()
    builder = FeatureBuilder(TINY)
    recorded = builder.build_from_scenario(sc, t0=30)
    # A simulator's history buffer: the last 21 states, assembled by hand.
    a = sc.agents
    hist = AgentTracks(a.ids, a.types, a.length, a.width, a.states[:, 10:31].copy(), a.valid[:, 10:31].copy())
    lights = TrafficLights(sc.traffic_lights.lane_index, sc.traffic_lights.states[:, 30:31])
    live = builder.build(
        PlannerInitialization(sc.map, sc.route), PlannerInput(hist, sc.ego_index, lights, time_s=3.0)
    )
    for f in fields(PlannerFeatures):
        np.testing.assert_array_equal(getattr(recorded, f.name), getattr(live, f.name), err_msg=f.name)


def test_history_before_the_log_start_is_invalid():
    sc = make_scenario()
    pi = planner_input_from_scenario(sc, t0=5)
    assert pi.history.num_steps == 21
    assert not pi.history.valid[:, :15].any() and pi.history.valid[0, 15:].all()
    np.testing.assert_array_equal(pi.history.states[0, -1], sc.agents.states[0, 5])


def test_agent_features_are_ego_centric_with_named_columns():
    sc = make_scenario()
    f = FeatureBuilder(TINY).build_from_scenario(sc)
    assert f.agents.shape == (TINY.max_agents, 21, len(AgentFeature))
    ego_now = f.agents[EGO_ROW, -1]
    assert ego_now[AgentFeature.X] == pytest.approx(0, abs=1e-5)
    assert ego_now[AgentFeature.Y] == pytest.approx(0, abs=1e-5)
    assert ego_now[AgentFeature.COS_HEADING] == pytest.approx(1.0)
    assert ego_now[AgentFeature.VX] == pytest.approx(12.0, rel=1e-4)
    assert ego_now[AgentFeature.IS_EGO] == 1 and f.agents[1:, :, AgentFeature.IS_EGO].max() == 0
    assert ego_now[AgentFeature.LENGTH] == pytest.approx(4.8)
    assert f.agents[EGO_ROW, 0, AgentFeature.TIME] == pytest.approx(-2.0)
    # five agents, nearest first after the ego; the padded rows are empty
    assert f.agents_valid.tolist() == [True] * 5 + [False] * 3
    d = np.hypot(f.agent_pose[1:5, 0], f.agent_pose[1:5, 1])
    assert np.all(np.diff(d) >= 0)
    assert not f.agents[5:].any() and not f.agents_mask[5:].any()
    type_cols = [c for c in AgentFeature if c.name.startswith("TYPE_")]
    onehot = f.agents[:5, -1][:, type_cols]
    np.testing.assert_array_equal(onehot.sum(1), 1)
    ids = sc.agents.ids[f.agent_index[:5]]
    bus = int(np.flatnonzero(ids == "side")[0])
    assert f.agents[bus, -1, AgentFeature.TYPE_BUS] == 1 and f.agent_types[bus] == AgentType.BUS


def test_invalid_history_steps_are_masked_and_zero():
    sc = make_scenario()
    f = FeatureBuilder(TINY).build_from_scenario(sc, t0=22)  # window 2..22; the side car is invalid at 2..4
    row = int(np.flatnonzero(sc.agents.ids[np.maximum(f.agent_index, 0)] == "side")[0])
    assert f.agents_mask[row].tolist() == [False] * 3 + [True] * 18
    assert not f.agents[row, :3].any()


def test_map_polylines_in_range_with_kinds_and_lights():
    sc = make_scenario()
    cfg = replace(TINY, max_map_polylines=200, map_range_m=40.0)
    f = FeatureBuilder(cfg).build_from_scenario(sc)
    valid = f.map_mask.any(-1)
    pts = f.map_polylines[valid][..., [MapFeature.X, MapFeature.Y]]
    assert np.hypot(pts[..., 0], pts[..., 1]).min(axis=1).max() <= 40.0 + 1e-4
    kinds = [c for c in MapFeature if c.name.startswith("KIND_")]
    lights = [MapFeature.NO_TRAFFIC_LIGHT] + [c for c in MapFeature if c.name.startswith("TL_")]
    np.testing.assert_array_equal(f.map_polylines[valid][..., kinds].sum(-1), 1)
    np.testing.assert_array_equal(f.map_polylines[valid][..., lights].sum(-1), 1)
    # segments are at most 20 m long, resampled to polyline_points
    seg_len = np.linalg.norm(np.diff(pts, axis=1), axis=-1).sum(-1)
    assert seg_len.max() <= cfg.polyline_length_m + 1e-3
    crosswalk = f.map_polylines[valid][:, 0, MapFeature.KIND_CROSSWALK] == 1
    assert crosswalk.any()
    # the whole map is close with a larger range: the green connectors appear
    g = FeatureBuilder(replace(cfg, map_range_m=200.0)).build_from_scenario(sc)
    gv = g.map_mask.any(-1)
    assert (g.map_polylines[gv][:, 0, MapFeature.TL_GREEN] == 1).any()
    assert (g.map_polylines[gv][:, 0, MapFeature.KIND_CONNECTOR] == 1).any()
    assert len(LaneKind) == len(kinds) and len(TrafficLightState) + 1 == len(lights)


def test_route_polylines_and_intentions_follow_primary_and_secondary():
    sc = make_scenario()
    base = replace(TINY, num_ego_intentions=64, intention_range_m=100.0, max_route_polylines=32)
    f_all = FeatureBuilder(base).build_from_scenario(sc)
    f_pri = FeatureBuilder(replace(base, ego_intention=EgoIntention.ROUTE_PRIMARY)).build_from_scenario(sc)
    n_pri = int(f_pri.ego_intention_valid.sum())
    assert n_pri == 26  # 0, 4, ..., 100 m ahead
    assert f_all.ego_intention_valid.sum() > n_pri
    # the primary-only points lie on the primary route: first at the ego, later up the left turn
    np.testing.assert_allclose(f_pri.ego_intention[0], [0, 0], atol=1e-3)
    assert f_pri.ego_intention[n_pri - 1, 1] > 20.0  # 40 m into the left turn (radius 30 m)
    # route_all adds points on the parallel lane, 3.5 m to the left
    extra = f_all.ego_intention[f_all.ego_intention_valid][n_pri:]
    np.testing.assert_allclose(extra[:, 1], 3.5, atol=1e-3)
    rv = f_all.route_mask.any(-1)
    primary = f_all.route_polylines[rv][:, 0, RouteFeature.IS_PRIMARY] == 1
    assert primary.any() and (~primary).any()
    arc = f_all.route_polylines[rv][primary][..., RouteFeature.ARC_LENGTH]
    assert arc.min() == pytest.approx(-TINY.route_back_m, abs=1e-3)


def test_cluster_intention_for_the_ego_uses_the_fitted_points():
    pts = IntentionPoints.default(TINY.num_agent_modes, TINY.num_ego_intentions)
    f = FeatureBuilder(replace(TINY, ego_intention=EgoIntention.CLUSTER), pts).build_from_scenario(
        make_scenario()
    )
    np.testing.assert_allclose(f.ego_intention, pts.ego, atol=1e-6)
    assert f.ego_intention_valid.all()


def test_agent_cluster_points_move_into_the_ego_frame():
    pts = IntentionPoints.default(TINY.num_agent_modes, TINY.num_ego_intentions)
    f = FeatureBuilder(TINY, pts).build_from_scenario(make_scenario())
    for row in range(1, int(f.agents_valid.sum())):
        x, y, h = f.agent_pose[row]
        local = pts.agent[f.agent_types[row]]
        expect = np.stack(
            [
                x + np.cos(h) * local[:, 0] - np.sin(h) * local[:, 1],
                y + np.sin(h) * local[:, 0] + np.cos(h) * local[:, 1],
            ],
            1,
        )
        np.testing.assert_allclose(f.agent_intention[row], expect, atol=1e-4)


def test_kmeans_with_one_cluster_is_the_mean_endpoint(tmp_path):
    scenarios = [make_scenario(seed=s) for s in range(4)]
    pts, seen = fit_intention_points(scenarios, num_agent_modes=1, num_ego_modes=1, horizon_steps=80)
    ends = [endpoints_in_own_frame(sc, 80) for sc in scenarios]
    car = np.concatenate([p[(t == AgentType.CAR) & (np.arange(len(t)) != e)] for p, t, e in ends])
    np.testing.assert_allclose(pts.agent[AgentType.CAR, 0], car.mean(0), atol=1e-2)
    np.testing.assert_allclose(pts.agent[AgentType.STATIC, 0], [0, 0], atol=1e-2)
    ego = np.stack([p[e] for p, _, e in ends])
    np.testing.assert_allclose(pts.ego[0], ego.mean(0), atol=1e-2)
    assert seen["EGO"] == 4 and seen["CAR"] == 4
    pts.save(tmp_path / "points")
    back = IntentionPoints.load(tmp_path / "points")
    np.testing.assert_allclose(back.agent, pts.agent, atol=1e-5)


def test_collate_trims_padding_and_keeps_masks():
    sc = make_scenario()
    b = FeatureBuilder(TINY)
    s1, s2 = b.build_sample(sc), b.build_sample(sc, t0=90)
    f1, f2 = s1[0], s2[0]
    batch = collate([s1, s2])
    n = max(int(f1.agents_valid.sum()), int(f2.agents_valid.sum()))
    assert batch.agents.shape[:2] == (2, n)
    assert batch.future_xy.shape == (2, n, TINY.future_steps, 2)
    assert batch.future_valid[1, 0].sum() == 10  # only 10 recorded steps after t0 = 90
    assert batch.map_polylines.shape[-1] == len(MapFeature)
    assert batch.route_polylines.shape[-1] == len(RouteFeature)


def test_targets_are_the_future_in_the_ego_frame():
    sc = make_scenario()
    b = FeatureBuilder(TINY)
    f = b.build_from_scenario(sc)
    t = b.targets(sc, f)
    # the ego drives the centreline at 12 m/s: 1.2 m per step forward at first
    np.testing.assert_allclose(t.future_xy[EGO_ROW, 0], [1.2, 0.0], atol=1e-4)
    assert t.future_valid[: int(f.agents_valid.sum())].all()
    assert not t.future_valid[int(f.agents_valid.sum()) :].any()


def test_config_checks():
    with pytest.raises(ValueError, match="history_steps"):
        FeatureConfig(history_steps=11)
    with pytest.raises(ValueError, match="polyline_points"):
        FeatureConfig(polyline_points=1)
    assert FeatureConfig(ego_intention="cluster").ego_intention is EgoIntention.CLUSTER
    assert make_map().num_lanes == 6


# -- the cached, vectorised builder against the per-step implementation it replaced -------------
#
# ``ReferenceFeatureBuilder`` is the feature builder as it was before the per-map / per-route
# caches (issue 13): every step joined the routes' lanes again, measured the distance to every
# piece of the map and sampled the route intention points one by one. Kept here, and only here,
# as the reference the builder must match bit for bit (``benchmarks/bench_features.py`` times it).


def _ref_cut_points(length: float, piece_m: float, num_points: int) -> np.ndarray:
    n = max(1, int(np.ceil(length / piece_m - 1e-6)))
    starts = np.arange(n) * piece_m
    ends = np.minimum(starts + piece_m, length)
    return starts[:, None] + (ends - starts)[:, None] * np.linspace(0.0, 1.0, num_points)[None]


def _ref_segment_map(m, piece_m: float, num_points: int) -> dict[str, np.ndarray]:
    xy, direction, lw, rw, lane = [], [], [], [], []
    for i in range(m.num_lanes):
        pts = m.centerline[i]
        s = arc_length(pts)
        keep = np.ones(len(s), bool)
        keep[1:] = np.diff(s) > 1e-6
        pts, s = pts[keep], s[keep]
        left = np.linalg.norm(m.left_boundary[i][keep] - pts, axis=1)
        right = np.linalg.norm(m.right_boundary[i][keep] - pts, axis=1)
        if len(pts) < 2:
            pts, s = np.stack([pts[0], pts[0]]), np.array([0.0, 1e-6])
            left, right = np.repeat(left[:1], 2), np.repeat(right[:1], 2)
        at = _ref_cut_points(float(s[-1]), piece_m, num_points)
        xy.append(interp_polyline(pts, s, at))
        direction.append(tangent_at(pts, s, at))
        lw.append(np.interp(at, s, left))
        rw.append(np.interp(at, s, right))
        lane.append(np.full(len(at), i, np.int64))
    cat = np.concatenate
    return dict(xy=cat(xy), direction=cat(direction), left_width=cat(lw), right_width=cat(rw), lane=cat(lane))


def _ref_route_intention_points(paths, spacing_m, range_m, max_points):
    out = np.zeros((max_points, 2))
    valid = np.zeros(max_points, dtype=bool)
    n = 0
    min_sep2 = (0.5 * spacing_m) ** 2
    for path in paths:
        if n >= max_points:
            break
        end = min(path.s0 + range_m, float(path.s[-1]))
        if end < path.s0:
            continue
        at = path.s0 + spacing_m * np.arange(int(np.floor((end - path.s0) / spacing_m + 1e-9)) + 1)
        pts = interp_polyline(path.points, path.s, at)
        for p in pts:
            if n >= max_points:
                break
            if n and np.min(np.sum((out[:n] - p) ** 2, axis=1)) < min_sep2:
                continue
            out[n] = p
            valid[n] = True
            n += 1
    return out, valid


class ReferenceFeatureBuilder(FeatureBuilder):
    """The pre-cache builder: same agents part, the old map, route and intention code."""

    def __init__(self, config, intentions=None):
        super().__init__(config, intentions)
        self._ref_segments: dict[int, tuple[object, dict[str, np.ndarray]]] = {}

    def build(self, init, planner_input):
        cfg = self.config
        origin = planner_input.ego_pose.astype(np.float64)
        agents, agents_mask, agents_valid, types, pose, index = self._agents(planner_input, origin)
        lights = np.full(init.map.num_lanes, -1, np.int64)
        lights[planner_input.traffic_lights.lane_index] = planner_input.traffic_lights.states[:, 0]
        map_poly, map_mask = self._map(init.map, origin, lights)
        route_poly, route_mask, paths = self._route(init, origin, lights)
        if cfg.ego_intention == EgoIntention.CLUSTER:
            ego_int = self.intentions.ego.copy()
            ego_int_valid = np.ones(len(ego_int), bool)
        else:
            use = paths[:1] if cfg.ego_intention == EgoIntention.ROUTE_PRIMARY else paths
            ego_int, ego_int_valid = _ref_route_intention_points(
                use, cfg.intention_spacing_m, cfg.intention_range_m, cfg.num_ego_intentions
            )
            if not ego_int_valid.any():
                ego_int_valid[0] = True
        agent_int = agent_intentions_in_ego_frame(self.intentions, types, pose)
        agent_int[~agents_valid] = 0.0
        return PlannerFeatures(
            agents=agents.astype(np.float32),
            agents_mask=agents_mask,
            agents_valid=agents_valid,
            agent_types=types,
            agent_pose=pose.astype(np.float32),
            agent_index=index,
            map_polylines=map_poly.astype(np.float32),
            map_mask=map_mask,
            route_polylines=route_poly.astype(np.float32),
            route_mask=route_mask,
            ego_intention=ego_int.astype(np.float32),
            ego_intention_valid=ego_int_valid,
            agent_intention=agent_int.astype(np.float32),
            origin=origin,
        )

    def _map(self, m, origin, lights):
        cfg = self.config
        hit = self._ref_segments.get(id(m))
        if hit is None or hit[0] is not m:
            hit = (m, _ref_segment_map(m, cfg.polyline_length_m, cfg.polyline_points))
            self._ref_segments[id(m)] = hit
        seg = hit[1]
        d = np.linalg.norm(seg["xy"] - origin[:2], axis=-1).min(axis=1)
        sel = np.flatnonzero(d <= cfg.map_range_m)
        sel = sel[np.argsort(d[sel], kind="stable")][: cfg.max_map_polylines]
        n = len(sel)
        out = np.zeros((cfg.max_map_polylines, cfg.polyline_points, len(MapFeature)))
        mask = np.zeros((cfg.max_map_polylines, cfg.polyline_points), bool)
        mask[:n] = True
        lane = seg["lane"][sel]
        xy = to_frame(seg["xy"][sel], origin)
        dr = rotate_to_frame(seg["direction"][sel], origin[2])
        out[:n, :, MapFeature.X] = xy[..., 0]
        out[:n, :, MapFeature.Y] = xy[..., 1]
        out[:n, :, MapFeature.DIR_X] = dr[..., 0]
        out[:n, :, MapFeature.DIR_Y] = dr[..., 1]
        out[:n, :, MapFeature.LEFT_WIDTH] = seg["left_width"][sel]
        out[:n, :, MapFeature.RIGHT_WIDTH] = seg["right_width"][sel]
        limit = m.speed_limit[lane].astype(np.float64)
        known = np.isfinite(limit)
        out[:n, :, MapFeature.SPEED_LIMIT] = np.where(known, limit, 0.0)[:, None]
        out[:n, :, MapFeature.HAS_SPEED_LIMIT] = known[:, None]
        kind_cols = np.array([LANE_KIND_COLUMN[k] for k in sorted(LANE_KIND_COLUMN)])
        out[np.arange(n), :, kind_cols[m.kind[lane]]] = 1.0
        tl_cols = np.array([MapFeature.NO_TRAFFIC_LIGHT] + [MAP_TL_COLUMN[s] for s in sorted(MAP_TL_COLUMN)])
        out[np.arange(n), :, tl_cols[lights[lane] + 1]] = 1.0
        return out, mask

    def _route(self, init, origin, lights):
        cfg = self.config
        m = init.map
        routes = [np.asarray(init.route.primary)] + [
            np.asarray(init.route.secondary[i]) for i in range(len(init.route.secondary))
        ]
        routes = [r for r in routes if len(r)]
        paths = []
        tl_cols = np.array(
            [RouteFeature.NO_TRAFFIC_LIGHT] + [ROUTE_TL_COLUMN[s] for s in sorted(ROUTE_TL_COLUMN)]
        )
        out = np.zeros((cfg.max_route_polylines, cfg.polyline_points, len(RouteFeature)))
        mask = np.zeros((cfg.max_route_polylines, cfg.polyline_points), bool)
        k = 0
        for r_i, lanes in enumerate(routes):
            pts, owner = route_polyline(m, lanes, return_owner=True)
            if len(pts) < 2:
                pts = np.concatenate([pts, pts + 1e-3])
                owner = np.concatenate([owner, owner])
            s = arc_length(pts)
            s0, _ = project_to_polyline(pts, s, origin[:2])
            paths.append(RoutePath(points=to_frame(pts, origin), s=s, s0=s0))
            if k >= cfg.max_route_polylines:
                continue
            lo, hi = max(0.0, s0 - cfg.route_back_m), min(float(s[-1]), s0 + cfg.route_ahead_m)
            if hi <= lo:
                continue
            at = lo + _ref_cut_points(hi - lo, cfg.polyline_length_m, cfg.polyline_points)
            at = at[: cfg.max_route_polylines - k]
            n = len(at)
            xy = to_frame(interp_polyline(pts, s, at), origin)
            dr = rotate_to_frame(tangent_at(pts, s, at), origin[2])
            lane = owner[np.clip(np.searchsorted(s, at, side="right"), 0, len(s) - 1)]
            blk = out[k : k + n]
            blk[..., RouteFeature.X] = xy[..., 0]
            blk[..., RouteFeature.Y] = xy[..., 1]
            blk[..., RouteFeature.DIR_X] = dr[..., 0]
            blk[..., RouteFeature.DIR_Y] = dr[..., 1]
            blk[..., RouteFeature.IS_PRIMARY] = float(r_i == 0)
            blk[..., RouteFeature.ARC_LENGTH] = at - s0
            limit = m.speed_limit[lane].astype(np.float64)
            known = np.isfinite(limit)
            blk[..., RouteFeature.SPEED_LIMIT] = np.where(known, limit, 0.0)
            blk[..., RouteFeature.HAS_SPEED_LIMIT] = known
            blk[..., RouteFeature.IS_CONNECTOR] = m.kind[lane] == LaneKind.CONNECTOR
            ii, jj = np.meshgrid(np.arange(n), np.arange(cfg.polyline_points), indexing="ij")
            blk[ii, jj, tl_cols[lights[lane] + 1]] = 1.0
            mask[k : k + n] = True
            k += n
        return out, mask, paths


def random_scene(seed: int, n_lanes: int = 80, n_agents: int = 40, steps: int = 60) -> Scenario:
    """A messy scene: random curved lanes over 300 m x 300 m (some with repeated or
    near-repeated points, one of two coincident points, one lane duplicated so that pieces tie in
    distance), lane changes and secondary routes sharing the primary's prefix, random agents and
    lights. Not a valid road network; the feature builder does not need one."""
    rng = np.random.default_rng(seed)
    centers = []
    for _ in range(n_lanes):
        n = int(rng.integers(2, 40))
        h = rng.uniform(-np.pi, np.pi) + np.cumsum(rng.normal(0.0, 0.15, n - 1))
        step = rng.uniform(0.3, 9.0, n - 1)
        pts = rng.uniform(-150, 150, 2) + np.concatenate(
            [np.zeros((1, 2)), np.cumsum(step[:, None] * np.stack([np.cos(h), np.sin(h)], 1), axis=0)]
        )
        if n > 3 and rng.random() < 0.3:  # a repeated point and one 1e-8 m after another
            k = int(rng.integers(1, n - 1))
            pts = np.concatenate([pts[: k + 1], pts[k : k + 1], pts[k + 1 :]])
            pts = np.concatenate([pts[:2], pts[1:2] + 1e-8, pts[2:]])
        centers.append(pts)
    centers[0] = np.array([[5.0, 5.0], [5.0, 5.0]])  # degenerate: no direction
    centers[1] = centers[2].copy()  # identical pieces: distance ties
    left = [c + rng.uniform(0.5, 3.0) * np.array([0.0, 1.0]) for c in centers]
    right = [c - rng.uniform(0.5, 3.0) * np.array([0.0, 1.0]) for c in centers]
    L = len(centers)
    left_nb = np.full(L, -1, np.int32)
    right_nb = np.full(L, -1, np.int32)
    left_nb[3], right_nb[4] = 4, 3  # 3 -> 4 is a lane change
    empty = [np.zeros(0, np.int32)] * L
    speed = rng.uniform(5, 30, L).astype(np.float32)
    speed[rng.random(L) < 0.3] = np.nan
    m = MapData(
        map_id=f"random-{seed}",
        lane_ids=np.array([f"l{i}" for i in range(L)]),
        centerline=Ragged.from_list(centers, np.float64, 2),
        left_boundary=Ragged.from_list(left, np.float64, 2),
        right_boundary=Ragged.from_list(right, np.float64, 2),
        kind=rng.integers(0, len(LaneKind), L).astype(np.int8),
        speed_limit=speed,
        successors=Ragged.from_list(empty, np.int32),
        predecessors=Ragged.from_list(empty, np.int32),
        left_neighbor=left_nb,
        right_neighbor=right_nb,
    )
    primary = np.array([3, 4, *rng.choice(np.arange(5, L), 4, replace=False)], np.int32)
    secondary = [
        primary[:3].copy(),  # the primary's prefix: its intention points are duplicates
        np.array([3, 4, *rng.choice(np.arange(5, L), 2)], np.int32),
        np.zeros(0, np.int32),  # an empty sequence is skipped
        np.array([0], np.int32),  # the degenerate lane alone
        rng.choice(np.arange(5, L), 3).astype(np.int32),
    ]
    route = Route(primary, Ragged.from_list(secondary, np.int32), np.zeros(2))
    # the ego follows the primary route (noisy), the others are anywhere near it
    route_pts = route_polyline(m, primary)
    s = arc_length(route_pts)
    at = np.clip(rng.uniform(0, 0.3) * s[-1] + 1.5 * np.arange(steps), 0, s[-1])
    ego_xy = interp_polyline(route_pts, s, at) + rng.normal(0, 0.5, (steps, 2))
    states = np.zeros((n_agents, steps, len(AgentState)))
    states[0, :, :2] = ego_xy
    states[0, :, AgentState.HEADING] = rng.uniform(-np.pi, np.pi)
    states[0, :, 3:5] = rng.normal(0, 5, (steps, 2))
    start = ego_xy[steps // 2] + rng.uniform(-80, 80, (n_agents - 1, 2))
    states[1:, :, :2] = start[:, None] + np.cumsum(rng.normal(0, 1, (n_agents - 1, steps, 2)), axis=1)
    states[1:, :, AgentState.HEADING] = rng.uniform(-np.pi, np.pi, (n_agents - 1, steps))
    states[1:, :, 3:5] = rng.normal(0, 5, (n_agents - 1, steps, 2))
    valid = rng.random((n_agents, steps)) < 0.9
    valid[0] = True
    states[~valid] = 0.0
    agents = AgentTracks(
        ids=np.array([f"a{i}" for i in range(n_agents)]),
        types=rng.integers(0, len(AgentType), n_agents).astype(np.int8),
        length=rng.uniform(0.5, 12, n_agents).astype(np.float32),
        width=rng.uniform(0.5, 3, n_agents).astype(np.float32),
        states=states,
        valid=valid,
    )
    tl_lanes = rng.choice(L, 12, replace=False).astype(np.int32)
    lights = TrafficLights(tl_lanes, rng.integers(0, len(TrafficLightState), (12, steps)).astype(np.int8))
    return Scenario(f"random-{seed}", "synthetic", m, agents, 0, 20, route, lights)


_CONFIGS = {
    "tiny": TINY,
    "cpu": get_preset("cpu").features,
    "paper": get_preset("paper").features,
    "route_primary": replace(TINY, ego_intention=EgoIntention.ROUTE_PRIMARY, num_ego_intentions=7),
    "cluster": replace(TINY, ego_intention=EgoIntention.CLUSTER),
    "odd": replace(TINY, polyline_points=2, polyline_length_m=3.7, max_map_polylines=500, map_range_m=150.0),
}


def _assert_same_features(a: PlannerFeatures, b: PlannerFeatures) -> None:
    for f in fields(PlannerFeatures):
        x, y = getattr(a, f.name), getattr(b, f.name)
        assert x.dtype == y.dtype and x.shape == y.shape, f.name
        np.testing.assert_array_equal(x, y, err_msg=f.name, strict=True)


@pytest.mark.parametrize("name", sorted(_CONFIGS))
def test_cached_builder_is_bit_identical_to_the_per_step_reference(name):
    cfg = _CONFIGS[name]
    new, ref = FeatureBuilder(cfg), ReferenceFeatureBuilder(cfg)
    scenes = [make_scenario(seed=s) for s in range(2)] + [random_scene(s) for s in range(4)]
    for sc in scenes:
        for t0 in range(sc.current_index, sc.agents.num_steps, 7):  # the cache serves later steps
            (fa, ta), (fb, tb) = new.build_sample(sc, t0), ref.build_sample(sc, t0)
            _assert_same_features(fa, fb)
            np.testing.assert_array_equal(ta.future_xy, tb.future_xy, strict=True)
            np.testing.assert_array_equal(ta.future_valid, tb.future_valid, strict=True)
    # the closed-loop path: one initialisation, consecutive inputs
    sc = scenes[-1]
    init = PlannerInitialization(sc.map, sc.route)
    for t in range(sc.current_index, sc.agents.num_steps):
        inp = planner_input_from_scenario(sc, t)
        _assert_same_features(new.build(init, inp), ref.build(init, inp))


def test_map_segmentation_vectorised_equals_the_per_lane_loop():
    for m in [make_map(), random_scene(7, n_lanes=200).map]:
        for piece, points in [(20.0, 10), (20.0, 8), (3.3, 2), (500.0, 5)]:
            got = segment_map(m, piece, points)
            want = _ref_segment_map(m, piece, points)
            for k, v in want.items():
                np.testing.assert_array_equal(getattr(got, k), v, err_msg=k, strict=True)


def test_route_intention_points_greedy_equals_the_point_by_point_loop():
    rng = np.random.default_rng(3)
    for _ in range(200):  # random walks folding back: chains of "too close" decided in order
        paths = []
        for _ in range(int(rng.integers(1, 5))):
            pts = np.cumsum(rng.normal(0, 1.0, (int(rng.integers(2, 60)), 2)), axis=0)
            s = arc_length(pts)
            if s[-1] <= 0:
                continue
            paths.append(RoutePath(points=pts, s=s, s0=float(rng.uniform(-1, s[-1] + 1))))
        args = (float(rng.uniform(0.5, 2.0)), float(rng.uniform(0, 40)), int(rng.integers(1, 60)))
        got, want = route_intention_points(paths, *args), _ref_route_intention_points(paths, *args)
        np.testing.assert_array_equal(got[0], want[0], strict=True)
        np.testing.assert_array_equal(got[1], want[1], strict=True)


def _shifted_map(m, dx: float, dy: float):
    """``m`` moved by (dx, dy): the same lanes elsewhere (a different map for the cache)."""
    move = lambda r: Ragged(r.values + np.array([dx, dy]), r.offsets)  # noqa: E731
    return replace(
        m,
        map_id=m.map_id + "-moved",
        centerline=move(m.centerline),
        left_boundary=move(m.left_boundary),
        right_boundary=move(m.right_boundary),
    )


def test_per_initialisation_cache_follows_a_new_map_and_route():
    sc = random_scene(11)
    moved = _shifted_map(sc.map, 7.0, -3.0)
    other_route = Route(sc.route.secondary[1].copy(), sc.route.secondary, sc.route.destination)
    builder = FeatureBuilder(TINY)
    inp = planner_input_from_scenario(sc)
    first = builder.build(PlannerInitialization(sc.map, sc.route), inp)
    for m, r in [(moved, sc.route), (sc.map, other_route), (moved, other_route), (sc.map, sc.route)]:
        got = builder.build(PlannerInitialization(m, r), inp)
        _assert_same_features(got, FeatureBuilder(TINY).build(PlannerInitialization(m, r), inp))
    assert not np.array_equal(
        builder.build(PlannerInitialization(moved, sc.route), inp).map_polylines, first.map_polylines
    )
    assert len(builder._map_cache) == 2 and len(builder._route_cache) == 4
    # bounded: the least recently used entries go; a map that comes back is segmented again
    for k in range(FeatureBuilder.MAP_CACHE_SIZE + 2):
        builder.build(PlannerInitialization(_shifted_map(sc.map, k, 0.0), sc.route), inp)
    assert len(builder._map_cache) == FeatureBuilder.MAP_CACHE_SIZE
    assert len(builder._route_cache) <= FeatureBuilder.ROUTE_CACHE_SIZE
    _assert_same_features(builder.build(PlannerInitialization(sc.map, sc.route), inp), first)
    copy = pickle.loads(pickle.dumps(builder))  # another process: object ids mean nothing there
    assert len(copy._map_cache) == 0 and len(copy._route_cache) == 0
    _assert_same_features(copy.build(PlannerInitialization(sc.map, sc.route), inp), first)


def test_planner_initialize_with_another_map_uses_that_map():
    from int2planner.planners.int2planner import DEFAULT_CHECKPOINT, Int2Planner

    planner = Int2Planner(DEFAULT_CHECKPOINT)
    sc = random_scene(5)
    moved = _shifted_map(sc.map, 0.0, 12.0)
    inp = planner_input_from_scenario(sc)
    reference = ReferenceFeatureBuilder(planner.config.features, planner.intentions)
    for m in (sc.map, moved, sc.map):
        init = PlannerInitialization(m, sc.route)
        planner.initialize(init)
        _assert_same_features(planner.infer(inp).features, reference.build(init, inp))
