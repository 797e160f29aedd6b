"""Saved episodes and their animations: the first failing frame of each metric (known answers on
hand-made scenes), ``simulate --save-episodes`` through the runner (a process pool) and the CLI
on a small SUMO dataset, the files read back, and ``animate`` GIFs / MP4s with the expected
frames; bad input exits 2."""

from __future__ import annotations

import dataclasses
import json
import math
import zipfile
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
import shapely

from int2planner.cli import main
from int2planner.geometry import box_corners, boxes_overlap
from int2planner.metrics.closed_loop import score_episode
from int2planner.scenario.types import AgentState, AgentType, AreaKind, LaneKind
from int2planner.simulation.episode import EpisodeConfig
from int2planner.simulation.recording import episode_file_name, failure_events, load_episode
from int2planner.simulation.runner import PlannerSpec, SimulateConfig, episode_files, run_simulation
from int2planner.viz.animate import FAIL_COLOR, animate_episode
from test_metrics_closed_loop import F, drive, episode
from test_simulation import OffRoadPlanner

STEPS = 20


class Sideways(OffRoadPlanner):
    """Plans a straight line square to the ego's heading at t0, 6 m/s: off the road."""

    step_m = 0.6


# -- the first failing frame of each metric: known answers on the hand-made road -----------------


def _events(ctx):
    s = score_episode(ctx.log)
    events = failure_events(ctx.log, s.metrics)
    failed = {k for k, v in s.metrics.items() if v < 1.0}
    assert set(events) == failed, (events, s.metrics)  # an event for each failed metric, no other
    return events


def test_failure_frames_known_answers():
    head_on = episode(drive(10, 0, 10.0), [(drive(60, 0, 10.0, heading=np.pi), AgentType.CAR, 4.5, 1.9)])
    ev = _events(head_on)
    assert ev["no_ego_at_fault_collisions"]["frame"] == 23  # as test_head_on_collision_is_at_fault
    assert ev["no_ego_at_fault_collisions"]["what"] == "at-fault collision with a0 (active_front)"
    assert ev["time_to_collision_within_bound"]["frame"] < 23

    speeds = np.where(np.arange(F) < 40, 10.0, 17.0)  # over A_0's 13.9 m/s from frame 40
    ev = _events(episode(drive(5, 0, speeds)))
    assert ev["speed_limit_compliance"]["frame"] == 40
    assert ev["speed_limit_compliance"]["time_s"] == pytest.approx(4.0)

    drift = drive(30, 0, 1.0)
    drift[:, AgentState.Y] = -0.03 * np.arange(F)  # right corners 0.03 f - 0.8 m past A_0's edge
    ev = _events(episode(drift))
    assert ev["drivable_area_compliance"]["frame"] == 37  # the first f with 0.03 f - 0.8 >= 0.3

    ev = _events(episode(drive(90, 0, 6.0, heading=np.pi)))  # westbound on A_0: 0.6 m a frame back
    assert ev["driving_direction_compliance"]["frame"] == 4  # 4 x 0.6 = 2.4 >= 2 m within 1 s

    ev = _events(episode(drive(5, 0, 0.0), expert=drive(5, 0, 8.0)))
    assert ev["ego_is_making_progress"]["frame"] == F - 1  # judged over the whole episode
    assert ev["ego_progress"]["frame"] is None

    braking = np.where(np.arange(F) < 60, 14.0, np.maximum(14.0 - 6.0 * (np.arange(F) - 60) * 0.1, 0.0))
    ev = _events(episode(drive(5, 0, braking)))
    f = ev["ego_is_comfortable"]["frame"]
    # braking from frame 60: the jerk's 15-frame window sees it first, 7 frames before at most
    assert 53 <= f <= 60 and "lon_jerk" in ev["ego_is_comfortable"]["what"]

    assert _events(episode(drive(5, 0, 8.0))) == {}


# -- a hand-made episode saved, read back and animated (no SUMO) ----------------------------------


