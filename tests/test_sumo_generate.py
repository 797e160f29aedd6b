"""Integration tests on real SUMO runs (libsumo in-process): small networks, short runs."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

from int2planner.cli import main
from int2planner.scenario.lanegraph import nearest_lanes
from int2planner.scenario.types import AgentType, LaneKind
from int2planner.sources.sumo import generate as gen
from int2planner.sources.sumo.tools import binary, sumo_env
from int2planner.store import Dataset

pytestmark = pytest.mark.sumo
SMALL = ["--grid-size", "3", "--warmup-s", "40", "--record-s", "40", "--quiet"]


@pytest.fixture(scope="module")
def grid_ds(tmp_path_factory):
    out = tmp_path_factory.mktemp("grid") / "ds"
    assert (
        main(["generate", "--out", str(out), "--network", "grid", "--seed", "5", "--scenarios", "40", *SMALL])
        == 0
    )
    return out


def test_grid_scenarios_validate_and_look_like_traffic(grid_ds):
    ds = Dataset(grid_ds)
    scenarios = list(ds)
    assert len(scenarios) == 40
    types_seen: set[int] = set()
    for s in scenarios:
        s.validate()
        assert s.agents.num_steps == 101 and s.current_index == 20
        ego = s.agents
        # 10 Hz: a step moves no further than the speed allows
        step = np.linalg.norm(np.diff(ego.xy[s.ego_index], axis=0), axis=1)
        assert np.all(step <= 0.1 * ego.speed[s.ego_index, 1:] * 1.5 + 0.3)
        # the ego starts on its primary route's first lane (box centre within the lane)
        first = s.route.primary[:1]
        _, d = nearest_lanes(s.map, ego.xy[s.ego_index, s.current_index], candidates=first)
        assert d[0] < 2.5  # the box centre lies within the lane (plus sublane offsets)
        assert s.map.kind[s.route.primary[0]] in (LaneKind.LANE, LaneKind.CONNECTOR)
        types_seen |= set(ego.types.tolist())
    assert {AgentType.CAR, AgentType.PEDESTRIAN} <= types_seen
    # velocities agree with the motion of the box centres (central differences)
    err = []
    for s in scenarios:
        a = s.agents
        ok = a.valid[:, :-2] & a.valid[:, 1:-1] & a.valid[:, 2:]
        fd = (a.xy[:, 2:] - a.xy[:, :-2]) / 0.2
        err.append(np.linalg.norm(fd - a.velocity[:, 1:-1], axis=-1)[ok])
    err = np.concatenate(err)
    assert np.median(err) < 0.1 and np.percentile(err, 90) < 0.5
    m = scenarios[0].map
    kinds = set(m.kind.tolist())
    assert {LaneKind.LANE, LaneKind.CONNECTOR, LaneKind.CROSSWALK, LaneKind.SIDEWALK} <= kinds
    assert any(len(s.traffic_lights.lane_index) for s in scenarios)
    assert sum(len(s.route.secondary) > 0 for s in scenarios) > len(scenarios) // 2


def test_info_json_has_the_design_keys(grid_ds, capsys):
    assert main(["info", str(grid_ds), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert {"format_version", "source", "scenarios", "types"} <= set(info)
    assert info["scenarios"] == 40 and info["source"] == "sumo"
    assert sum(info["splits"].values()) == 40


def test_same_arguments_give_identical_content(grid_ds, tmp_path):
    out = tmp_path / "again"
    assert (
        main(["generate", "--out", str(out), "--network", "grid", "--seed", "5", "--scenarios", "40", *SMALL])
        == 0
    )
    a, b = Dataset(grid_ds), Dataset(out)
    files_a = a.shard_files + [a.root / f for f in a.manifest["maps"].values()]
    files_b = b.shard_files + [b.root / f for f in b.manifest["maps"].values()]
    for fa, fb in zip(files_a, files_b, strict=True):
        assert fa.read_bytes() == fb.read_bytes(), fa.name


def test_interrupted_generate_resumes_to_the_same_content(tmp_path, monkeypatch):
    # 23 scenarios over runs of at most 10: quotas 8, 8, 7 (uneven, so a resume must not re-plan)
    cfg = gen.GenerateConfig(
        network="grid", seed=6, scenarios=23, grid_size=2, warmup_s=20, record_s=25, max_per_run=10
    )
    straight = tmp_path / "straight"
    gen.generate_dataset(cfg, straight, progress=False)
    out = tmp_path / "ds"
    real = gen.run_unit
    calls: list[int] = []

    def dies_on_second_run(config, run, quota, on_steps=None):
        calls.append(run)
        if run == 1:
            raise KeyboardInterrupt  # the user pressed ctrl-c during run 1
        return real(config, run, quota, on_steps)

    monkeypatch.setattr(gen, "run_unit", dies_on_second_run)
    with pytest.raises(KeyboardInterrupt):
        gen.generate_dataset(cfg, out, progress=False)
    assert main(["info", str(out), "--json"]) == 0  # info reads what is there
    with pytest.raises(Exception, match="incomplete"):
        Dataset(out)
    calls.clear()
    monkeypatch.setattr(gen, "run_unit", lambda c, r, q, o=None: (calls.append(r), real(c, r, q, o))[1])
    manifest = gen.generate_dataset(cfg, out, progress=False)
    assert calls[0] == 1 and 0 not in calls  # run 0 was not redone
    assert manifest["complete"] and manifest["scenarios"] == 23
    assert sorted(Dataset(out).ids()) == sorted(Dataset(straight).ids())
    for a, b in zip(Dataset(straight).shard_files, Dataset(out).shard_files, strict=True):
        assert a.read_bytes() == b.read_bytes()


def test_a_run_reports_every_sumo_step_as_it_goes():
    cfg = gen.GenerateConfig(network="grid", seed=6, scenarios=5, grid_size=2, warmup_s=20, record_s=25)
    reports: list[int] = []
    res = gen.run_unit(cfg, 0, 5, reports.append)
    assert sum(reports) == gen.run_steps(cfg) == 450  # 20 s + 25 s at 0.1 s
    assert len(reports) >= 4 and max(reports) <= 100  # several times during the run, not once at its end
    assert res.scenarios


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--network", "{tmp}/missing.net.xml"], "file not found"),
        (["--network", "{tmp}/bad.net.xml"], "malformed SUMO network"),
        (["--network", "highway"], "unknown network kind"),
        (["--scenarios", "0"], "--scenarios 0: must be at least 1"),
        (["--out", "{tmp}/file/ds"], "not writable|is not a folder"),
    ],
    ids=["missing-net", "malformed-net", "unknown-kind", "zero-scenarios", "unwritable-out"],
)
def test_bad_input_exits_2_and_writes_nothing(tmp_path, capsys, args, message):
    (tmp_path / "bad.net.xml").write_text("<net><edge id='a'><lane id='a_0' shape='0,0 10")
    (tmp_path / "file").write_text("not a folder")
    out = tmp_path / "out"
    argv = ["generate", "--out", str(out), "--scenarios", "5", *SMALL]
    argv += [a.format(tmp=tmp_path) for a in args]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ")
    assert __import__("re").search(message, err[0])
    assert "Traceback" not in err[0]
    assert not out.exists()


@pytest.fixture(scope="module")
def osm_net(tmp_path_factory):
    """The OpenStreetMap extract in tests/data/osm converted with netconvert."""
    from pathlib import Path

    osm = Path(__file__).parent / "data" / "osm" / "helsinki_centre.osm"
    net = tmp_path_factory.mktemp("osm") / "helsinki.net.xml"
    env = sumo_env()
    env["PROJ_LIB"] = str(Path(env["SUMO_HOME"]) / "data" / "proj")
    subprocess.run(
        [
            binary("netconvert"),
            "--osm-files",
            str(osm),
            "-o",
            str(net),
            "--geometry.remove",
            "--ramps.guess",
            "--junctions.join",
            "--tls.guess-signals",
            "--tls.discard-simple",
            "--tls.join",
            "--tls.ignore-internal-junction-jam",
            "--sidewalks.guess",
            "--crossings.guess",
            "--no-warnings",
        ],
        check=True,
        capture_output=True,
        env=env,
    )
    return net


def test_openstreetmap_network_generates_valid_scenarios(osm_net, tmp_path):
    out = tmp_path / "ds"
    assert (
        main(
            [
                "generate",
                "--out",
                str(out),
                "--network",
                str(osm_net),
                "--seed",
                "1",
                "--scenarios",
                "20",
                "--warmup-s",
                "60",
                "--record-s",
                "40",
                "--quiet",
            ]
        )
        == 0
    )
    ds = Dataset(out)
    assert len(ds) == 20
    for s in ds:
        s.validate()
    assert ds.manifest["settings"]["network_sha256"]


def test_closed_loop_windows_restart_sumo(tmp_path):
    """A 15 s window carries a SUMO state; loading it and stepping once reproduces step 0."""
    import gzip

    import libsumo as ls

    from int2planner.sources.sumo.recorder import sumo_options

    out = tmp_path / "ds"
    assert (
        main(
            [
                "generate",
                "--out",
                str(out),
                "--network",
                "grid",
                "--seed",
                "4",
                "--scenarios",
                "3",
                "--horizon-s",
                "15",
                "--grid-size",
                "3",
                "--warmup-s",
                "40",
                "--record-s",
                "60",
                "--quiet",
            ]
        )
        == 0
    )
    ds = Dataset(out)
    s = next(iter(ds))
    assert s.agents.num_steps == 171 and s.restart is not None
    net = tmp_path / "net.net.xml"
    net.write_bytes(gzip.decompress(ds.map_file(s.map.map_id, ".net.xml.gz").read_bytes()))
    state = tmp_path / "state.xml"
    state.write_bytes(gzip.decompress(s.restart.state_xml_gz))
    ls.start([binary("sumo"), "-n", str(net), *sumo_options(0)])
    try:
        ls.simulation.loadState(str(state))
        assert ls.simulation.getTime() == pytest.approx(s.restart.sim_time_s)
        errors = []
        for k in range(5):
            ls.simulationStep()
            vehicles, persons = set(ls.vehicle.getIDList()), set(ls.person.getIDList())
            for i, aid in enumerate(s.agents.ids.tolist()):
                if not s.agents.valid[i, k]:
                    continue
                api = ls.person if aid in persons else ls.vehicle
                assert aid in vehicles | persons, f"{aid} missing after restart"
                front = np.array(api.getPosition(aid))
                h = np.radians(90 - api.getAngle(aid))
                centre = front - api.getLength(aid) / 2 * np.array([np.cos(h), np.sin(h)])
                errors.append(np.linalg.norm(centre - s.agents.xy[i, k]))
    finally:
        ls.close()
    errors = np.array(errors)
    assert np.median(errors) < 0.01
    assert np.mean(errors < 0.05) > 0.75


def test_render_draws_a_scenario(grid_ds, tmp_path):
    import matplotlib.image as mpimg

    sid = Dataset(grid_ds).ids()[0]
    png = tmp_path / "x.png"
    assert main(["render", "--data", str(grid_ds), "--scenario", sid, "--out", str(png)]) == 0
    img = mpimg.imread(png)
    assert img.shape[0] > 400 and img.std() > 0.05  # not blank
    assert main(["render", "--data", str(grid_ds), "--scenario", "nope", "--out", str(png)]) == 2


def test_generate_two_workers_matches_one(grid_ds, tmp_path):
    out = tmp_path / "w2"
    assert (
        main(
            [
                "generate",
                "--out",
                str(out),
                "--network",
                "grid",
                "--seed",
                "5",
                "--scenarios",
                "40",
                "--workers",
                "2",
                *SMALL,
            ]
        )
        == 0
    )
    a = sorted(s.scenario_id for s in Dataset(grid_ds))
    b = sorted(s.scenario_id for s in Dataset(out))
    assert a == b


@pytest.mark.parametrize("kind", ["grid", "random"])
def test_default_settings_give_200_valid_scenarios_of_many_types(kind, tmp_path, capsys):
    """The issue's acceptance run: a 5x5 grid and a random network, 200 scenarios each."""
    out = tmp_path / kind
    assert (
        main(
            ["generate", "--out", str(out), "--network", kind, "--seed", "0", "--scenarios", "200", "--quiet"]
        )
        == 0
    )
    ds = Dataset(out)
    for s in ds:
        s.validate()
    assert len(ds) == 200
    assert len(ds.manifest["types"]) >= 8
