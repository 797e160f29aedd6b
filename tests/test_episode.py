"""The closed-loop episode's parts: the history buffer grows in amortised O(1), frames are
recorded from the log or from SUMO's observation, the planner sees the last 2 s; and a known
answer in SUMO: a follower stops behind a stopped ego in reactive mode and drives into it when
the log is replayed (a collision that is not the ego's fault)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from int2planner.planners.base import HISTORY_STEPS, Planner, PlannerInput, Trajectory
from int2planner.scenario.types import AgentState, AgentType
from int2planner.simulation.episode import (
    EpisodeConfig,
    HistoryBuffer,
    _plan_step,
    _record_frame,
    _start_episode,
    run_episode,
    score_result,
)
from int2planner.simulation.world import Observation
from scenes import scenario, straight


def _two_car_scenario():
    """Ego at 10 m/s on A_0 and one car 20 m ahead at 8 m/s; 101 steps, t0 = step 20."""
    return scenario(straight(5, 0, 10), [(straight(25, 0, 8), AgentType.CAR, 4.5, 1.9)])


# -- history buffer ----------------------------------------------------------------------------------


def test_history_buffer_grows_by_doubling_and_keeps_every_row():
    sc = _two_car_scenario()
    frames = sc.agents.num_steps
    buf = HistoryBuffer(sc, frames)
    buf.states[:, :5] = sc.agents.states[:, :5]
    buf.valid[:, :5] = True
    n_new = 1000
    capacities = [buf.capacity]
    for i in range(n_new):
        before = buf.states
        r = buf.add_row(f"new{i}", AgentType.CYCLIST, 1.5 + i * 1e-3, 0.5)
        assert r == 2 + i and buf.states.shape == (3 + i, frames, len(AgentState))
        if buf.capacity == capacities[-1]:  # no reallocation: the old rows are the same memory
            assert np.shares_memory(before, buf.states)
        else:
            capacities.append(buf.capacity)
        assert not buf.valid[r].any() and not buf.states[r].any()  # a new row starts empty
        buf.states[r, i % frames] = i
        buf.valid[r, i % frames] = True
    n = 2 + n_new
    assert len(capacities) - 1 <= math.ceil(math.log2(n / 2))  # reallocations: O(log n), not n
    assert n <= buf.capacity < 2 * n
    assert len(buf.ids) == n and buf.row["new999"] == n - 1
    np.testing.assert_array_equal(buf.states[:2, :5], sc.agents.states[:, :5])  # kept through each move
    np.testing.assert_array_equal(buf.states[2:].sum(axis=(1, 2)), 5 * np.arange(n_new))
    assert buf.valid.sum() == 2 * 5 + n_new

    t = buf.tracks(-3, 5)  # 3 frames before the start (invalid), then frames 0 .. 4
    assert t.num_agents == n and t.states.shape == (n, 8, len(AgentState))
    assert not t.valid[:, :3].any() and t.valid[:2, 3:].all()
    np.testing.assert_array_equal(t.states[:2, 3:], sc.agents.states[:, :5])
    assert t.ids[-1] == "new999" and t.types[-1] == AgentType.CYCLIST
    assert t.length[-1] == pytest.approx(1.5 + 999e-3)
    t.states[:] = -1.0  # a copy: the buffer is untouched
    np.testing.assert_array_equal(buf.states[:2, :5], sc.agents.states[:, :5])


# -- recording a frame, planning a step ---------------------------------------------------------------


class HoldStill(Planner):
    """Plans the ego's present pose, 80 times: the ego brakes and stands still where it stops."""

    def __init__(self) -> None:
        self.inputs: list[PlannerInput] = []

    def initialize(self, initialization) -> None:
        pass

    def compute_trajectory(self, planner_input: PlannerInput) -> Trajectory:
        self.inputs.append(planner_input)
        s = planner_input.history.states[planner_input.ego_index, -1]
        return Trajectory(np.repeat(s[None, : AgentState.HEADING + 1], 80, axis=0))