def _head_on(tmp_path: Path) -> tuple[Path, int]:
    """A saved episode on the hand-made road: the ego at 10 m/s eastbound on A_0, a car at 10 m/s
    westbound towards it from 70 m ahead, a light on :J_0 turning red at 4 s; the ego's plans are
    its logged next 8 s. Returns the file and the frame of the collision (t0 = step 20: the boxes,
    4.5 m long, touch once the 70 m gap closing at 20 m/s is <= 4.5 m, at step 33 = frame 13)."""
    from int2planner.metrics.closed_loop import EpisodeLog
    from int2planner.scenario.containers import AgentTracks, TrafficLights
    from int2planner.scenario.types import TrafficLightState
    from int2planner.simulation.episode import EpisodeResult, score_result
    from int2planner.simulation.recording import save_episode
    from scenes import scenario, straight, track

    t = np.arange(101) * 0.1
    other = track(np.stack([75.0 - 10.0 * t, np.zeros_like(t)], axis=1), heading=np.pi)
    sc = scenario(straight(5, 0, 10), [(other, AgentType.CAR, 4.5, 1.9)], lights={":J_0": 1})
    states = sc.traffic_lights.states.copy()
    states[:, 60:] = TrafficLightState.RED
    sc = dataclasses.replace(sc, traffic_lights=TrafficLights(sc.traffic_lights.lane_index, states))
    c0, a = sc.current_index, sc.agents
    steps = a.num_steps - c0 - 1
    agents = AgentTracks(
        a.ids[1:], a.types[1:], a.length[1:], a.width[1:], a.states[1:, c0:], a.valid[1:, c0:]
    )
    log = EpisodeLog(
        ego=a.states[0, c0:],
        ego_length=4.5,
        ego_width=1.9,
        agents=agents,
        expert=a.states[0, c0:],
        route=sc.route.primary,
        map=sc.map,
    )
    plans = [a.states[0, c0 + j + 1 : c0 + j + 81, :3] for j in range(steps)]
    result = EpisodeResult(log, steps, lights=states[:, c0:], plans=plans, plan_dt=[0.1] * steps)
    path = save_episode(tmp_path / "hand.npz", sc, result, score_result(result), planner="hand", mode="none")
    return path, 13


def test_a_hand_made_episode_saved_read_back_and_animated(tmp_path):
    path, hit = _head_on(tmp_path)
    ep = load_episode(path)
    assert ep.num_frames == 81 and ep.steps == 80 and ep.plans.shape == (80, 80, 3)
    assert ep.plan_len.tolist() == [min(80, 80 - j) for j in range(80)]  # the log ends: shorter plans
    np.testing.assert_array_equal(ep.plan(79), ep.ego[80:81, :3])
    assert np.isnan(ep.plans[79, 1:]).all()
    assert ep.light_lane_ids.tolist() == [":J_0"] and ep.light_states[0, 39:41].tolist() == [1, 3]
    np.testing.assert_allclose(ep.light_bars[0], [[100, 0], [103, 0]], atol=1e-9)  # 3 m from the stop line
    assert set(ep.map["lane_ids"].tolist()) >= {"A_0", ":J_0", "B_0"} and len(ep.route) > 2
    ev = ep.events["no_ego_at_fault_collisions"]
    assert ev["frame"] == hit and ev["what"] == "at-fault collision with a0 (active_front)"
    assert ep.meta["metrics"]["no_ego_at_fault_collisions"] == 0.0 and ep.meta["planner"] == "hand"
    again = tmp_path / "again.npz"
    from int2planner.store.dataset import _write_npz, atomic_write

    with np.load(path, allow_pickle=False) as z:
        atomic_write(again, lambda f: _write_npz(f, {k: z[k] for k in z.files}))
    assert again.read_bytes() == path.read_bytes()  # fixed zip dates: the same arrays, the same bytes

    gif = animate_episode(path, tmp_path / "a" / "hand.gif", stride=8)  # its folder is made
    frames = iio.imread(gif, index=None)
    assert frames.shape == (len(range(0, 81, 8)), 560, 560, 3)
    assert not (frames[0] == frames[-1]).all()


def test_animate_mp4_without_ffmpeg_is_a_clear_error(tmp_path, monkeypatch, capsys):
    import sys

    path, _ = _head_on(tmp_path)
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # import fails: as if not installed
    _exit_2(capsys, ["animate", str(path), "--out", str(tmp_path / "x.mp4")], "pip install imageio-ffmpeg")
    assert not list(tmp_path.glob("*.mp4*"))  # nothing half-written


# -- simulate --save-episodes on a small SUMO dataset ----------------------------------------------


@pytest.fixture(scope="module")
def small_ds(tmp_path_factory) -> Path:
    """Two 15 s scenarios of a 2 x 2 grid with traffic lights (seed 4: in one of them a bus drives
    into a stopped car ahead at constant velocity)."""
    out = tmp_path_factory.mktemp("anim") / "ds"
    args = ["generate", "--out", str(out), "--network", "grid", "--seed", "4", "--scenarios", "2"]
    args += ["--horizon-s", "15", "--grid-size", "2", "--warmup-s", "20", "--record-s", "20", "--quiet"]
    args += ["--ego-types", "car,bus,truck"]  # the bus ego of the collision test
    assert main(args) == 0
    return out


def _entries(result: dict) -> dict[str, dict]:
    drop = {"timing", "wall_s"}
    return {e["id"]: {k: v for k, v in e.items() if k not in drop} for e in result["per_scenario"]}


