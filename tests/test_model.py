"""The network: output shapes, ablation switches, padding invariance, the learned planner."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from int2planner.features import (
    AgentFeature,
    FeatureBuilder,
    IntentionPoints,
    MapFeature,
    RouteFeature,
    collate,
)
from int2planner.geometry import from_frame
from int2planner.model import Int2PlannerConfig, Int2PlannerModel, count_parameters, get_preset, preset_names
from int2planner.model.io import load_model, save_model
from int2planner.planners import planner_initialization_from_scenario, planner_input_from_scenario
from int2planner.planners.int2planner import Int2Planner
from int2planner.scenario.types import AgentState
from synthetic_scenes import make_scenario

torch.set_num_threads(2)
TINY = get_preset("tiny")


def _batch(config: Int2PlannerConfig, seeds=(0, 1), trim: bool = True):
    builder = FeatureBuilder(config.features)
    return collate([builder.build_sample(make_scenario(seed=s)) for s in seeds], trim=trim)


ABLATIONS = {
    "paper-switches": {},
    "route-primary": {"ego_intention": "route_primary"},
    "cluster": {"ego_intention": "cluster"},
    "no-route-embedding": {"route_embedding": False},
    "no-prediction": {"integrated_prediction": False},
    "one-iteration": {"iterations": 1},
}


@pytest.mark.parametrize("switches", list(ABLATIONS.values()), ids=list(ABLATIONS))
def test_output_shapes(switches):
    cfg = TINY.with_ablation(**switches)
    torch.manual_seed(0)
    model = Int2PlannerModel(cfg)
    batch = _batch(cfg)
    B, A = batch.batch_size, batch.agents.shape[1]
    fc, K = cfg.features, cfg.model.iterations
    out = model(batch, all_iterations=True)
    assert len(out.plans) == len(out.plan_logits) == K
    for plans, logits in zip(out.plans, out.plan_logits):
        assert plans.shape == (B, fc.num_ego_intentions, fc.future_steps, 2)
        assert logits.shape == (B, fc.num_ego_intentions)
        assert torch.isfinite(plans).all()
    if cfg.model.integrated_prediction:
        assert len(out.predictions) == K
        assert out.predictions[-1].shape == (B, A - 1, fc.num_agent_modes, fc.future_steps, 2)
        assert out.prediction_logits[-1].shape == (B, A - 1, fc.num_agent_modes)
    else:
        assert out.predictions is None and out.prediction_logits is None
    assert out.best_plan.shape == (B, fc.future_steps, 2)
    # padded intention points get the masked logit, so they are never the best plan
    pad = ~batch.ego_intention_valid
    if pad.any():
        assert (out.plan_logits[-1][pad] < -1e8).all()
    # evaluation returns the last iteration only, and the same values
    model.eval()
    last = model(batch)
    assert len(last.plans) == 1
    torch.testing.assert_close(last.plans[0], out.plans[-1])


def test_ablations_change_the_parameters_not_the_code():
    base = count_parameters(Int2PlannerModel(TINY))
    assert count_parameters(Int2PlannerModel(TINY.with_ablation(route_embedding=False))) < base
    assert count_parameters(Int2PlannerModel(TINY.with_ablation(integrated_prediction=False))) < base
    assert count_parameters(Int2PlannerModel(TINY.with_ablation(iterations=1))) < base


def test_input_sizes_come_from_the_column_enums():
    model = Int2PlannerModel(TINY)
    assert model.agent_encoder.point_mlp[0].in_features == len(AgentFeature)
    assert model.map_encoder.point_mlp[0].in_features == len(MapFeature)
    assert model.route_encoder.point_mlp[0].in_features == len(RouteFeature)


def test_a_padded_agent_and_padded_polylines_change_nothing():
    torch.manual_seed(0)
    model = Int2PlannerModel(TINY).eval()
    trimmed = _batch(TINY, seeds=(0,), trim=True)
    padded = _batch(TINY, seeds=(0,), trim=False)
    n = trimmed.agents.shape[1]
    assert padded.agents.shape[1] > n and padded.map_polylines.shape[1] > trimmed.map_polylines.shape[1]
    # garbage in every padded slot: values are present but masked out
    g = torch.Generator().manual_seed(1)
    agents = padded.agents.clone()
    agents[:, n:] = torch.randn(agents[:, n:].shape, generator=g) * 100
    maps = padded.map_polylines.clone()
    maps[~padded.map_mask] = torch.randn(maps[~padded.map_mask].shape, generator=g) * 100
    inten = padded.agent_intention.clone()
    inten[:, n:] = 50.0
    padded = replace(padded, agents=agents, map_polylines=maps, agent_intention=inten)
    with torch.no_grad():
        a, b = model(trimmed), model(padded)
    torch.testing.assert_close(a.plans[-1], b.plans[-1], atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(a.plan_logits[-1], b.plan_logits[-1], atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(a.predictions[-1], b.predictions[-1][:, : n - 1], atol=1e-4, rtol=1e-4)
    # ...while a real change of an agent does change the plan
    moved = replace(trimmed, agents=trimmed.agents + (torch.arange(n)[None, :, None, None] == 1) * 5.0)
    with torch.no_grad():
        c = model(moved)
    assert not torch.allclose(a.plans[-1], c.plans[-1], atol=1e-4)


def test_presets_are_registered_and_configs_round_trip():
    assert set(preset_names()) >= {"paper", "cpu", "tiny"}
    paper = get_preset("paper")
    assert paper.model.d_model == 128 and paper.model.iterations == 6
    assert paper.features.num_ego_intentions == 64 and paper.features.intention_spacing_m == 4.0
    assert Int2PlannerConfig.from_dict(paper.to_dict()) == paper
    with pytest.raises(KeyError, match="valid: cpu, paper, tiny"):
        get_preset("huge")
    with pytest.raises(ValueError, match="multiple of num_heads"):
        replace(paper.model, num_heads=5)


def test_save_load_and_the_planner_returns_the_best_plan_in_the_global_frame(tmp_path):
    torch.manual_seed(0)
    model = Int2PlannerModel(TINY).eval()
    pts = IntentionPoints.default(TINY.features.num_agent_modes, TINY.features.num_ego_intentions)
    save_model(tmp_path, model, TINY, pts)
    loaded = load_model(tmp_path / "model.safetensors")
    for k, v in model.state_dict().items():
        torch.testing.assert_close(loaded.model.state_dict()[k], v)

    sc = make_scenario()
    planner = Int2Planner(tmp_path)
    planner.initialize(planner_initialization_from_scenario(sc))
    pi = planner_input_from_scenario(sc)
    traj = planner.compute_trajectory(pi)
    assert traj.poses.shape == (TINY.features.future_steps, 3)
    res = planner.last
    # the same features and the same model, run directly, give the same plan
    feats = FeatureBuilder(TINY.features, pts).build_from_scenario(sc)
    with torch.no_grad():
        out = model(collate([feats]))
    best = int(out.plan_logits[-1][0].argmax())
    assert res.best == best
    expect = from_frame(out.plans[-1][0, best].numpy().astype(np.float64), feats.origin)
    np.testing.assert_allclose(traj.xy, expect, atol=1e-4)
    assert res.plan_scores.sum() == pytest.approx(1.0, abs=1e-5)
    assert res.plans.shape == (TINY.features.num_ego_intentions, TINY.features.future_steps, 2)
    assert res.predictions is not None and len(res.prediction_agents) == len(res.predictions) == 4
    np.testing.assert_allclose(res.ego_intention[0], sc.agents.states[0, sc.current_index, :2], atol=0.5)
    assert np.isfinite(traj.heading).all()
    preds = planner.last_predictions()
    assert preds is not None and preds.trajectories.shape == res.predictions.shape
    assert set(preds.agent_ids.tolist()) == {"lead", "side", "walker", "barrier"}


def test_bspline_plans_are_smooth_start_at_the_ego_and_carry_their_velocity():
    assert TINY.model.trajectory_basis > 0
    torch.manual_seed(0)
    model = Int2PlannerModel(TINY).eval()
    out = model(_batch(TINY))
    plans, vel = out.plans[-1], out.plan_velocities[-1]
    assert vel.shape == plans.shape
    # finite differences of the positions agree with the analytic velocity (0.1 s steps)
    fd = (plans[..., 2:, :] - plans[..., :-2, :]) / 0.2
    mid = vel[..., 1:-1, :]
    assert torch.allclose(fd, mid, atol=0.05 * float(mid.abs().max()) + 1e-3)


def test_bspline_basis_represents_motion_from_the_origin_exactly():
    from int2planner.model.basis import bspline_basis

    pos, vel = bspline_basis(80, 16, 0.1)
    t = np.arange(1, 81) * 0.1
    x = 4.0 * t + 0.5 * 1.5 * t**2  # starts at 0: exact, and so is its velocity
    c, *_ = np.linalg.lstsq(pos, x, rcond=None)
    np.testing.assert_allclose(pos @ c, x, atol=1e-9)
    np.testing.assert_allclose(vel @ c, 4.0 + 1.5 * t, atol=1e-8)
    c1, *_ = np.linalg.lstsq(pos, 1.0 + x, rcond=None)  # a plan that does not start at the ego
    assert np.abs(pos @ c1 - 1.0 - x).max() > 0.1


def test_free_point_checkpoints_still_load():
    cfg = replace(TINY, model=replace(TINY.model, trajectory_basis=0))
    out = Int2PlannerModel(cfg).eval()(_batch(cfg))
    assert out.plan_velocities is None
    assert out.plans[-1].shape[-2] == cfg.features.future_steps


def test_ego_state_dropout_hides_history_and_speed_only_where_asked():
    from int2planner.features.augment import drop_ego_state

    batch = _batch(TINY)
    which = torch.tensor([True, False])
    got = drop_ego_state(batch, which)
    assert not got.agents_mask[0, 0, :-1].any() and got.agents_mask[0, 0, -1]
    assert float(got.agents[0, 0, -1, AgentFeature.VX].abs()) == 0.0
    assert float(got.agents[0, 0, -1, AgentFeature.VY].abs()) == 0.0
    # pose and size of the present kept; other samples and other agents untouched
    for col in (AgentFeature.X, AgentFeature.COS_HEADING, AgentFeature.LENGTH):
        assert torch.equal(got.agents[0, 0, -1, col], batch.agents[0, 0, -1, col])
    assert torch.equal(got.agents[1], batch.agents[1]) and torch.equal(got.agents[0, 1:], batch.agents[0, 1:])
    assert batch.agents_mask[0, 0, :-1].any()  # the input is not modified


def test_planner_json_hides_the_ego_state_from_the_model(tmp_path):
    from int2planner.errors import InputError
    from int2planner.features.augment import drop_ego_state

    torch.manual_seed(0)
    model = Int2PlannerModel(TINY).eval()
    pts = IntentionPoints.default(TINY.features.num_agent_modes, TINY.features.num_ego_intentions)
    save_model(tmp_path, model, TINY, pts)
    (tmp_path / "planner.json").write_text('{"ego_state": "dropped"}')
    sc = make_scenario()
    planner = Int2Planner(tmp_path)
    assert planner.ego_state == "dropped"
    planner.initialize(planner_initialization_from_scenario(sc))
    traj = planner.compute_trajectory(planner_input_from_scenario(sc))
    feats = FeatureBuilder(TINY.features, pts).build_from_scenario(sc)
    batch = collate([feats])
    with torch.no_grad():
        dropped = model(drop_ego_state(batch, torch.ones(1, dtype=torch.bool)))
        full = model(batch)
    best = int(dropped.plan_logits[-1][0].argmax())
    expect = from_frame(dropped.plans[-1][0, best].numpy().astype(np.float64), feats.origin)
    np.testing.assert_allclose(traj.xy, expect, atol=1e-4)
    assert not torch.allclose(dropped.plans[-1], full.plans[-1])  # the hidden state mattered
    assert Int2Planner(tmp_path, ego_state="full").ego_state == "full"  # the argument wins
    (tmp_path / "planner.json").write_text('{"ego": 1}')
    with pytest.raises(InputError, match="planner.json"):
        Int2Planner(tmp_path)


def test_standstill_ego_state_is_hidden_only_while_the_ego_stands(tmp_path):
    torch.manual_seed(0)
    model = Int2PlannerModel(TINY).eval()
    pts = IntentionPoints.default(TINY.features.num_agent_modes, TINY.features.num_ego_intentions)
    save_model(tmp_path, model, TINY, pts)
    for speed, hidden in ((0.0, True), (0.45, True), (0.55, False), (8.0, False)):
        sc = make_scenario()
        present = sc.agents.states[sc.ego_index, sc.current_index]
        h = present[AgentState.HEADING]
        present[AgentState.VX], present[AgentState.VY] = speed * np.cos(h), speed * np.sin(h)
        init = planner_initialization_from_scenario(sc)
        runs = {}
        for mode in ("standstill", "dropped", "full"):
            planner = Int2Planner(tmp_path, ego_state=mode)
            planner.initialize(init)
            runs[mode] = planner.compute_trajectory(planner_input_from_scenario(sc)).poses
        same = "dropped" if hidden else "full"
        np.testing.assert_array_equal(runs["standstill"], runs[same], err_msg=f"{speed} m/s")


def test_grouped_self_attention_is_the_per_group_self_attention():
    """The decoder runs the ego's and the agents' queries through one ``self_part_split``: the same
    values as ``self_part`` on each group (per-token work batched, attention per group)."""
    from int2planner.model.layers import QueryDecoderLayer

    torch.manual_seed(0)
    layer = QueryDecoderLayer(32, 2, 64).eval()
    B, nq, G, M, d = 2, 5, 3, 4, 32
    content, pos = torch.randn(B, nq + G * M, d), torch.randn(B, nq + G * M, d)
    mask = torch.rand(B, nq, generator=torch.Generator().manual_seed(1)) > 0.4
    mask[:, 0] = True
    with torch.no_grad():
        got = layer.self_part_split(content, pos, nq, mask, M)
        ego = layer.self_part(content[:, :nq], pos[:, :nq], mask)
        agents = layer.self_part(content[:, nq:].reshape(B * G, M, d), pos[:, nq:].reshape(B * G, M, d), None)
    torch.testing.assert_close(got, torch.cat([ego, agents.view(B, G * M, d)], 1), atol=1e-5, rtol=1e-5)


def test_the_exports_explicit_attention_is_the_fused_kernel():
    """The ONNX export writes attention as matmul + bias + softmax + matmul (fewer graph nodes):
    the fused kernel's values wherever a query may attend some key."""
    import torch.nn.functional as F  # noqa: N812

    from int2planner.model.layers import _explicit_attention

    g = torch.Generator().manual_seed(0)
    q, k, v = (torch.randn(2, 4, n, 16, generator=g) for n in (7, 9, 9))
    mask = torch.rand(2, 9, generator=g) > 0.5
    mask[:, 3] = True
    ref = F.scaled_dot_product_attention(q, k, v, attn_mask=mask[:, None, None])
    torch.testing.assert_close(_explicit_attention(q, k, v, mask[:, None, None]), ref, atol=1e-5, rtol=1e-5)
    bias = torch.where(mask[:, None, None], 0.0, -1e9)
    torch.testing.assert_close(_explicit_attention(q, k, v, bias), ref, atol=1e-5, rtol=1e-5)