def test_record_frame_from_the_log_or_from_an_observation():
    sc = _two_car_scenario()
    c0 = sc.current_index
    ego_row = np.array([1.0, 2.0, 0.1, 3.0, 0.3])
    ep = _start_episode(sc, HoldStill(), EpisodeConfig(), None)
    _record_frame(ep, c0 + 1, ego_row, None, np.zeros(0, np.int8))  # non-reactive: the log
    np.testing.assert_array_equal(ep.buf.states[1, c0 + 1], sc.agents.states[1, c0 + 1])
    np.testing.assert_array_equal(ep.buf.states[0, c0 + 1], ego_row)
    assert ep.buf.valid[:, c0 + 1].all()

    ep = _start_episode(sc, HoldStill(), EpisodeConfig(mode="reactive"), None)
    seen = np.array([[50.0, 0.0, 0.0, 5.0, 0.0], [60.0, 3.5, 0.0, 6.0, 0.0]])
    obs = Observation(
        ids=["x", "a0"],
        types=np.array([AgentType.TRUCK, AgentType.CAR], np.int8),
        length=np.array([9.0, 4.5], np.float32),
        width=np.array([2.5, 1.9], np.float32),
        states=seen,
    )
    _record_frame(ep, c0 + 1, ego_row, obs, np.zeros(0, np.int8))
    assert ep.buf.ids == ["ego", "a0", "x"] and ep.buf.types[2] == AgentType.TRUCK
    assert ep.buf.length[2] == 9.0
    np.testing.assert_array_equal(ep.buf.states[[2, 1], c0 + 1], seen)
    np.testing.assert_array_equal(ep.buf.states[0, c0 + 1], ego_row)
    assert ep.buf.valid[:, c0 + 1].all() and not ep.buf.valid[2, : c0 + 1].any()
    _record_frame(ep, c0 + 2, ego_row, obs, np.zeros(0, np.int8))
    assert len(ep.buf.ids) == 3 and ep.buf.valid[2, c0 + 2]  # seen again: the same row


def test_plan_step_sees_the_last_two_seconds_of_the_buffer():
    sc = _two_car_scenario()
    planner = HoldStill()
    ep = _start_episode(sc, planner, EpisodeConfig(), None)
    traj = _plan_step(ep, planner, 0)
    (pin,) = planner.inputs
    c0 = sc.current_index
    assert pin.history.num_steps == HISTORY_STEPS and pin.time_s == pytest.approx(c0 * sc.dt)
    np.testing.assert_array_equal(pin.history.states, sc.agents.states[:, c0 - HISTORY_STEPS + 1 : c0 + 1])
    np.testing.assert_array_equal(traj.poses[0], sc.agents.states[0, c0, : AgentState.HEADING + 1])


# -- a follower behind a stopped ego in SUMO ---------------------------------------------------------


@pytest.fixture(scope="module")
def road_ds(tmp_path_factory) -> Path:
    """A 900 m single-lane straight road (three 300 m edges) in dense traffic: 10 scenarios."""
    from int2planner.sources.sumo.generate import GenerateConfig, generate_dataset
    from int2planner.sources.sumo.tools import binary, run

    d = tmp_path_factory.mktemp("road")
    nodes = "".join(f'<node id="n{i}" x="{300 * i}" y="0"/>' for i in range(4))
    edges = "".join(
        f'<edge id="e{i}" from="n{i}" to="n{i + 1}" numLanes="1" speed="13.89"/>' for i in range(3)
    )
    (d / "road.nod.xml").write_text(f"<nodes>{nodes}</nodes>")
    (d / "road.edg.xml").write_text(f"<edges>{edges}</edges>")
    net = d / "road.net.xml"
    cmd = [binary("netconvert"), "-n", str(d / "road.nod.xml"), "-e", str(d / "road.edg.xml")]
    run([*cmd, "-o", str(net), "--no-turnarounds"], "netconvert")
    config = GenerateConfig(
        network=str(net),
        seed=0,
        scenarios=10,
        horizon_s=15,
        warmup_s=30,
        record_s=40,
        density_scale=10,
        ego_types="car,bus,truck",
    )
    generate_dataset(config, d / "ds", progress=False)
    return d / "ds"


