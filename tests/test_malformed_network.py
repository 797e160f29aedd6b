"""The SUMO network corpus (tests/malformed_networks.py) through ``int2planner generate``.

Each case: exit 2, exactly one line on stderr (``error: --network <file>: ...`` with the case's
reason), no traceback, no output folder, and SUMO never started (every case fails in the
validation that runs before it). docs/robustness.md lists every case.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from int2planner.cli import main
from int2planner.sources.sumo import demand, network
from int2planner.sources.sumo import generate as gen
from malformed_networks import all_cases, base_network, table, write_base

CASES = all_cases()
ROOT = Path(__file__).resolve().parents[1]
SMALL = ["--scenarios", "5", "--grid-size", "2", "--warmup-s", "20", "--record-s", "25", "--quiet"]


def _generate(net: Path, out: Path) -> int:
    return main(["generate", "--out", str(out), "--network", str(net), *SMALL])


def test_corpus_has_30_cases_with_unique_names():
    assert len(CASES) >= 30
    assert len({c.name for c in CASES}) == len(CASES)


def test_the_base_network_is_valid(tmp_path):
    path = write_base(tmp_path)
    network.check_network_file(path)
    info = network.read_network(path, "base")
    assert len(info.edge_lanes) >= 8 and len(info.map.lane_ids) > 50
    assert b"A0A1_1" in base_network()  # the lane most cases break


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.name)
def test_bad_network_exits_2_with_one_line_before_sumo(case, tmp_path, capsys, monkeypatch):
    def no_run(*args):
        raise AssertionError("a SUMO run started on a malformed network")

    monkeypatch.setattr(gen, "run_unit", no_run)
    net = case.build(tmp_path / "in")
    out = tmp_path / "out"
    code = _generate(net, out)
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert code == 2, err
    assert len(lines) == 1, err
    (line,) = lines
    assert line.startswith(f"error: --network {net}: "), line
    assert case.expect in line, line
    assert "Traceback" not in err
    assert not out.exists()


@pytest.mark.parametrize("name", ["not-utf8", "gzip-truncated", "no-connections"])
def test_real_command_line_behaves_the_same(name, tmp_path):
    case = next(c for c in CASES if c.name == name)
    net = case.build(tmp_path / "in")
    out = tmp_path / "out"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "int2planner.cli", "generate", "--out", str(out), "--network", str(net)]
    r = subprocess.run([*cmd, *SMALL], capture_output=True, text=True, env=env, timeout=300, cwd=ROOT)
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and r.stderr.startswith(f"error: --network {net}: "), r.stderr
    assert case.expect in r.stderr and "Traceback" not in r.stderr
    assert not out.exists()


def test_a_run_that_finds_no_trips_leaves_no_output_folder(tmp_path, capsys, monkeypatch):
    """Validation passes, then randomTrips finds no car trip in the run: exit 2, one line naming
    the file as given, and the output folder the run had created is removed."""
    real = demand._random_trips

    def no_car_trips(net, out, seed, end_s, args, what):
        if what == "randomTrips for car":
            raise RuntimeError("randomTrips for car failed: Error: Trips couldn't be generated as requested.")
        real(net, out, seed, end_s, args, what)

    monkeypatch.setattr(demand, "_random_trips", no_car_trips)
    net = write_base(tmp_path / "in")
    out = tmp_path / "out"
    assert _generate(net, out) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: --network {net}: no car trips possible"), err
    assert not out.exists()


def test_docs_table_lists_every_case():
    doc = (ROOT / "docs" / "robustness.md").read_text()
    assert table(CASES) in doc, "docs/robustness.md is out of date: python tests/malformed_corpus.py --table"
