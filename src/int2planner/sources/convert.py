"""``int2planner convert {av2,waymo,scenarionet} SRC --out DIR``: real logs -> a scenario dataset.

SRC is one input (a file, or an AV2 scenario / log folder) or a folder searched recursively for
many. Inputs are converted in batches (one TFRecord file, or up to :data:`FILES_PER_BATCH`
AV2 folders / ScenarioNet pickles); each batch is one unit of the :class:`DatasetWriter`, so an
interrupted run resumes at the first unfinished batch when rerun with the same arguments and the
same SRC content. A batch writes one shard per scenario length ``T`` (see
:mod:`int2planner.sources.common`: Waymo's scenarios are 91 steps, the others 101), then a
marker (an empty shard record) whose unit names the batch and records what it did: scenarios
written, inputs converted, inputs skipped with their reasons.

**Resuming**: the :class:`DatasetWriter` checks every shard on disk when it opens the folder
(present, readable, the scenarios recorded) and drops any other; then a batch counts as done only
when its marker is there and its kept shards hold the scenarios the marker says
(:func:`_drop_unfinished_batches`). Any other batch is redone: the writer forgets its records and
removes its files, never reusing a shard file name, and rebuilds the manifest's counts and maps
from the shards kept, so a resumed run ends with what an uninterrupted one writes, never counting
a scenario twice.

Bad input: with a single input, an unreadable file raises :class:`InputError` naming it. With a
folder, each bad file is skipped and listed in the report (and the manifest) with its reason, and
the rest still converts; a folder with nothing convertible raises :class:`InputError`. Any failure
while reading one input counts as that input's failure: errors that are not an
:class:`InputError` are reported as ``internal error: <type>: <message>``. Reasons are one line.
"""

from __future__ import annotations

import hashlib
import json
import re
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
CONVERTER_VERSION = 2  # 2: batch markers record what the batch did; inputs checked field by field
_DONE = "done:"  # a batch marker's unit: "<batch key>#done:<json>"; its shards: "<batch key>#T<steps>"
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
    """The batch's unit name; it holds no ``#`` (which separates it from a shard's suffix)."""
    rel = "\n".join(str(p.relative_to(root)) if p.is_relative_to(root) else str(p) for p in batch)
    digest = hashlib.sha1(rel.encode("utf-8", "surrogateescape")).hexdigest()[:12]
    return f"{kind}:{batch[0].name.replace('#', '_')}+{len(batch)}:{digest}"


def _one_line(text: str, limit: int = 2000) -> str:
    """``text`` as one printable line (control characters and undecodable bytes escaped)."""
    text = re.sub(r"[\x00-\x1f\x7f]+", " ", text).strip()
    text = text.encode("utf-8", "backslashreplace").decode("utf-8")
    return text if len(text) <= limit else text[: limit - 3] + "..."


def convert_unit(kind: str, unit: Path, stride: int | None = None) -> tuple[list[Scenario], bool]:
    """Scenarios of one input; (scenarios, whether any log was resampled).

    Raises :class:`InputError` naming the input for any failure to read or convert it; a failure
    that is not an :class:`InputError` is labelled ``internal error``."""
    try:
        return _convert_unit(kind, unit, stride)
    except InputError as e:
        message = str(e)
    except Exception as e:  # one input must not abort a conversion, whatever it makes the code do
        message = f"internal error: {type(e).__name__}: {e}"
    if str(unit) not in message:
        message = f"{unit}: {message}"
    raise InputError(_one_line(message)) from None


def _convert_unit(kind: str, unit: Path, stride: int | None) -> tuple[list[Scenario], bool]:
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
    try:
        return _convert_all(kind, src, out, units, root, settings, ready, fresh, overwrite, stride)
    except OSError as e:  # the output side (disk full, permissions): what was written is kept
        raise InputError(f"--out {out}: cannot write ({e.strerror or e}); rerun to resume") from None


