"""`int2planner convert` end to end: exit codes, skipped files, empty input, resumption, and the
later commands (info, render) on converted data."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from int2planner.cli import main
from int2planner.errors import InputError
from int2planner.sources import convert, scenarionet, tfrecord
from int2planner.store import Dataset
from malformed_corpus import good_scenarionet, good_waymo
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


# ---------------------------------------------------------------------------------------------
# per-file failures, resumption that checks the disk, kill -9


def _digests(path) -> dict[str, str]:
    """Scenario id -> a hash of everything the scenario holds (agents, route, lights, map)."""
    out = {}
    for s in Dataset(path):
        h = hashlib.sha256(repr((s.ego_index, s.current_index, s.types, s.map.map_id, s.source)).encode())
        a, r, m = s.agents, s.route, s.map
        for arr in (a.ids, a.types, a.length, a.width, a.states, a.valid, r.primary, r.secondary.values):
            h.update(np.ascontiguousarray(arr).tobytes())
        for arr in (r.secondary.offsets, r.destination, s.traffic_lights.lane_index, s.traffic_lights.states):
            h.update(np.ascontiguousarray(arr).tobytes())
        for arr in (m.lane_ids, m.centerline.values, m.left_boundary.values, m.successors.values):
            h.update(np.ascontiguousarray(arr).tobytes())
        out[s.scenario_id] = h.hexdigest()
    return out


def _summary(path) -> dict:
    """What must be equal between an interrupted-and-resumed run and an uninterrupted one."""
    m = Dataset(path).manifest
    conversion = {k: v for k, v in m["conversion"].items() if k != "resampled_logs_this_run"}
    return {k: m[k] for k in ("complete", "scenarios", "types", "splits")} | {"conversion": conversion}


def test_internal_error_in_one_file_is_skipped_and_labelled(tmp_path, capsys, monkeypatch):
    folder = tmp_path / "in"
    good_scenarionet(folder, "a")
    good_scenarionet(folder, "b")
    real = scenarionet.read_file

    def flaky(path):
        if path.name == "sd_b.pkl":
            raise TypeError("boom")
        return real(path)

    monkeypatch.setattr(scenarionet, "read_file", flaky)
    assert main(["convert", "scenarionet", str(folder), "--out", str(tmp_path / "ds")]) == 0
    captured = capsys.readouterr()
    assert "wrote 1 scenarios from 1 file(s)" in captured.out and "skipped 1" in captured.out
    assert captured.err.strip() == f"skipped {folder / 'sd_b.pkl'}: internal error: TypeError: boom"
    assert Dataset(tmp_path / "ds").ids() == ["a"]
    # alone, the same failure is one line and exit 2, and writes nothing
    assert main(["convert", "scenarionet", str(folder / "sd_b.pkl"), "--out", str(tmp_path / "ds1")]) == 2
    err = capsys.readouterr().err
    assert (
        err.count("\n") == 1 and "internal error: TypeError: boom" in err and str(folder / "sd_b.pkl") in err
    )
    assert not (tmp_path / "ds1").exists()


@pytest.mark.parametrize("damage", ["deleted", "truncated"])
def test_resume_redoes_a_missing_or_unreadable_shard(tmp_path, monkeypatch, damage):
    folder = tmp_path / "in"
    for sid in ("a", "b", "c"):
        good_scenarionet(folder, sid)
    monkeypatch.setattr(convert, "FILES_PER_BATCH", 1)  # one shard per file
    full = tmp_path / "full"
    assert main(["convert", "scenarionet", str(folder), "--out", str(full)]) == 0
    out = tmp_path / "ds"
    assert main(["convert", "scenarionet", str(folder), "--out", str(out)]) == 0
    # the writer was "interrupted" (manifest incomplete), then the first batch's shard was lost
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["complete"] = False
    (out / "manifest.json").write_text(json.dumps(manifest))
    first = out / manifest["shards"][0]["file"]
    if damage == "deleted":
        first.unlink()
    else:
        first.write_bytes(first.read_bytes()[:100])
    assert main(["convert", "scenarionet", str(folder), "--out", str(out)]) == 0
    assert _summary(out) == _summary(full)
    assert _summary(out)["scenarios"] == 3 and _summary(out)["splits"] == {"train": 3}
    assert _digests(out) == _digests(full)
    assert len(Dataset(out).shard_files) == 3


def test_resume_does_not_double_count_a_batch_without_its_marker(tmp_path, monkeypatch):
    folder = tmp_path / "in"
    for sid in ("a", "b"):
        good_scenarionet(folder, sid)
    monkeypatch.setattr(convert, "FILES_PER_BATCH", 1)
    out = tmp_path / "ds"
    assert main(["convert", "scenarionet", str(folder), "--out", str(out)]) == 0
    full = _summary(out), _digests(out)
    # killed between the second batch's shard and its marker
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["complete"] = False
    manifest["shards"] = manifest["shards"][:-1]
    (out / "manifest.json").write_text(json.dumps(manifest))
    assert main(["convert", "scenarionet", str(folder), "--out", str(out)]) == 0
    assert (_summary(out), _digests(out)) == full


def _procs_mentioning(text: str) -> list[int]:
    """Pids of live processes whose command line contains ``text`` (Linux /proc)."""
    pids = []
    for p in Path("/proc").glob("[0-9]*"):
        try:
            if text.encode() in (p / "cmdline").read_bytes():
                pids.append(int(p.name))
        except OSError:
            continue
    return pids


@pytest.mark.skipif(not Path("/proc/self/cmdline").exists(), reason="needs Linux /proc")
@pytest.mark.parametrize("kill_after", [1, 6])
def test_kill_9_then_rerun_equals_an_uninterrupted_run(tmp_path, kill_after):
    """SIGKILL the real CLI once ``kill_after`` shard files exist, rerun the same command: the
    dataset equals an uninterrupted run's (ids, counts, skipped inputs, scenario contents)."""
    folder = tmp_path / "in"
    for i in range(24):
        good_waymo(folder, f"kill{i:02d}")
    # one bad file, first in order: its batch is done before the kill, so the resumed run must
    # report it from the batch's marker (skipped, not converted)
    (folder / "a_bad.tfrecord").write_bytes(b"\x01\x02")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "int2planner.cli", "convert", "waymo", str(folder), "--out"]
    full = tmp_path / "full"
    subprocess.run([*cmd, str(full)], check=True, env=env, capture_output=True, timeout=600)
    out = tmp_path / "ds"
    proc = subprocess.Popen([*cmd, str(out)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 300
    while len(list((out / "shards").glob("shard_*.npz"))) < kill_after:
        assert proc.poll() is None, "convert ended before the kill point"
        assert time.monotonic() < deadline
        time.sleep(0.002)
    proc.send_signal(signal.SIGKILL)
    assert proc.wait(timeout=60) == -signal.SIGKILL
    assert not json.loads((out / "manifest.json").read_text())["complete"]  # killed mid-run
    assert not _procs_mentioning(str(out))  # nothing of the killed run is left running
    r = subprocess.run([*cmd, str(out)], env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert r.stderr.count("\n") == 1 and "a_bad.tfrecord" in r.stderr
    assert _summary(out) == _summary(full) and _summary(out)["scenarios"] == 24
    assert _summary(out)["conversion"]["converted_inputs"] == 24
    assert sorted(Dataset(out).ids()) == sorted(Dataset(full).ids())
    assert _digests(out) == _digests(full)
    assert not _procs_mentioning(str(out))
