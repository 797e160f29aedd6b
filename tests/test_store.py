"""The dataset store: round trip, atomic shards, incomplete datasets refused, resumption."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from int2planner.errors import InputError
from int2planner.scenario.containers import SimRestart
from int2planner.store import Dataset, DatasetWriter
from scenes import scenario, straight


def _scenarios(n: int, offset: float = 0.0):
    out = []
    for k in range(n):
        s = scenario(straight(5 + k, 0, 8), others=[(straight(30 + k, 3.5, 6), 0, 4.2, 1.8)])
        out.append(
            s.__class__(
                **{**s.__dict__, "scenario_id": f"s{offset + k:.0f}", "types": ("high_magnitude_speed",)}
            )
        )
    return out


def test_roundtrip_is_exact(tmp_path):
    src = _scenarios(3)
    src[1] = src[1].__class__(**{**src[1].__dict__, "restart": SimRestart(12.5, b"\x1f\x8bstate")})
    w = DatasetWriter(tmp_path / "ds", source="test", settings={"a": 1})
    w.add_map(src[0].map)
    w.write_shard(src, ["train", "val", "train"], unit="u0")
    w.finish()
    ds = Dataset(tmp_path / "ds")
    assert len(ds) == 3
    got = list(ds)
    for a, b in zip(src, got):
        b.validate()
        assert a.scenario_id == b.scenario_id
        np.testing.assert_allclose(a.agents.states, b.agents.states, atol=1e-4)
        np.testing.assert_array_equal(a.route.primary, b.route.primary)
        np.testing.assert_array_equal(a.map.centerline.values, b.map.centerline.values)
        assert a.types == b.types
    assert got[1].restart == SimRestart(12.5, b"\x1f\x8bstate")
    assert got[0].restart is None
    assert [s.scenario_id for s in ds.iter(split="val")] == ["s1"]
    assert ds.get("s2").scenario_id == "s2"
    info = ds.info()
    assert {"format_version", "source", "scenarios", "types"} <= set(info)
    assert info["types"] == {"high_magnitude_speed": 3}
    # types by id without decoding scenarios (what `split` needs)
    assert ds.scenario_types() == {f"s{k}": ("high_magnitude_speed",) for k in range(3)}
    assert ds.scenario_types("val") == {"s1": ("high_magnitude_speed",)}


def test_large_coordinates_keep_millimetres(tmp_path):
    s = _scenarios(1)[0]
    big = s.agents.states.copy()
    big[..., 0] += 612_345.678  # UTM-sized eastings
    s = s.__class__(**{**s.__dict__, "agents": s.agents.__class__(**{**s.agents.__dict__, "states": big})})
    w = DatasetWriter(tmp_path / "ds", source="test", settings={})
    w.add_map(s.map)
    w.write_shard([s], ["train"], unit="u0")
    w.finish()
    got = next(iter(Dataset(tmp_path / "ds")))
    np.testing.assert_allclose(got.agents.states[..., 0], big[..., 0], atol=1e-3)


def test_incomplete_dataset_is_refused_and_resumes(tmp_path):
    out = tmp_path / "ds"
    w = DatasetWriter(out, source="test", settings={"n": 2})
    w.add_map(_scenarios(1)[0].map)
    w.write_shard(_scenarios(2), ["train"] * 2, unit="run0")
    # the writer is "killed" here: no finish()
    with pytest.raises(InputError, match="incomplete dataset"):
        Dataset(out)
    assert len(Dataset(out, allow_incomplete=True)) == 2
    # other settings: refused; same settings: resumed with run0 done
    with pytest.raises(InputError, match="other settings"):
        DatasetWriter(out, source="test", settings={"n": 3})
    w2 = DatasetWriter(out, source="test", settings={"n": 2})
    assert w2.done_units == {"run0"}
    w2.write_shard(_scenarios(2, offset=10), ["train"] * 2, unit="run1")
    w2.finish()
    ds = Dataset(out)
    assert len(ds) == 4
    assert sorted(ds.ids()) == ["s0", "s1", "s10", "s11"]
    with pytest.raises(InputError, match="holds a complete dataset"):
        DatasetWriter(out, source="test", settings={"n": 2})


def test_leftover_temporary_files_are_not_shards(tmp_path):
    out = tmp_path / "ds"
    w = DatasetWriter(out, source="test", settings={})
    w.add_map(_scenarios(1)[0].map)
    w.write_shard(_scenarios(1), ["train"], unit="u")
    (out / "shards" / ".shard_00001.npz.123.tmp").write_bytes(b"half a shard")
    w.finish()
    assert len(Dataset(out)) == 1
    assert len(Dataset(out).shard_files) == 1


def test_bad_folders(tmp_path):
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "x.txt").write_text("mine")
    with pytest.raises(InputError, match="non-empty folder that is not a dataset"):
        DatasetWriter(tmp_path / "junk", source="t", settings={})
    with pytest.raises(InputError, match="non-empty folder that is not a dataset"):
        DatasetWriter(tmp_path / "junk", source="t", settings={}, overwrite=True)
    assert (tmp_path / "junk" / "x.txt").read_text() == "mine"
    with pytest.raises(InputError, match="not a dataset"):
        Dataset(tmp_path / "junk")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "manifest.json").write_text("{not json")
    with pytest.raises(InputError, match="unreadable manifest"):
        Dataset(tmp_path / "bad")


def test_unwritable_out_is_a_clear_error(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(InputError, match="not writable|is not a folder"):
        DatasetWriter(f / "ds", source="t", settings={})
    with pytest.raises(InputError, match="is not a folder"):
        DatasetWriter(f, source="t", settings={})


def test_corrupt_shard_is_named(tmp_path):
    out = tmp_path / "ds"
    w = DatasetWriter(out, source="test", settings={})
    w.add_map(_scenarios(1)[0].map)
    w.write_shard(_scenarios(1), ["train"], unit="u")
    w.finish()
    shard = out / json.loads((out / "manifest.json").read_text())["shards"][0]["file"]
    shard.write_bytes(shard.read_bytes()[:100])
    with pytest.raises(InputError, match="shard_00000.npz: unreadable"):
        list(Dataset(out))


def test_maps_of_single_logs_live_inside_their_shard(tmp_path):
    import dataclasses

    src = _scenarios(3)
    src = [
        dataclasses.replace(s, map=dataclasses.replace(s.map, map_id=f"log{k}")) for k, s in enumerate(src)
    ]
    w = DatasetWriter(tmp_path / "ds", source="test", settings={})
    w.write_shard(src, ["train"] * 3, unit="u0")  # no add_map: maps go inline
    w.finish()
    assert not any((tmp_path / "ds" / "maps").iterdir())
    ds = Dataset(tmp_path / "ds")
    got = list(ds)
    assert [s.map.map_id for s in got] == ["log0", "log1", "log2"]
    np.testing.assert_array_equal(got[2].map.centerline.values, src[2].map.centerline.values)
    assert ds.get("s1").map.map_id == "log1"
    assert ds.map("log0").num_lanes == src[0].map.num_lanes


def _write(root, scenarios, splits, inline=False):
    w = DatasetWriter(root, source="test", settings={"root": str(root)})
    if not inline:
        w.add_map(scenarios[0].map)
    w.write_shard(scenarios, splits, unit="u0")
    w.finish()


def test_merge_is_the_union_and_refuses_duplicates(tmp_path):
    import dataclasses

    from int2planner.store.merge import merge_datasets

    a = _scenarios(2)
    b = [
        dataclasses.replace(s, map=dataclasses.replace(s.map, map_id=f"log{k}"))
        for k, s in enumerate(_scenarios(3, 10))
    ]
    _write(tmp_path / "a", a, ["train", "val"])
    _write(tmp_path / "b", b, ["train", "train", "val"], inline=True)
    m = merge_datasets([tmp_path / "a", tmp_path / "b"], tmp_path / "ab")
    assert m["complete"] and m["scenarios"] == 5
    assert m["splits"] == {"train": 3, "val": 2}
    assert m["types"] == {"high_magnitude_speed": 5}
    ds = Dataset(tmp_path / "ab")
    got = {s.scenario_id: s for s in ds}
    assert sorted(got) == ["s0", "s1", "s10", "s11", "s12"]
    assert got["s11"].map.map_id == "log1"
    np.testing.assert_allclose(got["s1"].agents.states, a[1].agents.states, atol=1e-4)
    assert [s.scenario_id for s in ds.iter(split="val")] == ["s1", "s12"]
    with pytest.raises(InputError, match="is in both"):
        merge_datasets([tmp_path / "a", tmp_path / "a"], tmp_path / "aa")
    with pytest.raises(InputError, match="at least 2"):
        merge_datasets([tmp_path / "a"], tmp_path / "x")


# ---------------------------------------------------------------------------------------------
# resuming checks the disk


def _three_runs(out):
    """A killed writer: units run0..run2 (2 scenarios each, train + val), map "road" on its own."""
    w = DatasetWriter(out, source="test", settings={"n": 6})
    w.add_map(_scenarios(1)[0].map)
    for k in range(3):
        w.write_shard(_scenarios(2, offset=10 * k), ["train", "val"], unit=f"run{k}")
    return w  # no finish()


def _damage(path, how):
    data = path.read_bytes()
    if how == "deleted":
        path.unlink()
    elif how == "empty":
        path.write_bytes(b"")
    elif how == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif how == "bit-flip":
        path.write_bytes(data[:250] + bytes([data[250] ^ 0xFF]) + data[251:])  # in map_id's data
    elif how == "other-count":  # a readable shard of 1 scenario where the manifest says 2
        w = DatasetWriter(path.parent.parent / "other", source="test", settings={})
        w.write_shard(_scenarios(1, offset=99), ["train"], unit="x")
        path.write_bytes((path.parent.parent / "other" / w.shards[0].file).read_bytes())
    elif how == "link-outside":  # a valid shard, but outside the folder: refused, left alone
        target = path.parents[2] / "outside.npz"
        target.write_bytes(data)
        path.unlink()
        path.symlink_to(target)
    elif how == "missing-member":
        with np.load(path) as z:
            d = {k: z[k] for k in z.files if k != "agent_valid"}
        with path.open("wb") as f:
            np.savez(f, **d)


@pytest.mark.parametrize(
    "how", ["deleted", "empty", "truncated", "bit-flip", "other-count", "missing-member", "link-outside"]
)
def test_resume_redoes_a_lost_shard_without_double_counting(tmp_path, how):
    out = tmp_path / "ds"
    first = _three_runs(out)
    files = [out / r.file for r in first.shards]
    third = files[2].read_bytes()
    _damage(files[0], how)
    w = DatasetWriter(out, source="test", settings={"n": 6})
    assert w.done_units == {"run1", "run2"}
    assert [f for f, _ in w.dropped] == ["shards/shard_00000.npz"] and w.dropped[0][1]
    assert w.num_scenarios == 4 and w.split_counts == {"train": 2, "val": 2}
    assert w.counts == {"high_magnitude_speed": 4}
    assert not files[0].exists() and not files[0].is_symlink()  # gone, its number not reused
    assert how != "link-outside" or (tmp_path / "outside.npz").is_file()  # what it pointed to stays
    w.write_shard(_scenarios(2, offset=0), ["train", "val"], unit="run0")  # what generate does
    assert w.shards[-1].file == "shards/shard_00003.npz"
    assert files[2].read_bytes() == third  # len(shards) would have named it shard_00002: overwritten
    w.finish()
    ds = Dataset(out)
    assert len(ds) == 6 and ds.manifest["splits"] == {"train": 3, "val": 3}
    assert ds.manifest["types"] == {"high_magnitude_speed": 6}
    assert sorted(s.scenario_id for s in ds) == ["s0", "s1", "s10", "s11", "s20", "s21"]


def test_resume_removes_leftovers_and_never_reuses_a_number(tmp_path):
    out = tmp_path / "ds"
    _three_runs(out)
    leftovers = [out / "shards" / ".shard_00003.npz.abc.tmp", out / ".manifest.json.def.tmp"]
    leftovers += [out / "maps" / ".road.npz.ghi.tmp", out / "shards" / "shard_00007.npz"]  # unlisted
    for f in leftovers:
        f.write_bytes(b"left by a killed writer")
    w = DatasetWriter(out, source="test", settings={"n": 6})
    assert w.done_units == {"run0", "run1", "run2"} and not w.dropped
    assert not any(f.exists() for f in leftovers)
    w.drop_units(["run2"])  # forget one more: its file goes, its counts too
    assert not (out / "shards" / "shard_00002.npz").exists() and w.num_scenarios == 4
    w = DatasetWriter(out, source="test", settings={"n": 6})  # the number survives in the manifest
    w.write_shard(_scenarios(2, offset=20), ["train", "val"], unit="run2")
    assert w.shards[-1].file == "shards/shard_00008.npz"
    w.finish()
    assert len(list(Dataset(out))) == 6


def test_resume_forgets_a_lost_map_and_the_shards_that_use_it(tmp_path):
    out = tmp_path / "ds"
    first = _three_runs(out)
    (out / first.maps["road"]).write_bytes(b"not a map")
    w = DatasetWriter(out, source="test", settings={"n": 6})
    assert w.maps == {} and w.done_units == set() and w.num_scenarios == 0
    assert any("road" in f and "road.npz" in why for f, why in w.dropped)
    w.add_map(_scenarios(1)[0].map)  # written again because it was forgotten
    for k in range(3):
        w.write_shard(_scenarios(2, offset=10 * k), ["train", "val"], unit=f"run{k}")
    w.finish()
    assert len(list(Dataset(out))) == 6


def test_resume_rewrites_a_map_that_lived_in_a_lost_shard(tmp_path):
    import dataclasses

    def logs(ids, map_id):
        return [
            dataclasses.replace(s, map=dataclasses.replace(s.map, map_id=map_id)) for s in _scenarios(1, ids)
        ]

    out = tmp_path / "ds"
    w = DatasetWriter(out, source="test", settings={})
    w.write_shard(logs(0, "log0"), ["train"], unit="a")  # log0 stored inside shard 0
    w.write_shard(logs(1, "log0") + logs(2, "log2"), ["train", "val"], unit="b")  # uses shard 0's
    assert sorted(s.map.map_id for s in Dataset(out, allow_incomplete=True)) == ["log0", "log0", "log2"]
    (out / w.shards[0].file).unlink()
    w = DatasetWriter(out, source="test", settings={})
    assert w.done_units == set() and w.maps == {}  # b used a map that was only in a's file
    w.write_shard(logs(0, "log0"), ["train"], unit="a")
    w.write_shard(logs(1, "log0") + logs(2, "log2"), ["train", "val"], unit="b")
    w.finish()
    ds = Dataset(out)
    assert ds.manifest["maps"] == {
        "log0": "shards/shard_00002.npz#map0.",
        "log2": "shards/shard_00003.npz#map0.",
    }
    assert [s.map.map_id for s in ds] == ["log0", "log0", "log2"]


@pytest.mark.parametrize("text", [b"[1, 2]", b"\xff\xfe{}", b"{", b'{"complete": "no"}'])
def test_resume_of_an_unreadable_manifest_is_one_line(tmp_path, text):
    out = tmp_path / "ds"
    _three_runs(out)
    (out / "manifest.json").write_bytes(text)
    with pytest.raises(InputError, match="manifest.json: .*use --overwrite") as e:
        DatasetWriter(out, source="test", settings={"n": 6})
    assert "\n" not in str(e.value)


def test_merge_refuses_a_damaged_source_shard(tmp_path):
    from int2planner.store.merge import merge_datasets

    _write(tmp_path / "a", _scenarios(2), ["train", "val"])
    _write(tmp_path / "b", _scenarios(1, 10), ["train"])
    shard = tmp_path / "b" / "shards" / "shard_00000.npz"
    shard.write_bytes(shard.read_bytes()[:-50])
    with pytest.raises(InputError, match="shard_00000.npz: unreadable"):
        merge_datasets([tmp_path / "a", tmp_path / "b"], tmp_path / "ab")


@pytest.mark.parametrize("mask", [0o022, 0o077, 0o002])
def test_files_follow_the_umask(tmp_path, mask):
    old = os.umask(mask)
    try:
        w = DatasetWriter(tmp_path / "ds", source="test", settings={})
        s = _scenarios(1)[0]
        w.add_map(s.map, {".net.xml.gz": b"net"})
        w.write_shard([s], ["train"], unit="u")
        w.finish()
    finally:
        os.umask(old)
    files = [p for p in (tmp_path / "ds").rglob("*") if p.is_file()]
    assert len(files) == 4
    assert {p.name: p.stat().st_mode & 0o777 for p in files} == {p.name: 0o666 & ~mask for p in files}


def test_convert_resume_leaves_no_placeholder_records(tmp_path, monkeypatch):
    from int2planner.cli import main
    from int2planner.sources import convert
    from malformed_corpus import good_scenarionet

    folder = tmp_path / "in"
    for sid in ("a", "b", "c"):
        good_scenarionet(folder, sid)
    monkeypatch.setattr(convert, "FILES_PER_BATCH", 1)
    out = tmp_path / "ds"
    assert main(["convert", "scenarionet", str(folder), "--out", str(out)]) == 0
    m = json.loads((out / "manifest.json").read_text())
    m["complete"] = False
    (out / "manifest.json").write_text(json.dumps(m))
    (out / m["shards"][0]["file"]).unlink()  # batch a's shard
    assert main(["convert", "scenarionet", str(folder), "--out", str(out)]) == 0
    ds = Dataset(out)
    records = ds.manifest["shards"]
    assert all(r["file"] or "#done:" in r["unit"] for r in records)  # only the batch markers
    assert not any(r["unit"].startswith("dropped:") for r in records)
    assert len(records) == 6 and len({r["unit"] for r in records}) == 6
    assert sorted(ds.ids()) == ["a", "b", "c"] and ds.manifest["splits"] == {"train": 3}


def test_generate_resume_after_a_lost_shard_counts_each_scenario_once(tmp_path, monkeypatch):
    """The reported bug: generate redid the lost run but kept its counts (train 70 + val 10 for
    40 scenarios). SUMO is replaced by hand-made runs; the writer and generate's loop are real."""
    import dataclasses

    from int2planner.sources.sumo import generate

    def fake_run(config, run, quota, on_steps=None):
        base = _scenarios(quota, offset=100 * run)
        m = dataclasses.replace(base[0].map, map_id=generate._map_id(config, run))
        scenarios = [dataclasses.replace(s, map=m) for s in base]
        splits = ["val" if k % 4 == 3 else "train" for k in range(quota)]
        return generate.RunResult(f"run{run:03d}", m, b"net", scenarios, splits)

    monkeypatch.setattr(generate, "run_unit", fake_run)
    config = generate.GenerateConfig(scenarios=40, max_per_run=10)
    full = generate.generate_dataset(config, tmp_path / "full", progress=False)
    out = tmp_path / "ds"
    generate.generate_dataset(config, out, progress=False)
    m = json.loads((out / "manifest.json").read_text())
    m["complete"] = False  # killed before finishing, and a shard lost since
    (out / "manifest.json").write_text(json.dumps(m))
    (out / m["shards"][1]["file"]).unlink()
    resumed = generate.generate_dataset(config, out, progress=False)
    assert resumed["splits"] == full["splits"] == {"train": 32, "val": 8}  # was train 40, val 10
    assert resumed["scenarios"] == 40 and resumed["types"] == full["types"]
    assert sorted(Dataset(out).ids()) == sorted(Dataset(tmp_path / "full").ids())
    assert len({r["file"] for r in resumed["shards"]}) == 4
