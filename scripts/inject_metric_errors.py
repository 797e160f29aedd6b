"""Inject the metric errors of the benchmark-trust issue into a copy of the package and check that
the metric tests fail on each (docs/benchmark.md).

    python scripts/inject_metric_errors.py      # prints KILLED / SURVIVED per injected error
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COMFORT = "src/int2planner/metrics/closed_loop/comfort.py"
OFF = 'np.ones(s["{0}"].shape[:-1], bool)'
CASES: dict[str, tuple[str, list[tuple[str, str]]]] = {
    "comfort: 5 of 7 bounds disabled": (
        COMFORT,
        [
            (f'_inside(s["{k}"], -b.max_abs_{k}, b.max_abs_{k})', OFF.format(k))
            for k in ("lat_accel", "yaw_rate", "yaw_accel", "lon_jerk", "jerk")
        ],
    ),
    "comfort: jerk window 15 -> 5": (COMFORT, [("JERK_WINDOW = 15", "JERK_WINDOW = 5")]),
    "comfort: acceleration window 8 -> 5": (COMFORT, [("ACCEL_WINDOW = 8", "ACCEL_WINDOW = 5")]),
    "drivable area: 0.3 -> 0.35 m": (
        "src/int2planner/metrics/closed_loop/drivable_area.py",
        [("MAX_VIOLATION_M = 0.3", "MAX_VIOLATION_M = 0.35")],
    ),
    "progress: no 'below -2 m scores 0' branch": (
        "src/int2planner/metrics/closed_loop/progress.py",
        [("if ego < -MIN_PROGRESS_M:", "if False:")],
    ),
}
TESTS = ["tests/test_metrics_closed_loop.py", "tests/test_metrics_mutation_closed_loop.py"]
PYTEST = ["-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", "-m", "not sumo", *TESTS]


def main() -> int:
    survived = 0
    with tempfile.TemporaryDirectory() as tmp:
        copy = Path(tmp)
        shutil.copytree(ROOT / "src", copy / "src")
        shutil.copytree(ROOT / "tests", copy / "tests", ignore=shutil.ignore_patterns("__pycache__"))
        env = {**os.environ, "PYTHONPATH": str(copy / "src"), "OMP_NUM_THREADS": "1"}
        for name, (rel, subs) in CASES.items():
            path = copy / rel
            original = path.read_text()
            text = original
            for old, new in subs:
                if old not in text:
                    raise SystemExit(f"{rel}: {old!r} not found; update this script")
                text = text.replace(old, new)
            path.write_text(text)
            run = subprocess.run(
                [sys.executable, *PYTEST],
                cwd=copy,
                env=env,
                capture_output=True,
                text=True,
            )
            path.write_text(original)
            summary = run.stdout.strip().splitlines()[-1] if run.stdout.strip() else run.stderr[-200:]
            killed = run.returncode == 1
            survived += not killed
            print(f"{'KILLED  ' if killed else 'SURVIVED'} {name} ({summary})", flush=True)
    return 1 if survived else 0


if __name__ == "__main__":
    sys.exit(main())
