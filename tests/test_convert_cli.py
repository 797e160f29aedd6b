"""`int2planner convert` end to end: exit codes, skipped files, empty input, resumption, and the
later commands (info, render) on converted data."""

from __future__ import annotations

import json
import shutil

import pytest

from int2planner.cli import main
from int2planner.errors import InputError
from int2planner.sources import tfrecord
from int2planner.store import Dataset
from realdata import real_path

WAYMO = ("waymo", "womd_scenario_input.tfrecord")


def test_waymo_file_converts_and_info_works(tmp_path, capsys):
    src = real_path(*WAYMO)
    out = tmp_path / "ds"
    assert main(["convert", "waymo", str(src), "--out", str(out)]) == 0
    assert "wrote 1 scenarios from 1 file(s)" in capsys.readouterr().out
    assert main(["info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["source"] == "waymo" and info["scenarios"] == 1 and info["complete"]
    # a second run onto a complete dataset is refused, --overwrite replaces it
    assert main(["convert", "waymo", str(src), "--out", str(out)]) == 2
    assert "complete dataset" in capsys.readouterr().err
    assert main(["convert", "waymo", str(src), "--out", str(out), "--overwrite"]) == 0


def test_render_converted_scenario(tmp_path):
    pytest.importorskip("int2planner.viz.render")
    src = real_path(*WAYMO)
    out = tmp_path / "ds"
    assert main(["convert", "waymo", str(src), "--out", str(out)]) == 0
    png = tmp_path / "x.png"
    assert main(["render", "--data", str(out), "--scenario", "ee519cf571686d19", "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    "corrupt",
    [lambda b: b[: len(b) // 2], lambda b: b[:100] + bytes([b[100] ^ 0x55]) + b[101:]],
    ids=["truncated", "bad-crc"],
)
def test_bad_single_file_exits_2_and_writes_nothing(tmp_path, capsys, corrupt):
    bad = tmp_path / "bad.tfrecord"
    bad.write_bytes(corrupt(real_path(*WAYMO).read_bytes()))
    out = tmp_path / "ds"
    assert main(["convert", "waymo", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and str(bad) in err and "\n" not in err
    assert not out.exists()


def test_folder_skips_bad_files_and_lists_them(tmp_path, capsys):
    good = real_path(*WAYMO)
    folder = tmp_path / "in"
    folder.mkdir()
    shutil.copy(good, folder / "a.tfrecord")
    data = good.read_bytes()
    (folder / "b.tfrecord").write_bytes(data[: len(data) - 10])
    out = tmp_path / "ds"
    assert main(["convert", "waymo", str(folder), "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "wrote 1 scenarios from 1 file(s)" in captured.out
    assert f"skipped {folder / 'b.tfrecord'}: truncated TFRecord" in captured.err
    skipped = Dataset(out).manifest["conversion"]["skipped"]
    assert [p for p, _ in skipped] == [str(folder / "b.tfrecord")]


def test_empty_and_unconvertible_folders(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    for kind in ("waymo", "scenarionet", "av2"):
        assert main(["convert", kind, str(empty), "--out", str(tmp_path / f"o_{kind}")]) == 2
        assert "no " + kind + " input found" in capsys.readouterr().err
    junk = tmp_path / "junk"
    junk.mkdir()
    tfrecord.write_records(junk / "x.tfrecord", [b"\x0a\xff\xff\xff\x0f"])
    (junk / "y.tfrecord").write_bytes(b"\x01\x02")
    assert main(["convert", "waymo", str(junk), "--out", str(tmp_path / "o")]) == 2
    assert "nothing convertible, 2 input(s) skipped" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
    assert main(["convert", "waymo", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 2


def test_interrupted_conversion_resumes(tmp_path):
    src = real_path("scenarionet")
    out = tmp_path / "ds"
    from int2planner.sources import convert

    old = convert.FILES_PER_BATCH
    convert.FILES_PER_BATCH = 1  # one shard per file, so a run can stop between them
    try:
        assert main(["convert", "scenarionet", str(src), "--out", str(out)]) == 0
        full = Dataset(out).ids()
        # make it look like the writer was killed after the first file's shard
        manifest = json.loads((out / "manifest.json").read_text())
        manifest["complete"] = False
        first_unit = manifest["shards"][0]["unit"].split("#")[0]
        manifest["shards"] = [r for r in manifest["shards"] if r["unit"].split("#")[0] == first_unit]
        manifest["scenarios"] = sum(r["scenarios"] for r in manifest["shards"])
        (out / "manifest.json").write_text(json.dumps(manifest))
        with pytest.raises(InputError, match="incomplete"):
            Dataset(out)
        assert main(["convert", "scenarionet", str(src), "--out", str(out)]) == 0
    finally:
        convert.FILES_PER_BATCH = old
    ds = Dataset(out)
    assert sorted(ds.ids()) == sorted(full) and len(ds) == 2


@pytest.mark.parametrize(
    "rel, expected",
    [
        ("training.tfrecord-00000-of-01000", "train"),
        ("validation_interactive.tfrecord-00001-of-00150", "val"),
        ("val/0a1e/scenario_0a1e.parquet", "val"),
        ("test/x/annotations.feather", "test"),
        ("sd_nuscenes_v1.0-mini_scene-0553.pkl", "train"),
    ],
)
def test_split_from_path_below_src(tmp_path, rel, expected):
    from int2planner.sources.convert import split_of

    root = tmp_path / "test" / "downloads"  # folders above SRC never decide the split
    assert split_of(root / rel, root) == expected


def test_split_from_src_folder_name(tmp_path):
    from int2planner.sources.convert import split_of

    root = tmp_path / "validation"
    assert split_of(root / "sd_nuscenes_v1.0-mini_scene-0553.pkl", root) == "val"
    assert split_of(root / "training.tfrecord-00000", root) == "train"  # the most specific name wins
