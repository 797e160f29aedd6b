"""Feature path: one path for recorded and live inputs, ego frame, named columns, intention points."""

from __future__ import annotations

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
from int2planner.features.intentions import RoutePath, endpoints_in_own_frame
from int2planner.geometry import arc_length, project_to_polyline
from int2planner.model import get_preset
from int2planner.planners import (
    PlannerInitialization,
    PlannerInput,
    planner_input_from_scenario,
)
from int2planner.scenario import AgentTracks, AgentType, LaneKind, TrafficLights, TrafficLightState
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
