"""Training: the tiny preset overfits; Lightning runs write checkpoints + safetensors and resume
exactly; the data stream shards by reader and resumes where it stopped; bad input exits 2."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from int2planner.cli import main
from int2planner.errors import InputError
from int2planner.features import FeatureBuilder, IntentionPoints, collate
from int2planner.model import Int2PlannerModel, get_preset, int2planner_loss
from int2planner.store import DatasetWriter
from int2planner.training import TrainConfig, train
from int2planner.training.data import ScenarioStream, StreamPosition, make_loader
from int2planner.training.schedule import lr_factor
from synthetic_scenes import make_scenario

torch.set_num_threads(2)
TINY = get_preset("tiny")


def _write_dataset(root: Path, shards: int = 3, per_shard: int = 4, val: bool = True) -> Path:
    w = DatasetWriter(root, source="synthetic", settings={"test": True})
    first = make_scenario()
    w.add_map(first.map)
    n = 0
    for k in range(shards):
        scs, splits = [], []
        for _ in range(per_shard):
            scs.append(make_scenario(scenario_id=f"s{n}", seed=n))
            splits.append("val" if val and n % 6 == 5 else "train")
            n += 1
        w.write_shard(scs, splits, unit=f"u{k}")
    w.finish()
    return root


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return _write_dataset(tmp_path_factory.mktemp("data") / "ds")


def test_tiny_overfits_one_batch():
    """The tiny preset learns: 300 steps at most cut the loss on one batch tenfold (its speed is
    measured by benchmarks/bench_model.py, not asserted here)."""
    torch.manual_seed(0)
    model = Int2PlannerModel(TINY)
    builder = FeatureBuilder(TINY.features)
    batch = collate([builder.build_sample(make_scenario(seed=s)) for s in range(4)])
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3, weight_decay=0.0)
    first = None
    for _ in range(300):
        loss = int2planner_loss(model(batch, all_iterations=True), batch)["loss"]
        first = float(loss) if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
        if float(loss) * 10 <= first:
            break
    assert float(loss) * 10 <= first, f"loss {first:.2f} -> {float(loss):.2f}"


def _cfg(data: Path, out: Path, steps: int) -> TrainConfig:
    return TrainConfig(
        data=data,
        out=out,
        preset="tiny",
        max_steps=steps,
        batch_size=2,
        num_workers=0,
        val_every_n_steps=2,
        val_batches=1,
        checkpoint_every_n_steps=2,
        progress=False,
    )


def test_lightning_run_writes_checkpoint_and_safetensors_and_resumes_exactly(dataset, tmp_path):
    straight = train(_cfg(dataset, tmp_path / "straight", 4))
    assert straight.global_step == 4
    first = train(_cfg(dataset, tmp_path / "resumed", 2))
    run = tmp_path / "resumed"
    assert first.global_step == 2
    assert (run / "checkpoints" / "last.ckpt").is_file()
    assert (run / "model.safetensors").is_file() and (run / "config.json").is_file()
    assert (run / "intentions.npz").is_file()
    assert list((run / "logs").glob("version_*/metrics.csv"))
    assert "val/plan_ade" in first.metrics and "val/cv_ade" in first.metrics
    ckpt = torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)
    assert ckpt["global_step"] == 2
    after_two = load_file(str(run / "model.safetensors"))

    second = train(_cfg(dataset, run, 4))
    assert second.global_step == 4
    resumed, direct = load_file(str(run / "model.safetensors")), load_file(str(straight.weights))
    assert any(not torch.equal(after_two[k], resumed[k]) for k in resumed)  # it trained on
    for k in direct:
        torch.testing.assert_close(resumed[k], direct[k], rtol=1e-5, atol=1e-6, msg=k)


def _ids(stream: ScenarioStream, n: int) -> list[float]:
    """The first ``n`` samples of a stream, identified by the ego's initial x."""
    out = []
    for feats, _ in stream:
        out.append(round(float(feats.origin[0]), 6))
        if len(out) == n:
            break
    return out


def test_stream_is_infinite_deterministic_and_resumes_where_it_stopped(dataset):
    pts = IntentionPoints.default(TINY.features.num_agent_modes, TINY.features.num_ego_intentions)

    def stream(consumed: int = 0) -> ScenarioStream:
        return ScenarioStream(
            dataset, "train", TINY.features, pts, infinite=True, seed=3, batch_size=2,
            position=StreamPosition(consumed),
        )  # fmt: skip

    full = _ids(stream(), 24)  # 10 training scenarios: more than two passes
    assert len(set(full[:10])) == 10  # one pass visits every training scenario once
    assert full[:10] != full[10:20]  # the next pass is shuffled anew
    assert _ids(stream(), 24) == full
    assert _ids(stream(consumed=3), 18) == full[6:]  # 3 batches of 2 were consumed


