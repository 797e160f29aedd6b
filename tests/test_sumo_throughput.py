"""The faster paths of ``generate`` (issue 13, item 5) give the data of the slower ones."""

from __future__ import annotations

import random
import re
import shutil

import numpy as np
import pytest

from int2planner.sources.sumo import demand, network, tools
from int2planner.sources.sumo import generate as gen

pytestmark = pytest.mark.sumo


@pytest.fixture(scope="module")
def small_net(tmp_path_factory):
    folder = tmp_path_factory.mktemp("net")
    return network.generate_network("grid", 3, folder / "net.net.xml", 3)


def _trips(path) -> str:
    """A trips file without its header comment (it names the program and the date)."""
    return re.sub(r"<!--.*?-->", "", path.read_text(), flags=re.S)


@pytest.mark.parametrize("kind", ["car", "pedestrian"])
def test_random_trips_in_process_writes_what_the_script_writes(small_net, tmp_path, kind):
    vtypes = tmp_path / "vtypes.add.xml"
    demand.write_vtypes(vtypes, np.random.default_rng(0))
    if kind == "car":
        extra = ["--vclass", "passenger", "--insertion-density", "110", "--fringe-factor", "5"]
        extra += ["--min-distance", "150", "--validate", "--remove-loops", "--additional-files", str(vtypes)]
        extra += ["--trip-attributes", 'type="car" departLane="best" departSpeed="max"']
    else:
        extra = ["--pedestrians", "--insertion-density", "45", "--min-distance", "50"]
        extra += ["--max-distance", "600"]
    outs = []
    for how in ("script", "in-process"):
        out = tmp_path / how / f"{kind}.trips.xml"
        out.parent.mkdir()
        args = ["-n", str(small_net), "-o", str(out), "-r", str(out.with_suffix(".rou.xml")), "--seed", "7"]
        args += ["-b", "0", "-e", "60.0", *extra]
        if how == "script":
            tools.run_python_tool("randomTrips.py", args, "randomTrips")
        else:
            state = random.getstate()
            tools.random_trips(args, "randomTrips")
            assert random.getstate() == state  # randomTrips' seeding does not leak into ours
            assert not out.with_suffix(".rou.xml").exists()  # no routes computed for nobody
        outs.append(out)
    assert "<trip" in _trips(outs[0]) or "<person" in _trips(outs[0])
    assert _trips(outs[0]) == _trips(outs[1])


def test_random_trips_in_process_fails_as_the_script_does(small_net, tmp_path):
    args = ["-n", str(small_net), "-o", str(tmp_path / "t.xml"), "--vclass", "no-such-class"]
    with pytest.raises(RuntimeError, match="randomTrips for x failed: .*no-such-class"):
        tools.random_trips(args, "randomTrips for x")


def test_a_network_read_twice_is_parsed_once(small_net, tmp_path):
    copy = tmp_path / "copy.net.xml"
    shutil.copyfile(small_net, copy)
    a = network.read_network(small_net, "m")
    assert network.read_network(copy, "m") is a  # same content, same map id: not parsed again
    b = network.read_network(copy, "other")
    assert b is not a and b.map.map_id == "other"
    assert (b.map.centerline.values == a.map.centerline.values).all()


def test_early_stop_records_only_what_the_quota_needs():
    base = dict(network="grid", seed=6, scenarios=5, grid_size=2, warmup_s=20, record_s=60)
    full = gen.GenerateConfig(**base)
    fast = gen.GenerateConfig(**base, candidates_per_scenario=4)
    assert "candidates_per_scenario" not in full.settings()  # the default: settings as before
    assert fast.settings()["candidates_per_scenario"] == 4
    reports: list[int] = []
    res = gen.run_unit(fast, 0, 5, reports.append)
    assert len(res.scenarios) == 5
    assert res.stats["recorded_s"] < 60 and res.stats["candidates"] >= 20
    assert sum(reports) == gen.run_steps(fast)  # the progress bar still ends at its total
    with pytest.raises(Exception, match="candidates_per_scenario"):
        gen.GenerateConfig(**base, candidates_per_scenario=-1)
