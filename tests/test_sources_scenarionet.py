"""ScenarioNet adapter: the restricted unpickler, conversion of the real nuScenes samples,
geometric connectivity, resampling to 10 Hz, bad files."""

from __future__ import annotations

import itertools
import pickle
import pickletools

import numpy as np
import pytest

from int2planner.errors import InputError
from int2planner.scenario.lanegraph import route_polyline
from int2planner.scenario.types import AgentType, LaneKind
from int2planner.sources import scenarionet
from int2planner.sources.common import scenarios_from_log
from int2planner.sources.convert import convert_dataset
from int2planner.sources.safe_pickle import UnsafePickleError, safe_loads
from realdata import real_path

SCENE = "sd_nuscenes_v1.0-mini_scene-0553.pkl"


class _CreatesFile:
    """Unpickling this with plain pickle would run open(path, 'w'), creating the file."""

    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (open, (str(self.path), "w"))


# ---------------------------------------------------------------------------------------------
# the restricted unpickler


def test_safe_loads_numpy_and_containers():
    data = {
        "a": np.arange(6, dtype=np.float32).reshape(2, 3),
        "b": [np.int64(3), np.float64(1.5), np.bool_(True)],
        "c": ("x", {1, 2}, frozenset({3}), None, b"raw"),
        "d": np.array(["lane", "edge"]),
    }
    for proto in (2, 4, 5):
        out = safe_loads(pickle.dumps(data, protocol=proto))
        np.testing.assert_array_equal(out["a"], data["a"])
        assert out["a"].dtype == np.float32
        assert out["b"] == [3, 1.5, True] and out["c"] == data["c"]
        assert out["d"].tolist() == ["lane", "edge"]


@pytest.mark.parametrize(
    "payload",
    [
        pickle.dumps(print),
        pickle.dumps(np.load),
        b"cos\nsystem\n(S'echo hi'\ntR.",
        b"cbuiltins\neval\n(S'1+1'\ntR.",
        b"cnumpy\nload\n.",
    ],
    ids=["print", "numpy.load", "os.system", "eval", "numpy-global"],
)
def test_safe_loads_refuses_other_globals(payload):
    with pytest.raises(UnsafePickleError, match="disallowed global"):
        safe_loads(payload)


def test_disallowed_global_is_never_executed(tmp_path):
    marker = tmp_path / "pwned"
    evil = tmp_path / "sd_evil.pkl"
    evil.write_bytes(pickle.dumps({"id": "x", "metadata": {"x": _CreatesFile(marker)}}))
    assert any(op.name == "STACK_GLOBAL" for op, _, _ in pickletools.genops(evil.read_bytes()))
    with pytest.raises(InputError, match="refused to unpickle.*disallowed global io.open") as e:
        scenarionet.read_file(evil)
    assert str(evil) in str(e.value)
    assert not marker.exists()


# ---------------------------------------------------------------------------------------------
# the real nuScenes scenes


@pytest.fixture(scope="module")
def scene():
    path = real_path("scenarionet", SCENE)
    raw = scenarionet.load(path)
    log = scenarionet.read_file(path)
    (s,), _ = scenarios_from_log(log)
    return raw, log, s