def test_validation_stream_is_one_ordered_pass(dataset):
    pts = IntentionPoints.default(TINY.features.num_agent_modes, TINY.features.num_ego_intentions)
    val = ScenarioStream(dataset, "val", TINY.features, pts, infinite=False)
    assert len(list(val)) == 2


def test_cosine_schedule_known_values():
    assert lr_factor(123, "constant", 10, 0) == 1.0
    # warm-up over 4 steps: 1/4, 2/4, 3/4, 4/4 of the lr
    assert [lr_factor(s, "cosine", 104, 4) for s in range(4)] == [0.25, 0.5, 0.75, 1.0]
    # half-way through the decay: the mean of 1 and the 1% floor; at and after the end: the floor
    assert lr_factor(54, "cosine", 104, 4) == pytest.approx(0.505)
    assert lr_factor(104, "cosine", 104, 4) == pytest.approx(0.01)
    assert lr_factor(500, "cosine", 104, 4) == pytest.approx(0.01)


def test_cosine_schedule_steps_the_lr_and_resumes_exactly(dataset, tmp_path):
    def cfg(out: Path, steps: int) -> TrainConfig:
        base = _cfg(dataset, out, steps).__dict__
        return TrainConfig(
            **{**base, "lr_schedule": "cosine", "warmup_steps": 1, "schedule_steps": 4, "lr": 1e-3}
        )

    straight = train(cfg(tmp_path / "straight", 4))
    train(cfg(tmp_path / "resumed", 2))
    ckpt = torch.load(tmp_path / "resumed" / "checkpoints" / "last.ckpt", weights_only=True)
    lr_now = ckpt["optimizer_states"][0]["param_groups"][0]["lr"]
    assert lr_now == pytest.approx(1e-3 * lr_factor(2, "cosine", 4, 1))
    # a resume with other optimizer settings would silently change the run: refused
    with pytest.raises(InputError, match="--lr: .* trained with lr = 0.001"):
        train(TrainConfig(**{**cfg(tmp_path / "resumed", 4).__dict__, "lr": 2e-3}))
    with pytest.raises(InputError, match="--lr-schedule"):
        train(TrainConfig(**{**_cfg(dataset, tmp_path / "resumed", 4).__dict__, "lr": 1e-3}))
    train(cfg(tmp_path / "resumed", 4))
    resumed, direct = (
        load_file(str(tmp_path / "resumed" / "model.safetensors")),
        load_file(str(straight.weights)),
    )
    for k in direct:
        torch.testing.assert_close(resumed[k], direct[k], rtol=1e-5, atol=1e-6, msg=k)


def test_bad_input_is_an_input_error(tmp_path, dataset):
    with pytest.raises(InputError, match="--data"):
        train(_cfg(tmp_path / "missing", tmp_path / "run", 1))
    with pytest.raises(InputError, match="--preset"):
        train(TrainConfig(data=dataset, out=tmp_path / "run", preset="huge"))
    empty = _write_dataset(tmp_path / "empty", shards=1, per_shard=1, val=False)
    with pytest.raises(InputError, match="no scenarios in the 'val' split"):
        train(TrainConfig(data=empty, out=tmp_path / "run2", preset="tiny", train_split="val"))
    assert main(["train", "--data", str(tmp_path / "missing"), "--out", str(tmp_path / "r")]) == 2
    assert main(["train", "--data", str(dataset), "--out", str(tmp_path / "r"), "--preset", "huge"]) == 2
    with pytest.raises(InputError, match="--warmup-steps"):
        TrainConfig(data=dataset, out=tmp_path / "r", max_steps=10, lr_schedule="cosine", warmup_steps=10)
    with pytest.raises(InputError, match="--lr-schedule"):
        TrainConfig(data=dataset, out=tmp_path / "r", lr_schedule="step")
    with pytest.raises(InputError, match="cosine only"):
        TrainConfig(data=dataset, out=tmp_path / "r", warmup_steps=5)


def test_fit_intentions_command(dataset, tmp_path):
    out = tmp_path / "points.npz"
    assert main(["fit-intentions", "--data", str(dataset), "--out", str(out), "--preset", "tiny"]) == 0
    pts = IntentionPoints.load(out)
    assert pts.agent.shape == (7, TINY.features.num_agent_modes, 2)
    assert pts.ego.shape == (TINY.features.num_ego_intentions, 2)