def _convert_all(
    kind: str,
    src: Path,
    out: Path,
    units: list[Path],
    root: Path,
    settings: dict[str, Any],
    ready: dict[Path, tuple[list[Scenario], bool]],
    fresh: bool,
    overwrite: bool,
    stride: int | None,
) -> ConvertReport:
    writer = DatasetWriter(out, source=kind, settings=settings, overwrite=overwrite)
    _drop_unfinished_batches(writer)
    seen_ids = writer.scenario_ids()
    report = ConvertReport()
    resampled_logs = 0
    markers = _markers(writer.done_units)
    for batch in _batches(kind, units):
        key = _batch_key(kind, batch, root)
        if key in markers:
            info = markers[key]
            report.converted += int(info["converted"])
            report.skipped.extend((Path(p), str(r)) for p, r in info["skipped"])
            continue
        converted, skipped = 0, []
        by_steps: dict[int, tuple[list[Scenario], list[str]]] = {}
        for unit in batch:
            try:
                scenarios, resampled = ready.pop(unit) if unit in ready else convert_unit(kind, unit, stride)
            except InputError as e:
                skipped.append((unit, _reason(str(e), unit)))
                continue
            dup = [s.scenario_id for s in scenarios if s.scenario_id in seen_ids]
            if dup:
                skipped.append((unit, f"duplicate scenario id {dup[0]!r}"))
                continue
            seen_ids.update(s.scenario_id for s in scenarios)
            resampled_logs += int(resampled)
            converted += 1
            split = split_of(unit, root)
            for s in scenarios:
                group = by_steps.setdefault(s.agents.num_steps, ([], []))
                group[0].append(s)
                group[1].append(split)
        written = 0  # (_drop_unfinished_batches left no shard of a batch without its marker)
        for steps, (scenarios, splits) in sorted(by_steps.items()):
            writer.write_shard(scenarios, splits, unit=f"{key}#T{steps}")  # each log's map goes inside
            written += len(scenarios)
        info = {"scenarios": written, "converted": converted, "skipped": [[str(p), r] for p, r in skipped]}
        writer.write_shard([], [], unit=f"{key}#{_DONE}{json.dumps(info, sort_keys=True)}")
        report.converted += converted
        report.skipped.extend(skipped)
    if report.converted == 0:
        _discard(out, fresh)
        first = f" (first: {report.skipped[0][0]}: {report.skipped[0][1]})" if report.skipped else ""
        raise InputError(
            _one_line(f"SRC {src}: nothing convertible, {len(report.skipped)} input(s) skipped{first}")
        )
    future_counts: Counter[str] = Counter()
    for rec in writer.shards:
        _, sep, suffix = rec.unit.partition("#")
        if sep and rec.file and re.fullmatch(r"T\d+", suffix):
            future_counts[str(int(suffix[1:]) - HISTORY_STEPS - 1)] += rec.scenarios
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


def _markers(units: set[str]) -> dict[str, dict[str, Any]]:
    """Batch key -> what the batch did, from the markers among ``units``."""
    out: dict[str, dict[str, Any]] = {}
    for unit in units:
        key, sep, suffix = unit.partition("#")
        if sep and suffix.startswith(_DONE):
            try:
                info = json.loads(suffix[len(_DONE) :])
                out[key] = {
                    "scenarios": int(info["scenarios"]),
                    "converted": int(info["converted"]),
                    "skipped": [(str(p), str(r)) for p, r in info["skipped"]],
                }
            except (ValueError, KeyError, TypeError):
                continue  # not one of ours: the batch is redone
    return out


def _drop_unfinished_batches(writer: DatasetWriter) -> None:
    """Make the writer forget every batch that is not complete on disk: no marker, or its kept
    shards (the writer dropped those that do not read back) holding fewer scenarios than the
    marker says. Records that belong to no batch (not written by this converter) go too."""
    while True:
        markers = _markers(writer.done_units)
        units: dict[str, list[str]] = {}
        written: Counter[str] = Counter()
        for rec in writer.shards:
            key, sep, _ = rec.unit.partition("#")
            units.setdefault(key if sep else rec.unit, []).append(rec.unit)
            written[key] += rec.scenarios if rec.file else 0
        bad = [
            unit
            for key, members in units.items()
            if key not in markers or written[key] != markers[key]["scenarios"]
            for unit in members
        ]
        if not bad:
            return
        writer.drop_units(bad)  # may drop shards of other batches that used a map in these


def _reason(message: str, unit: Path) -> str:
    """An InputError message without the leading file name (the report names the file)."""
    prefix = f"{unit}: "
    return message[len(prefix) :] if message.startswith(prefix) else message


def _discard(out: Path, fresh: bool) -> None:
    """Remove a dataset folder this run created and filled with nothing."""
    if fresh and out.is_dir():
        shutil.rmtree(out, ignore_errors=True)
