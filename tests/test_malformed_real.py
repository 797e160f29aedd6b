"""The malformed-input corpus (tests/malformed_corpus.py) through ``int2planner convert``.

Each case alone: exit 2, exactly one line on stderr (``error: <file>: ...`` with the case's
field / reason), no traceback, no warning, no dataset folder. Most cases also inside a folder
next to a good input: exit 0, one ``skipped`` line with the same reason, and a complete dataset
holding exactly the good input's scenario. A few cases go through the real command line in a
subprocess to show it behaves the same. docs/robustness.md lists every case.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

from int2planner.cli import main
from int2planner.store import Dataset
from malformed_corpus import GOOD, all_cases, table

CASES = all_cases()
ROOT = Path(__file__).resolve().parents[1]


def _needs(reader: str) -> None:
    if reader == "av2":
        pytest.importorskip("av2")
        pytest.importorskip("pyarrow")


def _convert(reader: str, src: Path, out: Path, capsys) -> tuple[int, str, list[warnings.WarningMessage]]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        code = main(["convert", reader, str(src), "--out", str(out)])
    ours = [w for w in caught if not issubclass(w.category, DeprecationWarning | PendingDeprecationWarning)]
    return code, capsys.readouterr().err, ours


def test_corpus_has_30_cases_per_reader_with_unique_names():
    for reader in ("waymo", "av2", "scenarionet"):
        assert sum(c.reader == reader for c in CASES) >= 30, reader
    assert len({c.id for c in CASES}) == len(CASES)


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.id)
def test_bad_input_alone_exits_2_with_one_line(case, tmp_path, capsys):
    _needs(case.reader)
    src, named = case.build(tmp_path / "in")
    out = tmp_path / "out"
    code, err, caught = _convert(case.reader, src, out, capsys)
    lines = err.splitlines()
    assert code == 2, err
    assert len(lines) == 1, err
    (line,) = lines
    assert line.startswith("error: ") and str(named) in line, line
    assert case.expect in line, line
    assert "Traceback" not in err and "internal error" not in line
    assert not caught, [str(w.message) for w in caught]
    assert not out.exists()


@pytest.mark.parametrize("case", [c for c in CASES if c.in_folder], ids=lambda c: c.id)
def test_bad_input_in_a_folder_is_skipped_and_the_good_one_converted(case, tmp_path, capsys):
    _needs(case.reader)
    folder = tmp_path / "in"
    good_id = GOOD[case.reader](folder / "good")
    _, named = case.build(folder / "bad")
    out = tmp_path / "out"
    code, err, caught = _convert(case.reader, folder, out, capsys)
    lines = err.splitlines()
    assert code == 0, err
    assert len(lines) == 1 and lines[0].startswith("skipped ") and str(named) in lines[0], err
    assert case.expect in lines[0] and "Traceback" not in err
    assert not caught, [str(w.message) for w in caught]
    ds = Dataset(out)
    assert ds.manifest["complete"] and ds.ids() == [good_id] and len(ds) == 1
    assert len(ds.manifest["conversion"]["skipped"]) == 1


def _cli(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "default"}
    cmd = [sys.executable, "-m", "int2planner.cli", *args]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300, cwd=ROOT)


@pytest.mark.parametrize(
    "case_id",
    ["waymo-ego-nan-x", "scenarionet-map-features-list", "scenarionet-bytearray-8gb", "av2-position-x-text"],
)
def test_real_command_line_behaves_the_same(case_id, tmp_path):
    case = next(c for c in CASES if c.id == case_id)
    _needs(case.reader)
    src, named = case.build(tmp_path / "in")
    out = tmp_path / "out"
    r = _cli("convert", case.reader, str(src), "--out", str(out))
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("error: "), r.stderr
    assert str(named) in r.stderr and case.expect in r.stderr and "Traceback" not in r.stderr
    assert not out.exists()


def test_real_command_line_folder_exit_0_and_skipped_count(tmp_path):
    case = next(c for c in CASES if c.id == "scenarionet-polyline-1d")
    folder = tmp_path / "in"
    GOOD["scenarionet"](folder / "good")
    case.build(folder / "bad")
    r = _cli("convert", "scenarionet", str(folder), "--out", str(tmp_path / "out"))
    assert r.returncode == 0, r.stderr
    assert "wrote 1 scenarios from 1 file(s)" in r.stdout and "skipped 1" in r.stdout
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("skipped ") and "Traceback" not in r.stderr


def test_oversize_pickles_are_refused_before_allocating(tmp_path, capsys):
    """bytearray(8 GiB), list(range(10**9)), a (10**9,) object array: refused, memory flat."""
    ids = ["scenarionet-bytearray-8gb", "scenarionet-list-range-1e9", "scenarionet-object-array-1e9"]
    ids += ["scenarionet-reconstruct-1gb", "scenarionet-binbytes-8gb"]
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    for case in (c for c in CASES if c.id in ids):
        src, _ = case.build(tmp_path / case.name)
        assert main(["convert", "scenarionet", str(src), "--out", str(tmp_path / "out")]) == 2
    capsys.readouterr()
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 200 * 1024


def test_docs_table_lists_every_case():
    doc = (ROOT / "docs" / "robustness.md").read_text()
    assert table(CASES) in doc, "docs/robustness.md is out of date: python tests/malformed_corpus.py --table"
