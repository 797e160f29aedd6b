"""Argoverse 2 adapter: forecasting scenario and sensor log against values read from the raw files."""

from __future__ import annotations

import itertools
import json
import shutil

import numpy as np
import pytest

from int2planner.errors import InputError
from int2planner.scenario.lanegraph import route_polyline
from int2planner.scenario.types import AgentType, AreaKind, LaneKind
from int2planner.sources.common import scenarios_from_log
from realdata import real_path

pytest.importorskip("av2")
pa = pytest.importorskip("pyarrow")
import pyarrow.feather as feather  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from int2planner.sources import av2 as av2_source  # noqa: E402

FORECAST_ID = "0a1e6f0a-1817-4a98-b02e-db8c9327d151"
LOG_ID = "adcf7d18-0510-35b0-a2fa-b4cea13a6d76"


@pytest.fixture(scope="module")
def forecast():
    folder = real_path("av2", "forecasting", FORECAST_ID)
    log = av2_source.read_unit(folder)
    (s,), _ = scenarios_from_log(log)
    return folder, log, s


@pytest.fixture(scope="module")
def sensor():
    folder = real_path("av2", "sensor_logs", LOG_ID)
    log = av2_source.read_unit(folder)
    scenarios, _ = scenarios_from_log(log)
    return folder, log, scenarios


def _ego_future_distance_to_route(s) -> float:
    line = route_polyline(s.map, s.route.primary)
    fut = s.ego_states[s.current_index :, :2]
    return float(np.min(np.linalg.norm(fut[:, None] - line[None], axis=-1), axis=1).max())


def test_forecasting_known_values(forecast):
    folder, log, s = forecast
    df = pq.read_table(folder / f"scenario_{FORECAST_ID}.parquet").to_pandas()
    assert log.agent_ids.size == df["track_id"].nunique() == 58
    av = df[df["track_id"] == "AV"].sort_values("timestep")
    assert len(av) == 110
    # one 101-step window from the start: t0 = source step 20
    assert s.agents.num_steps == 101 and s.current_index == 20
    row = av[av["timestep"] == 20].iloc[0]
    np.testing.assert_allclose(s.ego_states[20, :2], [row["position_x"], row["position_y"]], atol=1e-9)
    np.testing.assert_allclose(s.ego_states[20, 3:], [row["velocity_x"], row["velocity_y"]], atol=1e-9)
    assert s.agents.ids[s.ego_index] == "AV"
    in_window = set(df.loc[df["timestep"] <= 100, "track_id"])
    assert set(s.agents.ids.tolist()) == in_window
    types = dict(zip(s.agents.ids.tolist(), s.agents.types.tolist()))
    for tid, typ in df.groupby("track_id")["object_type"].first().items():
        if tid in types and typ == "pedestrian":
            assert types[tid] == AgentType.PEDESTRIAN
        if tid in types and typ == "vehicle":
            assert types[tid] == AgentType.CAR
    # a track that ends inside the window is invalid after its last step
    tid, last = next(
        (t, g["timestep"].max()) for t, g in df.groupby("track_id") if 20 < g["timestep"].max() < 100
    )
    k = s.agents.ids.tolist().index(tid)
    assert s.agents.valid[k, last] and not s.agents.valid[k, last + 1 :].any()


def test_forecasting_map_against_json(forecast):
    folder, _, s = forecast
    raw = json.loads((folder / f"log_map_archive_{FORECAST_ID}.json").read_text())
    m = s.map
    segs = raw["lane_segments"]
    assert m.num_lanes == len(segs) == 71
    assert int(np.sum(m.area_kind == AreaKind.CROSSWALK)) == len(raw["pedestrian_crossings"])
    assert int(np.sum(m.area_kind == AreaKind.DRIVABLE)) == len(raw["drivable_areas"])
    checked = 0
    for lid, seg in segs.items():
        i = m.lane_index[lid]
        expected = {str(x) for x in seg["successors"] if str(x) in m.lane_index}
        assert {m.lane_ids[j] for j in m.successors[i]} == expected
        checked += bool(expected)
        assert (m.kind[i] == LaneKind.CONNECTOR) == seg["is_intersection"]
        if seg["lane_type"] == "BIKE" and not seg["is_intersection"]:
            assert m.kind[i] == LaneKind.BIKE_LANE
        # boundaries: start and end where the JSON's boundaries do
        lb = np.array([[p["x"], p["y"]] for p in seg["left_lane_boundary"]])
        np.testing.assert_allclose(m.left_boundary[i][[0, -1]], lb[[0, -1]], atol=1e-6)
    assert checked > 30
    assert np.isnan(m.speed_limit).all()


def test_forecasting_route_follows_ego(forecast):
    _, _, s = forecast
    assert _ego_future_distance_to_route(s) < 1.5
    m = s.map
    p = s.route.primary.tolist()
    for a, b in itertools.pairwise(p):
        assert b in m.successors[a].tolist() or b in (m.left_neighbor[a], m.right_neighbor[a])


