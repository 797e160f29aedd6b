"""PlanTF's state perturbation on scenarios: known answers on a straight, constant-speed ego."""

from __future__ import annotations

import numpy as np
import pytest

from int2planner.features.augment import StatePerturbation, perturb_ego_state
from int2planner.scenario.types import AgentState
from synthetic_scenes import make_scenario


class _Fixed:
    """An rng whose uniform draws are given (in order) and whose random() is 0."""

    def __init__(self, *draws: float):
        self.draws = list(draws)

    def random(self) -> float:
        return 0.0

    def uniform(self, lo: float, hi: float) -> float:
        v = self.draws.pop(0)
        assert lo <= v <= hi
        return v


def test_perturbation_moves_the_present_rigidly_and_blends_the_future_back():
    sc = make_scenario()
    e, c = sc.ego_index, sc.current_index
    before = sc.agents.states.copy()
    cfg = StatePerturbation(p=1.0, recover_s=3.0)
    lon, lat, turn = 0.5, -0.8, 0.1
    out = perturb_ego_state(sc, _Fixed(lon, lat, turn), cfg)
    np.testing.assert_array_equal(sc.agents.states, before)  # the input is not modified
    old, new = before[e], out.agents.states[e]
    h0 = old[c, AgentState.HEADING]
    shift = np.array([lon * np.cos(h0) - lat * np.sin(h0), lon * np.sin(h0) + lat * np.cos(h0)])
    # the present: shifted by (lon, lat) in the ego's frame and turned by `turn`
    np.testing.assert_allclose(new[c, :2], old[c, :2] + shift, atol=1e-12)
    assert new[c, AgentState.HEADING] == pytest.approx(h0 + turn)
    # the past moved rigidly: distances to the present and speeds kept, headings all turned
    np.testing.assert_allclose(
        np.linalg.norm(new[:c, :2] - new[c, :2], axis=1), np.linalg.norm(old[:c, :2] - old[c, :2], axis=1)
    )
    np.testing.assert_allclose(np.hypot(new[:, 3], new[:, 4]), np.hypot(old[:, 3], old[:, 4]), atol=1e-9)
    np.testing.assert_allclose(new[:c, AgentState.HEADING], old[:c, AgentState.HEADING] + turn)
    # the velocity turned with the heading at the present
    v = new[c, AgentState.VX : AgentState.VY + 1]
    assert np.arctan2(v[1], v[0]) == pytest.approx(h0 + turn, abs=1e-9)
    # the future: back on the log from 3 s on, half-way (smoothstep 0.5) at 1.5 s
    back = c + 30
    np.testing.assert_allclose(new[back:], old[back:], rtol=0, atol=1e-12)
    mid = c + 15
    from int2planner.features.augment import _rigid

    moved, _ = _rigid(old[mid, :2], old[mid, AgentState.HEADING], old[c, :2], turn, shift)
    np.testing.assert_allclose(new[mid, :2], old[mid, :2] + 0.5 * (moved - old[mid, :2]), atol=1e-12)
    # the other agents are untouched
    others = np.arange(sc.agents.num_agents) != e
    np.testing.assert_array_equal(out.agents.states[others], before[others])


def test_perturbation_probability_and_bounds():
    sc = make_scenario()
    assert perturb_ego_state(sc, np.random.default_rng(0), StatePerturbation(p=0.0)) is sc
    cfg = StatePerturbation(p=0.5)
    rng = np.random.default_rng(1)
    moved = 0
    e, c = sc.ego_index, sc.current_index
    for _ in range(400):
        out = perturb_ego_state(sc, rng, cfg)
        d = out.agents.states[e, c, :2] - sc.agents.states[e, c, :2]
        assert np.linalg.norm(d) <= np.hypot(cfg.lateral_m, cfg.longitudinal_m) + 1e-9
        moved += out is not sc
    assert 160 < moved < 240  # about half
    with pytest.raises(ValueError):
        StatePerturbation(p=1.5)
