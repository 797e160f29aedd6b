"""The dataset store's malformed-input corpus (tests/malformed_store_corpus.py) through every
command that reads a dataset: ``info``, ``render``, ``evaluate`` and ``simulate --limit 1``.

Each case, each of its commands: exit 2, exactly one line on stderr (``error: <file>: ...`` with
the case's field), nothing on stdout, no traceback, no Python warning, no output file, and the
dataset folder left as it was. A few cases go through the real command line in a subprocess.
docs/robustness.md lists every case.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

from int2planner.cli import main
from malformed_store_corpus import all_cases, table, write_valid

CASES = all_cases()
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def valid(tmp_path_factory) -> Path:
    return write_valid(tmp_path_factory.mktemp("valid") / "ds")


def _argv(command: str, data: Path, out: Path, scenario: str) -> list[str]:
    """The command line of ``command`` on ``data``, writing under ``out``."""
    if command == "info":
        return ["info", str(data)]
    if command == "render":
        return ["render", "--data", str(data), "--scenario", scenario, "--out", str(out / "x.png")]
    planner = ["--planner", "log_replay", "--quiet"]
    if command == "evaluate":
        return ["evaluate", "--data", str(data), *planner, "--out", str(out / "r.json")]
    return ["simulate", "--data", str(data), *planner, "--out", str(out / "s.json"), "--limit", "1"]


def _run(argv: list[str], capsys) -> tuple[int, str, str, list[str]]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        code = main(argv)
    captured = capsys.readouterr()
    ours = [str(w.message) for w in caught if not issubclass(w.category, DeprecationWarning)]
    return code, captured.out, captured.err, ours


def _snapshot(folder: Path) -> dict[str, tuple[int, int, int]]:
    """(size, mode, mtime) of everything under ``folder``, links not followed."""
    out = {}
    for p in [folder, *folder.rglob("*")] if folder.exists() else []:
        st = p.lstat()
        out[str(p.relative_to(folder))] = (st.st_size, st.st_mode, st.st_mtime_ns)
    return out


def test_corpus_has_30_cases_with_unique_names_and_known_commands():
    assert len(CASES) >= 30
    assert len({c.name for c in CASES}) == len(CASES)
    assert all(c.commands and set(c.commands) <= {"info", "render", "evaluate", "simulate"} for c in CASES)


def test_the_valid_dataset_reads_in_every_command(valid, tmp_path, capsys):
    """The corpus breaks a dataset every command reads (simulate stops at the closed-loop check,
    after reading it: the hand-made scenarios have no SUMO state)."""
    for command in ("info", "render", "evaluate"):
        code, _, err, caught = _run(_argv(command, valid, tmp_path, "s2"), capsys)
        assert code == 0 and not caught, (command, err, caught)
    assert (tmp_path / "x.png").read_bytes()[:4] == b"\x89PNG" and (tmp_path / "r.json").is_file()
    code, _, err, _ = _run(_argv("simulate", valid, tmp_path, "s0"), capsys)
    assert code == 2 and "scenario s0 has no SUMO state to restart from" in err, err


def test_info_shows_an_incomplete_dataset(valid, tmp_path, capsys):
    case = next(c for c in CASES if c.name == "complete-false")
    ds = tmp_path / "ds"
    shutil.copytree(valid, ds)
    case.build(ds)
    code, out, err, _ = _run(["info", str(ds)], capsys)
    assert code == 0 and "complete: False" in out and not err


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.name)
def test_malformed_dataset_exits_2_with_one_line(case, valid, tmp_path, capsys):
    ds = tmp_path / "ds"
    shutil.copytree(valid, ds, symlinks=True)
    data, named = case.build(ds)
    before = _snapshot(ds)
    for command in case.commands:
        out = tmp_path / f"out_{command}"
        out.mkdir()
        code, stdout, err, caught = _run(_argv(command, data, out, case.scenario), capsys)
        lines = err.splitlines()
        assert code == 2, (command, err)
        assert len(lines) == 1 and lines[0].startswith("error: "), (command, err)
        assert str(named) in lines[0] and case.expect in lines[0], (command, lines[0])
        assert "Traceback" not in err and not stdout, (command, err, stdout)
        assert not caught, (command, caught)
        assert not any(out.iterdir()), (
            command,
            sorted(p.name for p in out.iterdir()),
        )  # nothing half-written
        assert _snapshot(ds) == before, command  # readers leave the dataset alone
    assert not (tmp_path / "PWNED").exists()  # a pickle in a shard never runs


def _cli(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "default"}
    cmd = [sys.executable, "-m", "int2planner.cli", *args]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300, cwd=ROOT)


@pytest.mark.parametrize(
    "name, command",
    [("manifest-not-utf8", "info"), ("shard-empty", "render"), ("pickled-object-array", "simulate")],
)
def test_real_command_line_behaves_the_same(name, command, valid, tmp_path):
    case = next(c for c in CASES if c.name == name)
    ds = tmp_path / "ds"
    shutil.copytree(valid, ds)
    data, named = case.build(ds)
    r = _cli(*_argv(command, data, tmp_path, case.scenario))
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("error: "), r.stderr
    assert str(named) in r.stderr and case.expect in r.stderr and "Traceback" not in r.stderr
    assert not r.stdout and not (tmp_path / "x.png").exists() and not (tmp_path / "s.json").exists()
    assert not (tmp_path / "PWNED").exists()


def test_docs_table_lists_every_case():
    doc = (ROOT / "docs" / "robustness.md").read_text()
    assert table(CASES) in doc, "docs/robustness.md is out of date: python tests/malformed_corpus.py --table"