def _outside_m(ep, f: int) -> float:
    """Largest distance [m] of the ego's corners at frame ``f`` outside the drivable area of the
    map saved with the episode (lanes, connectors, junctions)."""
    m = ep.map
    polys = []
    for i, kind in enumerate(m["kind"].tolist()):
        if kind in (LaneKind.LANE, LaneKind.CONNECTOR):
            lo, hi = m["offsets"][i], m["offsets"][i + 1]
            polys.append(shapely.Polygon(np.concatenate([m["left"][lo:hi], m["right"][lo:hi][::-1]])))
    for i, kind in enumerate(m["area_kind"].tolist()):
        if kind in (AreaKind.JUNCTION, AreaKind.DRIVABLE):
            polys.append(shapely.Polygon(m["area_points"][m["area_offsets"][i] : m["area_offsets"][i + 1]]))
    area = shapely.union_all([shapely.make_valid(p) for p in polys])
    c = box_corners(ep.ego[f, :2], ep.ego[f, AgentState.HEADING], *ep.ego_size)
    return float(shapely.distance(area, shapely.points(c)).max())


@pytest.mark.sumo
def test_save_episodes_from_a_pool_and_read_them_back(small_ds, tmp_path):
    from int2planner.store import Dataset

    ds = Dataset(small_ds)
    spec = PlannerSpec("test_animate:Sideways")
    saved = SimulateConfig(
        data=small_ds,
        planner=spec,
        episode=EpisodeConfig(max_steps=STEPS),
        workers=2,
        episodes_dir=tmp_path / "eps",
    )
    result = run_simulation(saved, tmp_path / "res.json")
    plain = run_simulation(
        SimulateConfig(small_ds, spec, EpisodeConfig(max_steps=STEPS)), tmp_path / "p.json"
    )
    assert _entries(result) == _entries(plain)  # saving changes no result (and 2 workers = 1)
    assert "episodes" not in plain and "episodes_dir" not in plain["settings"]

    folder = tmp_path / "eps" / Path(result["settings"]["episodes_dir"]).name
    assert result["settings"]["episodes_dir"] == f"eps/{folder.name}"  # relative to the JSON
    assert folder.name.endswith("_nonreactive") and folder.name.startswith("test_animate_Sideways")
    files = episode_files(json.loads((tmp_path / "res.json").read_text()), tmp_path / "res.json")
    assert set(files) == set(ds.ids())
    assert sorted(p.name for p in folder.iterdir()) == sorted(episode_file_name(i) for i in ds.ids())

    off_road = 0
    for sid, path in files.items():
        with np.load(path, allow_pickle=False) as z:  # plain arrays, no pickle
            assert "meta" in z.files
        ep = load_episode(path)
        sc = ds.get(sid)
        c0, e = sc.current_index, sc.ego_index
        entry = _entries(result)[sid]
        assert ep.scenario_id == sid and ep.meta["planner"] == spec.name and ep.meta["mode"] == "nonreactive"
        assert ep.meta["dataset"] == str(small_ds.resolve()) and ep.meta["map_id"] == sc.map.map_id
        assert ep.steps == STEPS and ep.num_frames == STEPS + 1 and ep.meta["steps"] == entry["steps"]
        assert ep.plans.shape == (STEPS, 80, 3) and (ep.plan_len == 80).all()
        # plan 0 was made at t0: 0.6 m square to the logged heading from the logged pose
        x, y, h = sc.agents.states[e, c0, :3]
        np.testing.assert_allclose(
            ep.plan(0)[0], [x - 0.6 * math.sin(h), y + 0.6 * math.cos(h), h + math.pi / 2]
        )
        np.testing.assert_array_equal(ep.ego[0], sc.agents.states[e, c0])
        others = [i for i in range(sc.agents.num_agents) if i != e]  # non-reactive: the log
        assert ep.agents.ids.tolist() == sc.agents.ids[others].tolist()
        np.testing.assert_array_equal(ep.agents.states, sc.agents.states[others, c0 : c0 + STEPS + 1])
        np.testing.assert_array_equal(ep.agents.valid, sc.agents.valid[others, c0 : c0 + STEPS + 1])
        m = len(sc.traffic_lights.lane_index)
        assert m > 0 and ep.light_states.shape == (m, STEPS + 1) and ep.light_bars.shape == (m, 2, 2)
        np.testing.assert_array_equal(ep.light_states[:, 0], sc.traffic_lights.states[:, c0])
        assert (
            ep.meta["metrics"] == {k: entry[k] for k in ep.meta["metrics"]} and len(ep.meta["metrics"]) == 8
        )
        assert set(ep.events) == {k for k, v in ep.meta["metrics"].items() if v < 1.0}
        da = ep.events.get("drivable_area_compliance")
        if da is not None:  # the ego's corners left the drivable area at this frame, not before
            off_road += 1
            f = da["frame"]
            assert 0 < f <= STEPS
            assert _outside_m(ep, f) >= 0.3 > _outside_m(ep, f - 1)
    assert off_road >= 1  # the bus's episode (known: it is off the road at 0.6 s)


