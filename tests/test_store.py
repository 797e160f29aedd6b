"""The dataset store: round trip, atomic shards, incomplete datasets refused, resumption."""

from __future__ import annotations

import json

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