def test_sensor_log_known_values(sensor):
    folder, log, scenarios = sensor
    ann = feather.read_table(folder / "annotations.feather").to_pandas()
    poses = feather.read_table(folder / "city_SE3_egovehicle.feather").to_pandas().set_index("timestamp_ns")
    stamps = np.sort(ann["timestamp_ns"].unique())
    assert log.num_steps == len(stamps) == 156
    assert len(scenarios) == 1  # 15.5 s: one full non-overlapping window
    (s,) = scenarios
    t0 = stamps[20]
    pose = poses.loc[t0]
    np.testing.assert_allclose(s.ego_states[20, :2], [pose["tx_m"], pose["ty_m"]], atol=1e-9)
    r_ego = Rotation.from_quat([pose["qx"], pose["qy"], pose["qz"], pose["qw"]])
    fwd = r_ego.as_matrix()[:, 0]  # heading: the direction of the ego's x axis in the city plane
    assert s.ego_states[20, 2] == pytest.approx(np.arctan2(fwd[1], fwd[0]), abs=1e-9)
    # a cuboid at t0, moved to the city frame independently here
    row = ann[ann["timestamp_ns"] == t0].sort_values("track_uuid").iloc[0]
    k = s.agents.ids.tolist().index(row["track_uuid"])
    city = r_ego.apply([row["tx_m"], row["ty_m"], row["tz_m"]]) + np.array(
        [pose["tx_m"], pose["ty_m"], pose["tz_m"]]
    )
    np.testing.assert_allclose(s.agents.states[k, 20, :2], city[:2], atol=1e-6)
    r_box = r_ego * Rotation.from_quat([row["qx"], row["qy"], row["qz"], row["qw"]])
    yaw = r_box.as_matrix()[:, 0]
    assert s.agents.states[k, 20, 2] == pytest.approx(np.arctan2(yaw[1], yaw[0]), abs=1e-6)
    assert s.agents.length[k] >= row["length_m"] - 1e-5
    n_tracks = ann[ann["timestamp_ns"].isin(stamps[:101])]["track_uuid"].nunique()
    assert s.agents.num_agents == n_tracks + 1  # + the ego
    assert _ego_future_distance_to_route(s) < 1.5


def test_sensor_log_window_stride(sensor):
    _, log, _ = sensor
    scenarios, _ = scenarios_from_log(log, stride=50)
    assert [x.scenario_id for x in scenarios] == [
        f"{LOG_ID}_000",
        f"{LOG_ID}_001",
    ]  # starts 0, 50 (151 <= 156)
    scenarios, _ = scenarios_from_log(log, stride=20)
    assert len(scenarios) == 3  # starts 0, 20, 40
    np.testing.assert_allclose(scenarios[1].ego_states[0], scenarios[0].ego_states[20])


def test_missing_column(tmp_path):
    folder = real_path("av2", "forecasting", FORECAST_ID)
    bad = tmp_path / FORECAST_ID
    bad.mkdir()
    shutil.copy(folder / f"log_map_archive_{FORECAST_ID}.json", bad)
    table = pq.read_table(folder / f"scenario_{FORECAST_ID}.parquet")
    pq.write_table(table.drop(["heading"]), bad / f"scenario_{FORECAST_ID}.parquet")
    with pytest.raises(InputError, match="missing column.*heading") as e:
        av2_source.read_unit(bad)
    assert "scenario_" in str(e.value)


def test_missing_annotation_column_and_pose(tmp_path):
    folder = real_path("av2", "sensor_logs", LOG_ID)
    bad = tmp_path / LOG_ID
    shutil.copytree(folder, bad)
    table = feather.read_table(bad / "annotations.feather")
    feather.write_feather(table.drop(["qw"]), bad / "annotations.feather")
    with pytest.raises(InputError, match="annotations.feather: missing column.*qw"):
        av2_source.read_unit(bad)
    feather.write_feather(table, bad / "annotations.feather")
    poses = feather.read_table(bad / "city_SE3_egovehicle.feather")
    first = table.column("timestamp_ns").to_numpy().min()
    keep = pa.compute.not_equal(poses.column("timestamp_ns"), first)
    feather.write_feather(poses.filter(keep), bad / "city_SE3_egovehicle.feather")
    with pytest.raises(InputError, match=f"no ego pose at annotation timestamp {first}"):
        av2_source.read_unit(bad)


def test_a_file_converts_as_the_log_it_belongs_to(tmp_path, forecast, sensor):
    from int2planner.sources.convert import convert_dataset

    folder, log, _ = forecast
    parquet = folder / f"scenario_{FORECAST_ID}.parquet"
    assert av2_source.find_units(parquet) == [parquet]
    by_file = av2_source.read_unit(parquet)
    assert by_file.agent_ids.tolist() == log.agent_ids.tolist()
    np.testing.assert_array_equal(by_file.states, log.states)
    report = convert_dataset("av2", parquet, tmp_path / "ds")
    assert report.scenarios == 1 and not report.skipped
    s_folder, s_log, _ = sensor
    for f in (s_folder / "annotations.feather", next((s_folder / "map").glob("log_map_archive_*.json"))):
        np.testing.assert_array_equal(av2_source.read_unit(f).states, s_log.states)


def test_a_bad_file_is_named_not_its_folder(tmp_path):
    folder = real_path("av2", "forecasting", FORECAST_ID)
    bad = tmp_path / FORECAST_ID
    shutil.copytree(folder, bad)
    parquet = bad / f"scenario_{FORECAST_ID}.parquet"
    table = pq.read_table(parquet)
    i = table.column_names.index("position_x")
    pq.write_table(table.set_column(i, "position_x", table.column(i).cast(pa.string())), parquet)
    with pytest.raises(InputError, match="column position_x: string values, expected numbers") as e:
        av2_source.read_unit(parquet)
    assert str(e.value).startswith(f"{parquet}: ")
    stray = bad / "README.txt"
    stray.write_text("notes")
    with pytest.raises(InputError, match="not an AV2 input") as e:
        av2_source.read_unit(stray)
    assert str(e.value).startswith(f"{stray}: ")