def test_known_values(scene):
    raw, _, s = scene
    assert s.scenario_id == "scene-0553" and s.source == "scenarionet"
    ego_raw = raw["tracks"]["ego"]["state"]
    np.testing.assert_allclose(s.ego_states[20, :2], ego_raw["position"][20, :2], atol=1e-9)
    np.testing.assert_allclose(s.ego_states[20, 2], ego_raw["heading"][20], atol=1e-9)
    assert s.agents.ids[s.ego_index] == "ego"
    # the ego's size is written swapped (1.73 m long, 4.08 m wide) and comes back the right way
    assert ego_raw["length"][0, 0] == pytest.approx(1.73)
    assert s.agents.length[s.ego_index] == pytest.approx(4.08) and s.agents.width[
        s.ego_index
    ] == pytest.approx(1.73)
    window_valid = {k for k, t in raw["tracks"].items() if np.asarray(t["state"]["valid"])[:101].any()}
    assert set(s.agents.ids.tolist()) == window_valid
    types = dict(zip(s.agents.ids.tolist(), s.agents.types.tolist()))
    for k, t in raw["tracks"].items():
        if k in types and t["metadata"]["type"] == "vehicle.bus.rigid":
            assert types[k] == AgentType.BUS
        if k in types and t["metadata"]["type"] == "movable_object.barrier":
            assert types[k] == AgentType.STATIC
    lanes = {k for k, f in raw["map_features"].items() if f["type"] == "LANE_SURFACE_STREET"}
    assert set(s.map.lane_ids.tolist()) == lanes
    k = next(k for k, f in raw["map_features"].items() if "speed_limit_kmh" in f)
    assert s.map.speed_limit[s.map.lane_index[k]] == pytest.approx(
        raw["map_features"][k]["speed_limit_kmh"] / 3.6
    )


def test_boundaries_from_polygons(scene):
    raw, _, s = scene
    m = s.map
    from matplotlib.path import Path as MplPath

    k = next(k for k, f in raw["map_features"].items() if "polygon" in f and f["type"].startswith("LANE"))
    i = m.lane_index[k]
    poly = MplPath(np.asarray(raw["map_features"][k]["polygon"])[:, :2])
    mid_l, mid_r = m.left_boundary[i], m.right_boundary[i]
    inner = slice(1, -1)
    # the boundaries lie on the polygon's outline: just inside the polygon, near its edge
    for b in (mid_l[inner], mid_r[inner]):
        toward_center = (
            b
            + 0.05
            * (m.centerline[i][inner] - b)
            / np.linalg.norm(m.centerline[i][inner] - b, axis=1)[:, None]
        )
        assert poly.contains_points(toward_center).mean() > 0.9
    width = np.linalg.norm(mid_l - mid_r, axis=1)
    assert 2.0 < np.median(width) < 5.0


def test_inferred_connectivity(scene):
    _, _, s = scene
    m = s.map
    assert len(m.successors.values) > 0.5 * m.num_lanes
    src = m.successors.item_index
    for a, b in zip(src.tolist(), m.successors.values.tolist()):
        gap = np.linalg.norm(m.centerline[a][-1] - m.centerline[b][0])
        assert gap <= 1.0, (m.lane_ids[a], m.lane_ids[b], gap)
    for i in np.flatnonzero(m.left_neighbor >= 0):
        j = m.left_neighbor[i]
        c = m.centerline[i]
        d = [
            np.min(np.linalg.norm(m.centerline[j] - c[int(f * (len(c) - 1))], axis=1))
            for f in (0.25, 0.5, 0.75)
        ]
        assert 1.5 < np.median(d) < 6.0  # a lane width away (lanes may merge, so not at every station)
    # the primary route is connected through successors or lane changes
    p = s.route.primary.tolist()
    for a, b in itertools.pairwise(p):
        assert b in m.successors[a].tolist() or b in (m.left_neighbor[a], m.right_neighbor[a])
    assert m.kind[p[0]] == LaneKind.LANE


def test_ego_future_lies_on_primary_route(scene):
    _, _, s = scene
    line = route_polyline(s.map, s.route.primary)
    fut = s.ego_states[s.current_index :, :2]
    assert np.min(np.linalg.norm(fut[:, None] - line[None], axis=-1), axis=1).max() < 2.0


