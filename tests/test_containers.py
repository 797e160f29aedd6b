"""The scenario contract: validate() names the field and the actual vs expected shape."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from int2planner.scenario.containers import AgentTracks, Ragged
from scenes import road_map, scenario, straight


def _ok():
    return scenario(straight(10, 0, 10))


def test_hand_scene_validates():
    s = _ok()
    s.validate()
    assert s.map.lane_length[s.map.lane_index["A_0"]] == pytest.approx(100.0)
    assert s.agents.xy.shape == (1, 101, 2)


def _replace_agents(s, **kw):
    return dataclasses.replace(s, agents=dataclasses.replace(s.agents, **kw))


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (
            lambda s: _replace_agents(s, states=s.agents.states[..., :4]),
            r"agents.states: shape \(1, 101, 4\), expected \(1, \*, 5\)",
        ),
        (
            lambda s: _replace_agents(s, valid=s.agents.valid[:, :50]),
            r"agents.valid: shape \(1, 50\), expected \(1, 101\)",
        ),
        (
            lambda s: _replace_agents(s, length=np.array([0.0], np.float32)),
            "agents.length: sizes must be > 0",
        ),
        (lambda s: _replace_agents(s, types=np.array([42], np.int8)), "unknown AgentType"),
        (
            lambda s: _replace_agents(s, states=np.where(np.arange(5) == 0, np.nan, s.agents.states)),
            r"agents.states\[valid\]: non-finite",
        ),
        (
            lambda s: _replace_agents(s, states=s.agents.states + np.array([0, 0, 4.0, 0, 0])),
            r"heading: range .* expected \(-pi, pi\]",
        ),
        (lambda s: dataclasses.replace(s, ego_index=3), r"ego_index: 3, expected in \[0, 1\)"),
        (
            lambda s: _replace_agents(
                s, valid=np.concatenate([np.zeros((1, 1), bool), s.agents.valid[:, 1:]], 1)
            ),
            r"agents.valid\[ego\]: the ego is invalid at steps \[0\]",
        ),
        (
            lambda s: dataclasses.replace(
                s, route=dataclasses.replace(s.route, primary=np.array([99], np.int32))
            ),
            r"route.primary: lane index out of range",
        ),
        (
            lambda s: dataclasses.replace(
                s, route=dataclasses.replace(s.route, primary=np.zeros(0, np.int32))
            ),
            "route.primary: the route is empty",
        ),
        (lambda s: dataclasses.replace(s, types=("flying",)), "types: unknown scenario types"),
    ],
    ids=[
        "state-columns",
        "valid-steps",
        "zero-length",
        "agent-type",
        "nan",
        "heading",
        "ego-index",
        "ego-invalid",
        "route-index",
        "route-empty",
        "tag",
    ],
)
def test_validate_names_the_problem(mutate, message):
    with pytest.raises(ValueError, match=message):
        mutate(_ok()).validate()


def test_map_validation_catches_boundary_offsets_and_empty_map():
    m = road_map()
    bad = dataclasses.replace(
        m, left_boundary=Ragged(m.left_boundary.values[:-1], m.left_boundary.offsets[:-1])
    )
    with pytest.raises(ValueError, match="map.left_boundary"):
        bad.validate()
    empty = dataclasses.replace(
        m,
        lane_ids=np.zeros(0, "<U1"),
    )
    with pytest.raises(ValueError, match="the map has no lanes"):
        empty.validate()


def test_ragged_roundtrip():
    items = [np.arange(3), np.zeros(0, int), np.arange(2) + 7]
    r = Ragged.from_list(items, np.int32)
    assert len(r) == 3
    assert r.lengths.tolist() == [3, 0, 2]
    assert r[2].tolist() == [7, 8]
    assert r.item_index.tolist() == [0, 0, 0, 2, 2]
    r.validate("r")


def test_agent_properties():
    a = AgentTracks(
        ids=np.array(["x"]),
        types=np.array([0], np.int8),
        length=np.array([4.0], np.float32),
        width=np.array([2.0], np.float32),
        states=straight(0, 0, 3.0, steps=5)[None],
        valid=np.ones((1, 5), bool),
    )
    np.testing.assert_allclose(a.speed, 3.0)
    np.testing.assert_allclose(a.xy[0, :, 0], [0, 0.3, 0.6, 0.9, 1.2])