def test_resume_with_two_loader_workers_continues_the_same_batches(dataset):
    pts = IntentionPoints.default(TINY.features.num_agent_modes, TINY.features.num_ego_intentions)

    def batches(consumed: int, n: int) -> list[list[float]]:
        stream = ScenarioStream(
            dataset, "train", TINY.features, pts, infinite=True, seed=5, batch_size=2,
            position=StreamPosition(consumed),
        )  # fmt: skip
        out = []
        for batch in make_loader(stream, batch_size=2, num_workers=2):
            out.append([round(float(x), 6) for x in batch.origin[:, 0]])
            if len(out) == n:
                break
        return out

    full = batches(0, 7)
    assert batches(3, 4) == full[3:]


def test_ablation_switches_reach_the_trained_model(dataset, tmp_path):
    """The paper's ablations are flags of `train`: the run's config and weights follow them."""
    import json

    from int2planner.cli import main
    from int2planner.model.io import load_model

    out = tmp_path / "ablation"
    argv = [
        *_tiny_train_argv(dataset, out),
        "--ego-intention",
        "route_primary",
        "--no-prediction",
        "--iterations",
        "1",
    ]
    assert main(argv) == 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["features"]["ego_intention"] == "route_primary"
    assert cfg["model"]["integrated_prediction"] is False
    assert cfg["model"]["iterations"] == 1
    loaded = load_model(out)
    assert loaded.config.model.iterations == 1 and not loaded.config.model.integrated_prediction
    # resuming the same run with other switches is refused
    assert main([*argv[:-4], "--iterations", "2"]) == 2
    assert (
        main(
            [
                "train",
                "--data",
                str(dataset),
                "--out",
                str(tmp_path / "x"),
                "--preset",
                "tiny",
                "--ego-intention",
                "sideways",
            ]
        )
        == 2
    )


def test_a_torn_checkpoint_is_a_clear_error_not_a_resume(dataset, tmp_path):
    from int2planner.cli import main

    out = tmp_path / "run"
    (out / "checkpoints").mkdir(parents=True)
    (out / "checkpoints" / "last.ckpt").write_bytes(b"PK\x03\x04 half a checkpoint")
    argv = _tiny_train_argv(dataset, out)
    assert main(argv) == 2


def _tiny_train_argv(dataset, out) -> list[str]:
    """`int2planner train` of the tiny preset for 2 steps, no validation, no loader processes."""
    return [
        "train",
        "--data",
        str(dataset),
        "--out",
        str(out),
        "--preset",
        "tiny",
        "--max-steps",
        "2",
        "--batch-size",
        "2",
        "--num-workers",
        "0",
        "--val-batches",
        "0",
        "--quiet",
    ]


def test_init_from_starts_from_the_runs_weights_config_and_intentions(dataset, tmp_path):
    base = train(_cfg(dataset, tmp_path / "base", 2))
    # a 1-step fine-tune at a vanishing learning rate keeps the weights it started from; the
    # preset named is ignored: the model config and intention points are the base run's
    cfg = replace(_cfg(dataset, tmp_path / "ft", 1), preset="cpu", lr=1e-12, init_from=base.run_dir)
    ft = train(cfg)
    assert (tmp_path / "ft" / "config.json").read_text() == (tmp_path / "base" / "config.json").read_text()
    a, b = (
        IntentionPoints.load(tmp_path / "base" / "intentions.npz"),
        IntentionPoints.load(tmp_path / "ft" / "intentions.npz"),
    )
    np.testing.assert_array_equal(a.ego, b.ego)
    w0, w1 = load_file(str(base.weights)), load_file(str(ft.weights))
    assert set(w0) == set(w1)
    for k in w0:
        torch.testing.assert_close(w1[k], w0[k], rtol=1e-6, atol=1e-6, msg=k)
    # a fresh run of the same steps does not: the weights came from --init-from
    fresh = load_file(str(train(replace(_cfg(dataset, tmp_path / "fresh", 1), lr=1e-12)).weights))
    assert any(not torch.equal(fresh[k], w0[k]) for k in w0)
    with pytest.raises(InputError, match="init-from"):
        replace(cfg, iterations=2)
    argv = [*_tiny_train_argv(dataset, tmp_path / "bad"), "--init-from", str(tmp_path / "missing")]
    assert main(argv) == 2
