"""Traffic demand for a SUMO run: vehicle-type distributions and random trips per class.

Vehicle types are sampled here from the run's seed (sizes, acceleration, driver imperfection),
written as SUMO ``vTypeDistribution``s; trips come from SUMO's ``randomTrips.py``, one call per
class, with rates given as insertion densities (vehicles per hour per km of road) so that small
and large networks are equally busy.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from int2planner.errors import InputError
from int2planner.sources.sumo import tools


@dataclass(frozen=True)
class ClassDemand:
    """One traffic class: SUMO vClass, how many, and its size ranges [m]."""

    name: str
    vclass: str
    density: float  # insertions per hour per km of road
    length: tuple[float, float]
    width: tuple[float, float]
    max_speed: tuple[float, float]  # [m/s]
    variants: int = 6


CLASSES: tuple[ClassDemand, ...] = (
    ClassDemand("car", "passenger", 110.0, (3.7, 5.3), (1.65, 2.0), (13.0, 20.0), 10),
    ClassDemand("truck", "truck", 7.0, (6.5, 12.0), (2.3, 2.55), (11.0, 15.0)),
    ClassDemand("bus", "bus", 4.0, (10.5, 13.0), (2.5, 2.55), (11.0, 14.0), 3),
    ClassDemand("bicycle", "bicycle", 10.0, (1.6, 1.9), (0.55, 0.7), (4.0, 6.5)),
    ClassDemand("moped", "moped", 4.0, (1.9, 2.6), (0.8, 1.2), (8.0, 12.0), 3),
)
PEDESTRIAN_DENSITY = 45.0
CAR_MIN_DISTANCE_M = 150.0  # straight line from a trip's first junction to its last


def write_vtypes(path: Path, rng: np.random.Generator) -> None:
    """Write a vTypeDistribution per class (ids = class names) and a pedestrian distribution."""
    lines = ["<additional>"]
    for c in CLASSES:
        lines.append(f'  <vTypeDistribution id="{c.name}">')
        for k in range(c.variants):
            length = rng.uniform(*c.length)
            width = rng.uniform(*c.width)
            speed = rng.uniform(*c.max_speed)
            # comfortable drivers (nuPlan's comfort bounds: -4.05..2.40 m/s^2, jerk 4.13 m/s^3):
            # the Extended IDM limits jerk, unlike SUMO's default Krauss model
            accel = rng.uniform(1.5, 2.2) if c.vclass == "passenger" else rng.uniform(0.8, 1.4)
            decel = rng.uniform(2.5, 3.5)
            lines.append(
                f'    <vType id="{c.name}{k}" vClass="{c.vclass}" length="{length:.2f}" '
                f'width="{width:.2f}" maxSpeed="{speed:.2f}" accel="{accel:.2f}" decel="{decel:.2f}" '
                f'carFollowModel="EIDM" speedFactor="normc(1.0,0.08,0.8,1.2)" '
                f'lcStrategic="1.0" lcCooperative="1.0" lcSpeedGain="{rng.uniform(0.5, 1.5):.2f}" '
                f'latAlignment="center" probability="1"/>'
            )
        lines.append("  </vTypeDistribution>")
    lines.append('  <vTypeDistribution id="pedestrian">')
    for k in range(4):
        lines.append(
            f'    <vType id="ped{k}" vClass="pedestrian" length="{rng.uniform(0.25, 0.4):.2f}" '
            f'width="{rng.uniform(0.45, 0.65):.2f}" speedFactor="normc(1.0,0.1,0.7,1.3)" probability="1"/>'
        )
    lines.append("  </vTypeDistribution>")
    lines.append("</additional>")
    path.write_text("\n".join(lines) + "\n")


def _random_trips(net: Path, out: Path, seed: int, end_s: float, args: list[str], what: str) -> None:
    tools.random_trips(  # in this process: the same trips as the script, without its start-up
        [
            "-n",
            str(net),
            "-o",
            str(out),
            "-r",
            str(out.with_suffix(".rou.xml")),
            "--seed",
            str(seed),
            "-b",
            "0",
            "-e",
            f"{end_s:.1f}",
            *args,
        ],
        what,
    )


def write_trips(
    net: Path, folder: Path, seed: int, end_s: float, density_scale: float = 1.0, label: str | None = None
) -> list[Path]:
    """Random trips for every class and pedestrians over [0, end_s]; returns the files to load
    (the vehicle-type file first). ``label`` names the network in errors (default: its file name)."""
    rng = np.random.default_rng([seed, 11])
    vtypes = folder / "vtypes.add.xml"
    write_vtypes(vtypes, rng)
    files = [vtypes]
    for k, c in enumerate(CLASSES):
        out = folder / f"{c.name}.trips.xml"
        args = [
            "--prefix",
            f"{c.name}_",
            "--vclass",
            c.vclass,
            "--insertion-density",
            f"{c.density * density_scale:.2f}",
            "--fringe-factor",
            "5",
            "--min-distance",
            f"{CAR_MIN_DISTANCE_M:g}",
            "--validate",
            "--remove-loops",
            "--additional-files",
            str(vtypes),
            "--trip-attributes",
            f'type="{c.name}" departLane="best" departSpeed="max"',
        ]
        try:
            _random_trips(net, out, seed * 100 + k, end_s, args, f"randomTrips for {c.name}")
        except RuntimeError as e:
            if c.vclass == "passenger":
                raise InputError(f"--network {label or net.name}: no car trips possible ({e})") from None
            continue  # the network has no room for this class (e.g. no bus-permitted edges)
        files.append(out)
    out = folder / "pedestrian.trips.xml"
    args = [
        "--prefix",
        "ped_",
        "--pedestrians",
        "--insertion-density",
        f"{PEDESTRIAN_DENSITY * density_scale:.2f}",
        "--min-distance",
        "50",
        "--max-distance",
        "600",
        "--trip-attributes",
        'type="pedestrian"',
    ]
    try:
        _random_trips(net, out, seed * 100 + 99, end_s, args, "randomTrips for pedestrians")
        files.append(out)
    except RuntimeError:
        pass  # a network without sidewalks has no pedestrians
    return [f for f in files if f.exists() and f.stat().st_size > 0]