@pytest.mark.sumo
def test_simulate_cli_then_animate_a_collision(small_ds, tmp_path):
    out = tmp_path / "cv.json"
    args = ["simulate", "--data", str(small_ds), "--planner", "constant_velocity", "--out", str(out)]
    args += ["--max-steps", str(STEPS), "--save-episodes", str(tmp_path / "eps"), "--quiet"]
    assert main(args) == 0
    result = json.loads(out.read_text())
    files = episode_files(result, out)
    assert len(files) == 2 and result["settings"]["episodes_dir"] == "eps/constant_velocity_nonreactive"

    hits = []
    for path in files.values():
        ep = load_episode(path)
        ev = ep.events.get("no_ego_at_fault_collisions")
        if ev is None:
            continue
        f = ev["frame"]
        other = next(i for i, a in enumerate(ep.agents.ids.tolist()) if f"with {a} (" in ev["what"])
        a = ep.agents
        ego_box = box_corners(ep.ego[:, :2], ep.ego[:, AgentState.HEADING], *ep.ego_size)
        box = box_corners(a.xy[other], a.heading[other], a.length[other], a.width[other])
        touch = boxes_overlap(ego_box, box) & a.valid[other]
        assert touch[f] and not touch[:f].any()  # the boxes first touch at the event's frame
        hits.append(path)
    assert hits, "the constant-velocity bus of seed 4 drives into the car ahead"

    path = hits[0]
    ep = load_episode(path)
    f = ep.events["no_ego_at_fault_collisions"]["frame"]
    gif = tmp_path / "cv.gif"
    assert main(["animate", str(path), "--out", str(gif)]) == 0
    frames = iio.imread(gif, index=None)
    assert frames.shape[0] == STEPS + 1 and frames.shape[1:3] == (560, 560)

    def fail_pixels(img: np.ndarray) -> int:
        """Pixels of the failure colour above the legend (the banner, the markers, the ego's edge)."""
        red = np.array([int(FAIL_COLOR[i : i + 2], 16) for i in (1, 3, 5)])
        top = img[: int(0.6 * img.shape[0]), :, :3].astype(int)
        return int((np.abs(top - red).max(axis=-1) < 25).sum())

    first = min(e["frame"] for e in ep.events.values() if e["frame"] is not None)
    assert first > 0 and fail_pixels(frames[first - 1]) == 0  # nothing marked before the first failure
    assert fail_pixels(frames[f]) > 2000  # the banner and the marker from the collision on

    assert main(["animate", str(path), "--out", str(tmp_path / "s.gif"), "--stride", "4"]) == 0
    assert iio.imread(tmp_path / "s.gif", index=None).shape[0] == len(range(0, STEPS + 1, 4))

    mp4 = animate_episode(path, tmp_path / "cv.mp4", stride=2)
    import imageio.v2 as iio2

    with iio2.get_reader(mp4, format="FFMPEG") as r:
        assert r.count_frames() == len(range(0, STEPS + 1, 2))


# -- bad input --------------------------------------------------------------------------------------


def _exit_2(capsys, args: list[str], needle: str) -> None:
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("error: ") and needle in err, err


def test_animate_bad_input_exits_2(tmp_path, capsys):
    gif = str(tmp_path / "x.gif")
    _exit_2(capsys, ["animate", str(tmp_path / "none.npz"), "--out", gif], "no such episode file")
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"PK\x03\x04 not a zip at all")
    _exit_2(capsys, ["animate", str(junk), "--out", gif], "not a saved episode")
    other = tmp_path / "other.npz"
    np.savez(other, a=np.zeros(3))
    _exit_2(capsys, ["animate", str(other), "--out", gif], "not a saved episode: no meta")
    arr = tmp_path / "arr.npy"
    np.save(arr, np.zeros(3))
    _exit_2(capsys, ["animate", str(arr), "--out", gif], "not a saved episode")
    pickled = tmp_path / "obj.npz"
    np.savez(pickled, meta=np.array([{"a": 1}], dtype=object))
    _exit_2(capsys, ["animate", str(pickled), "--out", gif], "not a saved episode")
    trunc = tmp_path / "trunc.npz"
    with zipfile.ZipFile(trunc, "w") as z:
        z.writestr("meta.npy", b"\x93NUMPY garbage")
    _exit_2(capsys, ["animate", str(trunc), "--out", gif], "not a saved episode")
    _exit_2(capsys, ["animate", str(other), "--out", str(tmp_path / "x.png")], "expected a .gif or .mp4")
    _exit_2(capsys, ["animate", str(other), "--out", gif, "--stride", "0"], "--stride 0")