def test_20hz_source_is_resampled(tmp_path, scene):
    raw, _, _ = scene
    fast = dict(raw)
    fast["metadata"] = {**raw["metadata"], "ts": np.arange(raw["length"]) * 0.05}
    p = tmp_path / "sd_fast.pkl"
    p.write_bytes(pickle.dumps(fast, protocol=4))
    (s,), _ = scenarios_from_log(scenarionet.read_file(p))
    assert s.agents.num_steps == 101
    ego = raw["tracks"]["ego"]["state"]["position"]
    np.testing.assert_allclose(s.ego_states[20, :2], ego[40, :2], atol=1e-9)  # t0 = 2.0 s = source step 40
    np.testing.assert_allclose(s.ego_states[100, :2], ego[200, :2], atol=1e-9)


def test_bad_files(tmp_path, scene):
    raw, _, _ = scene
    trunc = tmp_path / "sd_trunc.pkl"
    trunc.write_bytes(pickle.dumps(raw)[:1000])
    with pytest.raises(InputError, match="not a readable pickle"):
        scenarionet.read_file(trunc)
    nomap = tmp_path / "sd_nomap.pkl"
    nomap.write_bytes(pickle.dumps({k: v for k, v in raw.items() if k != "map_features"}))
    with pytest.raises(InputError, match="no 'map_features'"):
        scenarionet.read_file(nomap)
    listfile = tmp_path / "sd_list.pkl"
    listfile.write_bytes(pickle.dumps([1, 2]))
    with pytest.raises(InputError, match="expected a dict"):
        scenarionet.read_file(listfile)


def test_folder_with_good_and_bad_files(tmp_path):
    src = real_path("scenarionet")
    folder = tmp_path / "in"
    folder.mkdir()
    for f in src.glob("*.pkl"):
        (folder / f.name).symlink_to(f)
    marker = tmp_path / "pwned"
    (folder / "sd_evil.pkl").write_bytes(pickle.dumps({"m": _CreatesFile(marker)}))
    (folder / "dataset_summary.pkl").write_bytes(pickle.dumps({"index": 1}))  # ScenarioNet index file
    report = convert_dataset("scenarionet", folder, tmp_path / "ds")
    assert report.scenarios == 2 and report.converted == 2
    assert [(p.name, "disallowed global io.open" in r) for p, r in report.skipped] == [("sd_evil.pkl", True)]
    assert not marker.exists()


# ---------------------------------------------------------------------------------------------
# what real ScenarioNet files hold, and what the unpickler may allocate


@pytest.mark.parametrize("protocol", [2, 4, 5])
def test_waymo_derived_file_with_defaultdict_converts(tmp_path, protocol):
    """ScenarioNet's Waymo converter writes summaries as defaultdict(int, ...)."""
    import collections

    from malformed_corpus import sn_scenario

    d = sn_scenario("waymo-derived")
    d["metadata"]["coordinate"] = "waymo"
    d["metadata"]["number_summary"] = {
        "num_moving_objects_each_type": collections.defaultdict(int, {"VEHICLE": 1}),
        "object_types": {"VEHICLE", "PEDESTRIAN"},
    }
    d["metadata"]["object_summary"] = collections.defaultdict(dict, {"ego": {"type": "VEHICLE"}})
    path = tmp_path / "sd_waymo_1.pkl"
    path.write_bytes(pickle.dumps(d, protocol=protocol))
    raw = scenarionet.load(path)
    counts = raw["metadata"]["number_summary"]["num_moving_objects_each_type"]
    assert type(counts) is collections.defaultdict and counts.default_factory is int
    assert counts["VEHICLE"] == 1 and counts["CYCLIST"] == 0
    assert type(raw["tracks"]["ego"]["state"]["position"]) is np.ndarray  # not a loading subtype
    (s,), _ = scenarios_from_log(scenarionet.read_file(path))
    assert s.scenario_id == "waymo-derived"


@pytest.mark.parametrize("factory", [int, float, str, bool, list, dict, set, tuple, bytes])
def test_defaultdict_of_each_builtin_factory(factory):
    import collections

    for protocol in (0, 2, 4, 5):
        out = safe_loads(pickle.dumps(collections.defaultdict(factory, {"k": factory()}), protocol=protocol))
        assert out.default_factory is factory and out["missing"] == factory()


