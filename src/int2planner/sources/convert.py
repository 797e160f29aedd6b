"""``int2planner convert {av2,waymo,scenarionet} SRC --out DIR``: real logs -> a scenario dataset.

SRC is one input (a file, or an AV2 scenario / log folder) or a folder searched recursively for
many. Inputs are converted in batches (one TFRecord file, or up to :data:`FILES_PER_BATCH`
AV2 folders / ScenarioNet pickles); each batch is one unit of the :class:`DatasetWriter`, so an
interrupted run resumes at the first unfinished batch when rerun with the same arguments and the
same SRC content. A batch writes one shard per scenario length ``T`` (see
:mod:`int2planner.sources.common`: Waymo's scenarios are 91 steps, the others 101).

Bad input: with a single input, an unreadable file raises :class:`InputError` naming it. With a
folder, each bad file is skipped and listed in the report (and the manifest) with its reason, and
the rest still converts; a folder with nothing convertible raises :class:`InputError`.
"""

from __future__ import annotations

import hashlib
import shutil
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from int2planner.errors import InputError
from int2planner.scenario.containers import Scenario
from int2planner.sources.common import (
    DT_S,
    FUTURE_STEPS,
    HISTORY_STEPS,
    MIN_FUTURE_STEPS,
    RawLog,
    is_10hz,
    scenarios_from_log,
)
from int2planner.store import DatasetWriter

KINDS = ("av2", "waymo", "scenarionet")
FILES_PER_BATCH = 64
CONVERTER_VERSION = 1
_SPLIT_NAMES = {
    "train": "train",
    "training": "train",
    "val": "val",
    "valid": "val",
    "validation": "val",
    "test": "test",
    "testing": "test",
}


@dataclass
class ConvertReport:
    """What a conversion did: scenarios written, inputs converted, inputs skipped with reasons."""

    scenarios: int = 0
    converted: int = 0
    skipped: list[tuple[Path, str]] = field(default_factory=list)
    manifest: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class _Adapter:
    find_units: Callable[[Path], list[Path]]
    read_logs: Callable[[Path], Iterator[RawLog]]
    looks_for: str


def _adapter(kind: str) -> _Adapter:
    if kind == "av2":
        from int2planner.sources import av2

        av2._require_av2()
        return _Adapter(
            av2.find_units, lambda p: iter([av2.read_unit(p)]), "scenario_*.parquet / annotations.feather"
        )
    if kind == "waymo":
        from int2planner.sources import waymo

        return _Adapter(waymo.find_units, waymo.read_file, "*tfrecord* files")
    if kind == "scenarionet":
        from int2planner.sources import scenarionet

        return _Adapter(scenarionet.find_units, lambda p: iter([scenarionet.read_file(p)]), "*.pkl files")
    raise InputError(f"kind {kind!r}: expected one of {', '.join(KINDS)}")


def split_of(path: Path, root: Path | None = None) -> str:
    """The dataset split named by the input's path below ``root`` (``root``'s own name included),
    e.g. WOMD's ``training.tfrecord-*`` / ``validation/``, AV2's ``train/``; else ``train``."""
    if root is not None and path.is_relative_to(root):
        parts: tuple[str, ...] = (root.name, *path.relative_to(root).parts)
    else:
        parts = (path.name,)
    for part in reversed(parts):
        name = part.lower()
        for token in (name, name.split(".")[0], name.split("_")[0], name.split("-")[0]):
            if token in _SPLIT_NAMES:
                return _SPLIT_NAMES[token]
    return "train"


def _batches(kind: str, units: list[Path]) -> list[list[Path]]:
    if kind == "waymo":
        return [[u] for u in units]
    return [units[i : i + FILES_PER_BATCH] for i in range(0, len(units), FILES_PER_BATCH)]


def _batch_key(kind: str, batch: list[Path], root: Path) -> str:
    rel = "\n".join(str(p.relative_to(root)) if p.is_relative_to(root) else str(p) for p in batch)
    return f"{kind}:{batch[0].name}+{len(batch)}:{hashlib.sha1(rel.encode()).hexdigest()[:12]}"


def convert_unit(kind: str, unit: Path, stride: int | None = None) -> tuple[list[Scenario], bool]:
    """Scenarios of one input; (scenarios, whether any log was resampled). Raises InputError."""
    adapter = _adapter(kind)
    out: list[Scenario] = []
    resampled = False
    reasons: list[str] = []
    for log in adapter.read_logs(unit):
        resampled |= not is_10hz(log.timestamps_s)
        try:
            scenarios, why = scenarios_from_log(log, stride=stride)
        except ValueError as e:
            raise InputError(f"{unit}: log {log.log_id}: cannot be converted ({e})") from None
        out.extend(scenarios)
        if why:
            reasons.append(f"log {log.log_id}: {why}")
    if not out:
        raise InputError(f"{unit}: no scenario ({'; '.join(reasons) or 'the input holds no log'})")
    return out, resampled