def _follower(sc) -> tuple[int, int] | None:
    """(row, step) of the first car driving 5-40 m behind the ego in its lane at t0 that, in the
    log, reaches the ego's t0 position 2-5 s later (step from t0), or None."""
    a, c0, e = sc.agents, sc.current_index, sc.ego_index
    x, y, h = a.states[e, c0, : AgentState.HEADING + 1]
    u = np.array([np.cos(h), np.sin(h)])
    for j in range(a.num_agents):
        if j == e or a.types[j] != AgentType.CAR or not a.valid[j, c0]:
            continue
        d = a.states[j, c0, :2] - (x, y)
        behind, side = -d @ u, d @ np.array([-u[1], u[0]])
        same_way = abs(np.angle(np.exp(1j * (a.states[j, c0, AgentState.HEADING] - h)))) < 0.3
        near = np.hypot(a.states[j, c0:, 0] - x, a.states[j, c0:, 1] - y) < 3.0
        near &= a.valid[j, c0:]
        if 5.0 < behind < 40.0 and abs(side) < 1.0 and same_way and 20 <= np.argmax(near) <= 50:
            return j, int(np.argmax(near))
    return None


def _bumper_gap(log, j: int) -> np.ndarray:
    """(F,) distance [m] along the ego's heading from agent ``j``'s front to the ego's rear."""
    h = log.ego[:, AgentState.HEADING]
    along = (log.ego[:, 0] - log.agents.states[j, :, 0]) * np.cos(h)
    along += (log.ego[:, 1] - log.agents.states[j, :, 1]) * np.sin(h)
    return along - 0.5 * (log.ego_length + float(log.agents.length[j]))


@pytest.mark.sumo
def test_a_follower_stops_behind_a_stopped_ego_only_in_reactive_mode(road_ds):
    from int2planner.metrics.closed_loop.collisions import CollisionType, find_collisions
    from int2planner.metrics.closed_loop.context import EpisodeContext
    from int2planner.store import Dataset

    ds = Dataset(road_ds)
    found = next(((sc, f) for sc in ds if (f := _follower(sc)) is not None), None)
    assert found is not None, "no scenario with a follower in the ego's lane"
    sc, (row, arrives) = found
    fid = str(sc.agents.ids[row])
    net = ds.map_file(sc.map.map_id, ".net.xml.gz")
    steps = arrives + 30

    reactive = run_episode(sc, net, HoldStill(), EpisodeConfig(mode="reactive", max_steps=steps))
    log = reactive.log
    j = list(log.agents.ids).index(fid)
    assert log.agents.valid[j].all()
    assert log.ego_speed[arrives:].max() < 0.05  # the ego stands before the follower would arrive
    r = score_result(reactive)
    assert r["details"]["collisions"] == 0 and r["no_ego_at_fault_collisions"] == 1.0, r["details"]
    gap = _bumper_gap(log, j)
    assert gap.min() > 0.0 and gap[-1] < 5.0, gap  # stopped close behind, never touching
    assert np.hypot(*log.agents.states[j, -1, AgentState.VX :]) < 0.1

    replay = run_episode(sc, net, HoldStill(), EpisodeConfig(mode="nonreactive", max_steps=steps))
    log = replay.log
    np.testing.assert_array_equal(
        log.agents.states[j], sc.agents.states[row, sc.current_index :][: steps + 1]
    )
    assert _bumper_gap(log, j).min() < 0.0  # it drives through the ego
    r = score_result(replay)
    d = r["details"]
    assert d["collisions"] >= 1 and d["at_fault_collisions"] == 0, d
    assert r["no_ego_at_fault_collisions"] == 1.0
    hits = [c for c in find_collisions(EpisodeContext(log)) if c.agent == j]
    assert len(hits) == 1 and hits[0].kind == CollisionType.STOPPED_EGO and not hits[0].at_fault