@pytest.mark.parametrize(
    "payload, message",
    [
        (b"\x80\x02cnumpy\nndarray\n(J\x00\xca\x9a;\x85tR.", "numpy.ndarray may not be called"),
        (b"\x80\x02cbuiltins\nstr\n(K\x01tR.", "builtins.str may not be called"),
        (b"\x80\x02ccollections\ndefaultdict\ncnumpy.core.multiarray\nscalar\n\x85R.", "not a builtin type"),
        (b"\x80\x02cbuiltins\nbytes\n(J\x00\xca\x9a;tR.", r"bytes\(\) would allocate 1000000000 bytes"),
        (b"\x80\x02cbuiltins\nset\n(cbuiltins\nrange\n(J\x00\x00\x10\x00tRtR.", "would allocate"),
    ],
    ids=["ndarray-called", "str-called", "defaultdict-scalar", "bytes-1gb", "set-range"],
)
def test_unpickler_refuses_calls_and_oversize_requests(payload, message):
    with pytest.raises(UnsafePickleError, match=message):
        safe_loads(payload)


def test_allocation_budget_grows_with_the_file():
    from int2planner.sources.safe_pickle import ALLOC_FACTOR, ALLOC_SLACK, budget_for

    assert budget_for(1000) == ALLOC_FACTOR * 1000 + ALLOC_SLACK
    small = pickle.dumps(bytearray(100_000), protocol=2)  # counted: 100 kB in a ~100 kB pickle
    assert safe_loads(small) == bytearray(100_000)
    ask = b"\x80\x02cbuiltins\nbytearray\nJ\x00\x00\x20\x00\x85R."  # bytearray(2 MiB) in 29 bytes
    with pytest.raises(UnsafePickleError, match="bytearray"):
        safe_loads(ask)
    padded = ask[:2] + b"N0" * (1 << 16) + ask[2:]  # the same call in a 128 kB file: within budget
    assert len(safe_loads(padded)) == 2 << 20


def test_numpy_arrays_of_every_protocol_come_back_plain():
    arrays = {
        "f": np.arange(12.0).reshape(3, 4),
        "fortran": np.asfortranarray(np.arange(6).reshape(2, 3)),
        "obj": np.array([np.arange(2), "x", None], dtype=object),
        "empty": np.zeros((0, 3), np.float32),
        "str": np.array(["lane", "edge"]),
    }
    for protocol in range(6):
        out = safe_loads(pickle.dumps(arrays, protocol=protocol))
        for k, v in arrays.items():
            assert type(out[k]) is np.ndarray and out[k].dtype == v.dtype and out[k].shape == v.shape
        np.testing.assert_array_equal(out["fortran"], arrays["fortran"])
        assert type(out["obj"][0]) is np.ndarray


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda d: d.update(map_features=list(d["map_features"].values())), "map_features: a list"),
        (
            lambda d: next(f for f in d["map_features"].values() if "polyline" in f).update(
                polyline=np.zeros(7)
            ),
            "polyline: shape (7,)",
        ),
        (
            lambda d: d["tracks"]["ego"]["state"]["position"].__setitem__((30, 1), np.nan),
            "tracks['ego'] state position: NaN at index (30, 1)",
        ),
    ],
    ids=["map-features-list", "polyline-1d", "ego-nan"],
)
def test_real_scene_mutated_names_the_field(tmp_path, capsys, mutate, message):
    from int2planner.cli import main

    raw = scenarionet.load(real_path("scenarionet", "sd_nuscenes_v1.0-mini_scene-1100.pkl"))
    mutate(raw)
    bad = tmp_path / "sd_bad.pkl"
    bad.write_bytes(pickle.dumps(raw, protocol=4))
    assert main(["convert", "scenarionet", str(bad), "--out", str(tmp_path / "ds")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(bad) in err and message in err and "Traceback" not in err