def convert_dataset(
    kind: str,
    src: Path | str,
    out: Path | str,
    overwrite: bool = False,
    stride: int | None = None,
) -> ConvertReport:
    """Convert ``src`` (file or folder) of source ``kind`` into the dataset folder ``out``."""
    src, out = Path(src), Path(out)
    adapter = _adapter(kind)
    if not src.exists():
        raise InputError(f"SRC {src}: does not exist")
    units = adapter.find_units(src)
    if not units:
        raise InputError(f"SRC {src}: no {kind} input found (looked for {adapter.looks_for})")
    single = src.is_file() or (len(units) == 1 and units[0] == src)
    # a single input is converted before the output folder is touched, so bad input leaves no trace
    ready = {units[0]: convert_unit(kind, units[0], stride)} if single else {}
    root = src if src.is_dir() else src.parent
    settings = {
        "kind": kind,
        "src": str(src.resolve()),
        "converter_version": CONVERTER_VERSION,
        "dt_s": DT_S,
        "history_steps": HISTORY_STEPS,
        "future_steps": FUTURE_STEPS,
        "min_future_steps": MIN_FUTURE_STEPS,
        "window_stride_steps": stride,
        "resampling": "linear to 10 Hz where the source rate differs; traffic lights hold",
    }
    fresh = not out.exists() or (out.is_dir() and not any(out.iterdir()))
    writer = DatasetWriter(out, source=kind, settings=settings, overwrite=overwrite)
    report = ConvertReport()
    resampled_logs = 0
    done = writer.done_units
    seen_ids: set[str] = set()
    for batch in _batches(kind, units):
        key = _batch_key(kind, batch, root)
        if key in done:
            report.converted += len(batch)
            continue
        by_steps: dict[int, tuple[list[Scenario], list[str]]] = {}
        for unit in batch:
            try:
                scenarios, resampled = ready.pop(unit) if unit in ready else convert_unit(kind, unit, stride)
            except InputError as e:
                report.skipped.append((unit, _reason(str(e), unit)))
                continue
            dup = [s.scenario_id for s in scenarios if s.scenario_id in seen_ids]
            if dup:
                report.skipped.append((unit, f"duplicate scenario id {dup[0]!r}"))
                continue
            seen_ids.update(s.scenario_id for s in scenarios)
            resampled_logs += int(resampled)
            report.converted += 1
            split = split_of(unit, root)
            for s in scenarios:
                group = by_steps.setdefault(s.agents.num_steps, ([], []))
                group[0].append(s)
                group[1].append(split)
        for steps, (scenarios, splits) in sorted(by_steps.items()):
            unit_key = f"{key}#T{steps}"
            if unit_key in done:
                continue
            writer.write_shard(scenarios, splits, unit=unit_key)  # each log's map goes inside the shard
        writer.write_shard([], [], unit=key)
    if report.converted == 0:
        _discard(out, fresh)
        first = f" (first: {report.skipped[0][0]}: {report.skipped[0][1]})" if report.skipped else ""
        raise InputError(f"SRC {src}: nothing convertible, {len(report.skipped)} input(s) skipped{first}")
    future_counts: Counter[str] = Counter()
    for rec in writer.shards:
        if "#T" in rec.unit:
            steps = int(rec.unit.rsplit("#T", 1)[1])
            future_counts[str(steps - HISTORY_STEPS - 1)] += rec.scenarios
    report.scenarios = writer.num_scenarios
    report.manifest = writer.finish(
        extra={
            "conversion": {
                "kind": kind,
                "current_index": HISTORY_STEPS,
                "future_steps": dict(sorted(future_counts.items())),
                "resampled_logs_this_run": resampled_logs,
                "converted_inputs": report.converted,
                "skipped": [[str(p), r] for p, r in report.skipped],
            }
        }
    )
    return report


def _reason(message: str, unit: Path) -> str:
    """An InputError message without the leading file name (the report names the file)."""
    prefix = f"{unit}: "
    return message[len(prefix) :] if message.startswith(prefix) else message


def _discard(out: Path, fresh: bool) -> None:
    """Remove a dataset folder this run created and filled with nothing."""
    if fresh and out.is_dir():
        shutil.rmtree(out, ignore_errors=True)
