import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))


@pytest.fixture(scope="session")
def tiny_cl_ds(tmp_path_factory) -> Path:
    """Two 15 s closed-loop scenarios of a 3 x 3 SUMO grid (seed 4), generated once per session."""
    from int2planner.cli import main

    out = tmp_path_factory.mktemp("tiny_cl") / "ds"
    args = ["generate", "--out", str(out), "--network", "grid", "--seed", "4", "--scenarios", "2"]
    args += ["--horizon-s", "15", "--grid-size", "3", "--warmup-s", "40", "--record-s", "60", "--quiet"]
    assert main(args) == 0
    return out
