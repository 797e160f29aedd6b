"""ONNX export and ``--runtime onnx``: plans equal torch's within 1e-3 m on real and hand-made
scenarios (a tiny model and the bundled one), the export's names and metadata, the cache, and bad
input (exit 2, one line).

Each export traces the network (tens of seconds on a busy 2-core machine), so there are two: the
tiny model's (through the ``export`` command) and the bundled model's (the cache in a temp dir).
"""

from __future__ import annotations

import contextlib
import json
import shutil
from dataclasses import replace

import numpy as np
import pytest
import torch

pytest.importorskip("onnxruntime")
pytest.importorskip("onnxscript")

from int2planner.cli import main
from int2planner.features import FeatureBuilder, IntentionPoints, collate
from int2planner.model import Int2PlannerModel, get_preset
from int2planner.model.io import load_model, save_model
from int2planner.model.onnx import (
    FORMAT,
    INPUTS,
    ONNX_FILE,
    OnnxModel,
    _fresh,
    file_sha256,
    output_names,
    read_metadata,
)
from int2planner.planners import planner_initialization_from_scenario, planner_input_from_scenario
from int2planner.planners.int2planner import DEFAULT_CHECKPOINT, Int2Planner
from int2planner.scenario.types import AgentType
from int2planner.store import DatasetWriter
from scenes import scenario, straight
from synthetic_scenes import make_scenario

TOL_M = 1e-3  # the bound on plan differences
TINY = get_preset("tiny")


def _hand_scenes():
    """Hand-made scenes: the ego alone (one agent row: the padded path), with a lead car and a
    pedestrian, and turning left behind a car."""
    lead = (straight(30.0, 0.0, 6.0), AgentType.CAR, 4.5, 1.9)
    walker = (straight(60.0, -3.0, 1.2), AgentType.PEDESTRIAN, 0.5, 0.5)
    side = (straight(10.0, 3.5, 9.0), AgentType.CAR, 4.5, 1.9)
    return [
        scenario(straight(5.0, 0.0, 8.0)),
        scenario(straight(0.0, 0.0, 10.0), others=[lead, walker]),
        scenario(straight(0.0, 3.5, 7.0), others=[side], primary=["A_1", ":J_L", "C_0"]),
    ]


def _real_scenes():
    """The two nuScenes scenes of shared/data/real (skipped where it is absent)."""
    from int2planner.sources import scenarionet
    from int2planner.sources.common import scenarios_from_log
    from realdata import real_path

    out = []
    for path in sorted(real_path("scenarionet").glob("*.pkl")):
        scs, _ = scenarios_from_log(scenarionet.read_file(path))
        out += scs
    return out


def _scenes():
    return [make_scenario(seed=s) for s in range(3)] + _hand_scenes()


