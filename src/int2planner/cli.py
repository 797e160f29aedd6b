"""The ``int2planner`` command line (the YAML/CLI edge; library code takes typed arguments).

Exit codes: 0 success, 2 bad input (one line naming the file or flag), 1 internal failure.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from int2planner.errors import InputError


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="int2planner")
def cli() -> None:
    """Int2Planner: intention-based multi-modal motion planning, with SUMO data and tooling."""


@cli.command()
@click.option("--out", type=click.Path(path_type=Path), required=True, help="Dataset folder to write.")
@click.option(
    "--network",
    default="grid",
    show_default=True,
    help="grid, random, spider (generated from the seed) or a path to a SUMO .net.xml.",
)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--scenarios", type=int, default=200, show_default=True, help="Scenarios to write.")
@click.option(
    "--horizon-s",
    type=click.Choice(["8", "15"]),
    default="8",
    show_default=True,
    help="Future length: 8 s (training) or 15 s (closed loop, with SUMO restart states).",
)
@click.option("--workers", type=int, default=1, show_default=True, help="SUMO processes in parallel.")
@click.option("--grid-size", type=int, default=5, show_default=True, help="Junctions per side (grid).")
@click.option(
    "--warmup-s", type=float, default=90.0, show_default=True, help="Simulated time before recording."
)
@click.option("--record-s", type=float, default=120.0, show_default=True, help="Recorded time per SUMO run.")
@click.option("--overwrite", is_flag=True, help="Replace an existing dataset in --out.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
def generate(
    out: Path,
    network: str,
    seed: int,
    scenarios: int,
    horizon_s: str,
    workers: int,
    grid_size: int,
    warmup_s: float,
    record_s: float,
    overwrite: bool,
    quiet: bool,
) -> None:
    """Generate a scenario dataset with the SUMO traffic simulator."""
    from int2planner.sources.sumo.generate import GenerateConfig, generate_dataset

    config = GenerateConfig(
        network=network,
        seed=seed,
        scenarios=scenarios,
        horizon_s=int(horizon_s),
        workers=workers,
        grid_size=grid_size,
        warmup_s=warmup_s,
        record_s=record_s,
    )
    manifest = generate_dataset(config, out, overwrite=overwrite, progress=not quiet)
    click.echo(
        f"wrote {manifest['scenarios']} scenarios to {out} "
        f"({len(manifest['maps'])} map(s), {len(manifest['shards'])} shard(s))"
    )
    click.echo(_format_info(_info(out)))


@cli.command()
@click.argument("kind", type=click.Choice(["av2", "waymo", "scenarionet"]))
@click.argument("src", type=click.Path(path_type=Path))
@click.option("--out", type=click.Path(path_type=Path), required=True, help="Dataset folder to write.")
@click.option("--overwrite", is_flag=True, help="Replace an existing dataset in --out.")
def convert(kind: str, src: Path, out: Path, overwrite: bool) -> None:
    """Convert real driving logs (a file or a folder of many) into a scenario dataset."""
    from int2planner.sources.convert import convert_dataset

    report = convert_dataset(kind, src, out, overwrite=overwrite)
    click.echo(f"wrote {report.scenarios} scenarios from {report.converted} file(s) to {out}")
    for path, reason in report.skipped:
        click.echo(f"skipped {path}: {reason}", err=True)


def _info(path: Path) -> dict:
    from int2planner.store import Dataset

    return Dataset(path, allow_incomplete=True).info()


def _format_info(info: dict) -> str:
    lines = [
        f"source: {info['source']}   format: {info['format_version']}   complete: {info['complete']}",
        f"scenarios: {info['scenarios']}   splits: {info['splits']}   maps: {info['maps']}",
        "types:",
    ]
    lines += [f"  {k:<58} {v}" for k, v in sorted(info["types"].items(), key=lambda kv: -kv[1])]
    return "\n".join(lines)


@cli.command()
@click.argument("path", type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
def info(path: Path, as_json: bool) -> None:
    """What a dataset holds."""
    data = _info(path)
    click.echo(json.dumps(data, indent=1) if as_json else _format_info(data))


@cli.command()
@click.option("--data", type=click.Path(path_type=Path), required=True, help="Dataset folder.")
@click.option("--scenario", "scenario_id", required=True, help="Scenario id (see `info`).")
@click.option("--out", type=click.Path(path_type=Path), required=True, help="Image file (.png).")
@click.option("--radius", type=float, default=70.0, show_default=True, help="View half-width [m].")
def render(data: Path, scenario_id: str, out: Path, radius: float) -> None:
    """Draw a bird's-eye view of one scenario."""
    from int2planner.store import Dataset
    from int2planner.viz.render import render_scenario

    if out.suffix.lower() != ".png":
        raise InputError(f"--out {out}: only .png is supported")
    scenario = Dataset(data).get(scenario_id)
    render_scenario(scenario, out, radius_m=radius)
    click.echo(f"wrote {out}")


def main(argv: list[str] | None = None) -> int:
    """Entry point: runs the CLI and maps errors to exit codes."""
    try:
        cli.main(args=argv, prog_name="int2planner", standalone_mode=False)
    except InputError as e:
        click.echo(f"error: {e}", err=True)
        return 2
    except click.exceptions.Exit as e:
        return int(e.exit_code)
    except click.ClickException as e:
        e.show()
        return 2
    except click.Abort:
        click.echo("aborted", err=True)
        return 1
    except KeyboardInterrupt:
        click.echo("interrupted", err=True)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