def _compare(torch_planner: Int2Planner, onnx_planner: Int2Planner, scenes) -> float:
    """Largest plan difference [m] over ``scenes``; asserts the rest of the outputs agree."""
    worst = 0.0
    for sc in scenes:
        for p in (torch_planner, onnx_planner):
            p.initialize(planner_initialization_from_scenario(sc))
        pi = planner_input_from_scenario(sc)
        a, b = torch_planner.infer(pi), onnx_planner.infer(pi)
        worst = max(worst, float(np.abs(a.plans - b.plans).max()))
        assert a.best == b.best
        np.testing.assert_allclose(a.plan_scores, b.plan_scores, atol=1e-4)
        assert (a.predictions is None) == (b.predictions is None)
        if a.predictions is not None:
            np.testing.assert_allclose(a.predictions, b.predictions, atol=TOL_M)
            np.testing.assert_array_equal(a.prediction_agents, b.prediction_agents)
        if a.plan_velocities is not None:
            np.testing.assert_allclose(a.plan_velocities, b.plan_velocities, atol=1e-2)
        ta, tb = torch_planner.compute_trajectory(pi), onnx_planner.compute_trajectory(pi)
        np.testing.assert_allclose(ta.xy, tb.xy, atol=TOL_M)
    return worst


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A tiny model's run folder, exported by ``int2planner export`` to RUN/model.onnx (which is
    also where ``--runtime onnx`` looks for its cache)."""
    run = tmp_path_factory.mktemp("tiny") / "run"
    torch.manual_seed(0)
    pts = IntentionPoints.default(TINY.features.num_agent_modes, TINY.features.num_ego_intentions)
    save_model(run, Int2PlannerModel(TINY).eval(), TINY, pts)
    assert main(["export", "--out", str(run / ONNX_FILE), "--checkpoint", str(run)]) == 0
    return run


@pytest.fixture(scope="module")
def temp_cache(tmp_path_factory):
    """The temp dir of the export cache, for this module only."""
    import tempfile

    before = tempfile.tempdir
    tempfile.tempdir = str(tmp_path_factory.mktemp("cache"))
    yield tempfile.tempdir
    tempfile.tempdir = before


def test_export_names_metadata_and_sidecar(tiny_run):
    import onnxruntime as ort

    path = tiny_run / ONNX_FILE
    s = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    assert [i.name for i in s.get_inputs()] == list(INPUTS)
    assert [o.name for o in s.get_outputs()] == list(output_names(TINY))
    assert output_names(TINY) == (
        "plans",
        "plan_logits",
        "predictions",
        "prediction_logits",
        "plan_velocities",
    )
    shapes = {i.name: i.shape for i in s.get_inputs()}
    assert all(isinstance(shape[0], str) for shape in shapes.values())  # dynamic batch
    assert isinstance(shapes["agents"][1], str) and isinstance(shapes["map_polylines"][1], str)
    meta = read_metadata(path)
    side = json.loads((tiny_run / (ONNX_FILE + ".json")).read_text())
    assert meta == side
    assert meta["format"] == FORMAT and meta["config"] == TINY.to_dict()
    assert meta["inputs"] == list(INPUTS) and meta["outputs"] == list(output_names(TINY))
    assert meta["weights_sha256"] == file_sha256(tiny_run / "model.safetensors")


def test_tiny_model_plans_equal_torch_on_scenarios(tiny_run):
    torch.set_num_threads(1)
    before = (tiny_run / ONNX_FILE).stat().st_mtime_ns
    onnx_planner = Int2Planner(tiny_run, runtime="onnx")
    assert onnx_planner.session is not None and onnx_planner.session.path == tiny_run / ONNX_FILE
    assert (tiny_run / ONNX_FILE).stat().st_mtime_ns == before  # the export was fresh: reused
    worst = _compare(Int2Planner(tiny_run), onnx_planner, _scenes())
    assert worst <= TOL_M


def test_tiny_model_plans_equal_torch_on_real_scenes(tiny_run):
    scenes = _real_scenes()
    worst = _compare(Int2Planner(tiny_run), Int2Planner(tiny_run, runtime="onnx"), scenes)
    assert worst <= TOL_M


def test_dynamic_batch_and_threads(tiny_run):
    loaded = load_model(tiny_run)
    model = OnnxModel(tiny_run / ONNX_FILE, TINY, threads=2)
    assert model.threads == 2
    builder = FeatureBuilder(TINY.features, loaded.intentions)
    batch = collate([builder.build_from_scenario(sc) for sc in _scenes()])  # six samples
    with torch.no_grad():
        ref = loaded.model(batch)
    got = model(batch)
    assert got.plans[-1].shape == ref.plans[-1].shape
    assert float((got.plans[-1] - ref.plans[-1]).abs().max()) <= TOL_M
    assert float((got.predictions[-1] - ref.predictions[-1]).abs().max()) <= TOL_M
    assert torch.equal(got.plan_logits[-1].argmax(-1), ref.plan_logits[-1].argmax(-1))


def test_bundled_model_plans_equal_torch(temp_cache):
    torch.set_num_threads(1)
    onnx_planner = Int2Planner(DEFAULT_CHECKPOINT, runtime="onnx")
    path = onnx_planner.session.path
    assert str(path).startswith(temp_cache)  # nothing is written into the package
    assert not (DEFAULT_CHECKPOINT / ONNX_FILE).exists()
    scenes = [make_scenario(seed=0), *_hand_scenes()[1:]]
    with contextlib.suppress(pytest.skip.Exception):  # without shared/data/real: the others
        scenes += _real_scenes()[:1]
    assert _compare(Int2Planner(DEFAULT_CHECKPOINT), onnx_planner, scenes) <= TOL_M
    again = Int2Planner(DEFAULT_CHECKPOINT, runtime="onnx")  # from the cache
    assert again.session.path == path


def test_stale_cache_is_made_again(tiny_run, tmp_path):
    """A cached export of other weights (a retrained run) is not fresh."""
    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    sha = file_sha256(run / "model.safetensors")
    assert _fresh(run / ONNX_FILE, TINY, sha)
    torch.manual_seed(1)
    save_model(run, Int2PlannerModel(TINY), TINY, load_model(run).intentions)
    new_sha = file_sha256(run / "model.safetensors")
    assert new_sha != sha and not _fresh(run / ONNX_FILE, TINY, new_sha)
    other = replace(TINY, model=replace(TINY.model, iterations=1))
    assert not _fresh(run / ONNX_FILE, other, sha)


def _dataset(path):
    scs = [replace(s, scenario_id=f"s{k}") for k, s in enumerate(_hand_scenes())]
    w = DatasetWriter(path, source="test", settings={})
    w.add_map(scs[0].map)
    w.write_shard(scs, ["val"] * len(scs), unit="u0")
    w.finish()
    return path


def test_evaluate_with_the_onnx_runtime(tiny_run, tmp_path):
    data = _dataset(tmp_path / "ds")
    res = {}
    for runtime in ("torch", "onnx"):
        out = tmp_path / f"{runtime}.json"
        args = ["evaluate", "--data", str(data), "--planner", "int2planner", "--checkpoint", str(tiny_run)]
        assert main([*args, "--out", str(out), "--quiet", "--runtime", runtime]) == 0
        res[runtime] = json.loads(out.read_text())
    assert res["onnx"]["scenarios"] == 3 and not res["onnx"]["failed"]
    assert res["onnx"]["plan_ade"] == pytest.approx(res["torch"]["plan_ade"], abs=TOL_M)
    assert res["onnx"]["pred_minade6"] == pytest.approx(res["torch"]["pred_minade6"], abs=TOL_M)


def test_simulate_passes_the_runtime_to_its_workers(tiny_run, tmp_path):
    from int2planner.simulation.runner import PlannerSpec, SimulateConfig

    spec = PlannerSpec("int2planner", str(tiny_run), "onnx")
    planner = spec.build()
    assert isinstance(planner, Int2Planner) and planner.session is not None
    torch_header = SimulateConfig(data=tmp_path, planner=PlannerSpec("int2planner", str(tiny_run))).header()
    assert "runtime" not in torch_header  # old torch runs keep resuming
    assert SimulateConfig(data=tmp_path, planner=spec).header()["runtime"] == "onnx"


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_export_bad_input_exits_2(tmp_path, capsys):
    (tmp_path / "file").write_text("")
    cases = [
        (["--out", str(tmp_path / "m.onnx"), "--checkpoint", str(tmp_path / "nope")], "--checkpoint"),
        (["--out", str(tmp_path / "empty" / "m.onnx"), "--checkpoint", str(tmp_path)], "missing"),
        (["--out", str(tmp_path / "file" / "m.onnx")], "cannot write"),  # a folder that is a file
        (["--out", str(tmp_path)], ".onnx"),  # a folder
        (["--out", str(tmp_path / "m.txt")], ".onnx"),
    ]
    (tmp_path / "empty").mkdir()
    for args, message in cases:
        assert main(["export", *args]) == 2, args
        line = _one_error_line(capsys)
        assert message in line, line
    assert not list(tmp_path.glob("**/*.onnx"))


def test_runtime_bad_input_exits_2(tiny_run, tmp_path, capsys):
    data = _dataset(tmp_path / "ds")
    # a run of another config (one decoder iteration) with the tiny run's export
    other_cfg = replace(TINY, model=replace(TINY.model, iterations=1))
    other = tmp_path / "other"
    save_model(other, Int2PlannerModel(other_cfg), other_cfg, load_model(tiny_run).intentions)
    garbage = tmp_path / "garbage.onnx"
    garbage.write_bytes(b"\x00not an onnx model" * 10)
    retrained = tmp_path / "retrained"
    shutil.copytree(tiny_run, retrained)
    torch.manual_seed(3)
    save_model(retrained, Int2PlannerModel(TINY), TINY, load_model(tiny_run).intentions)
    export = str(tiny_run / ONNX_FILE)
    base = ["evaluate", "--data", str(data), "--out", str(tmp_path / "r.json"), "--quiet"]
    cases = [
        (["--planner", "int2planner", "--checkpoint", str(other), "--runtime", "onnx", "--onnx", export],
         "another config"),
        (["--planner", "int2planner", "--checkpoint", str(retrained), "--runtime", "onnx", "--onnx", export],
         "other weights"),
        (["--planner", "int2planner", "--checkpoint", str(tiny_run), "--runtime", "onnx", "--onnx",
          str(garbage)], "not a readable ONNX model"),
        (["--planner", "int2planner", "--checkpoint", str(tiny_run), "--runtime", "onnx", "--onnx",
          str(tmp_path / "missing.onnx")], "no such file"),
        (["--planner", "int2planner", "--checkpoint", str(tiny_run), "--onnx", export], "--runtime onnx"),
        (["--planner", "idm", "--runtime", "onnx"], "only planners int2planner and int2planner_hybrid"),
        (["--planner", "int2planner", "--checkpoint", str(tiny_run), "--runtime", "onnx", "--iteration",
          "1"], "last iteration"),
        (["--planner", "int2planner", "--checkpoint", str(tmp_path / "nope"), "--runtime", "onnx"],
         "--checkpoint"),
    ]  # fmt: skip
    for args, message in cases:
        assert main([*base, *args]) == 2, args
        line = _one_error_line(capsys)
        assert message in line, line
    assert not (other / ONNX_FILE).exists()
