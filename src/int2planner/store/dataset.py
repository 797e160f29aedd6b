"""The scenario store: a dataset folder with a manifest, map files and scenario shards.

Layout::

    DIR/manifest.json           format version, source, settings, shards, counts, complete flag
    DIR/maps/<map_id>.npz       one MapData per map shared by many scenarios (SUMO networks); a
                                map of a single log is stored inside its scenario's shard instead
    DIR/maps/<map_id>.net.xml.gz  (SUMO datasets) the network, for closed-loop restarts
    DIR/shards/shard_<n>.npz    up to ``shard_size`` scenarios, arrays concatenated (flat)

Files are numpy ``.npz`` archives read with ``allow_pickle=False`` (nothing in a dataset can
execute code). A shard is written to a temporary name and renamed into place, then the manifest
is rewritten the same way, so a killed writer leaves every listed shard complete; the manifest
says ``"complete": false`` until the writer finishes, and readers refuse an incomplete dataset
unless asked to read what is there. Reading streams one shard at a time, so memory stays flat in
the number of scenarios.

Resuming checks what is on disk (:meth:`DatasetWriter.__init__`): every listed shard must be there,
open, hold its members with their shapes and intact data and the number of scenarios recorded; any
other is dropped (its unit is redone) and the counts and maps are rebuilt from the shards kept.
Shard numbers are never reused. Readers check the manifest, each shard and each map as they load
it (:mod:`int2planner.store.checks`) and raise :class:`InputError` naming the file and the field.

Agent states are stored as float32 offsets from a per-scenario float64 origin (the ego at t0), so
precision stays at the millimetre level even in UTM-sized coordinates.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
import threading
import zipfile
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from int2planner.errors import InputError
from int2planner.scenario.containers import (
    AgentTracks,
    MapData,
    Ragged,
    Route,
    Scenario,
    SimRestart,
    TrafficLights,
)
from int2planner.store.checks import (
    FORMAT_VERSION,
    INLINE_PREFIX,
    MANIFEST,
    SHARD_COLUMNS,
    archive_path,
    check_map_arrays,
    check_offsets,
    check_shard,
    check_shard_layout,
    load_json_object,
    one_line,
    read_manifest,
    read_npz,
    verified_headers,
)

MAP_CACHE_SIZE = 16  # maps stored inside shards kept in memory at once
SHARD_NAME = re.compile(r"shard_(\d+)\.npz")
_UMASK_LOCK = threading.Lock()


def _umask() -> int:
    """The process umask, read from /proc on Linux (without changing it), else set and restored."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    with _UMASK_LOCK:
        mask = os.umask(0o022)
        os.umask(mask)
    return mask


def atomic_write(path: Path, write: Any) -> None:
    """Write a file through a temporary sibling and rename it into place; its mode follows the
    umask like any new file's (``mkstemp`` alone would make it 0600)."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.chmod(tmp, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _link_or_copy(src: Path, dst: Path) -> None:
    """``dst`` becomes a hard link to ``src`` (a copy across file systems), atomically."""
    tmp = dst.with_name(dst.name + ".part")
    tmp.unlink(missing_ok=True)
    try:
        os.link(src, tmp)
    except OSError:
        shutil.copyfile(src, tmp)
    os.replace(tmp, dst)


def _write_npz(f: Any, arrays: dict[str, np.ndarray]) -> None:
    """An ``.npz`` (zip of ``.npy``, deflated) with fixed entry dates, so that the same arrays
    always give the same bytes (``np.savez`` stamps the current time into the zip)."""
    with zipfile.ZipFile(f, mode="w", compression=zipfile.ZIP_DEFLATED, compresslevel=6) as z:
        for name, arr in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            with z.open(info, mode="w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asanyarray(arr), allow_pickle=False)


def _save_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    atomic_write(path, lambda f: _write_npz(f, arrays))


def _ragged_to(prefix: str, r: Ragged, out: dict[str, np.ndarray]) -> None:
    out[f"{prefix}.values"] = r.values
    out[f"{prefix}.offsets"] = r.offsets


def _ragged_from(prefix: str, d: dict[str, np.ndarray]) -> Ragged:
    return Ragged(d[f"{prefix}.values"], d[f"{prefix}.offsets"])


# ---------------------------------------------------------------------------------------------
# maps


def map_to_arrays(m: MapData) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {
        "map_id": np.array(m.map_id),
        "lane_ids": m.lane_ids,
        "kind": m.kind,
        "speed_limit": m.speed_limit,
        "left_neighbor": m.left_neighbor,
        "right_neighbor": m.right_neighbor,
        "area_ids": m.area_ids,
        "area_kind": m.area_kind,
        "left_boundary": m.left_boundary.values,
        "right_boundary": m.right_boundary.values,
    }
    _ragged_to("centerline", m.centerline, out)
    _ragged_to("successors", m.successors, out)
    _ragged_to("predecessors", m.predecessors, out)
    _ragged_to("area_polygons", m.area_polygons, out)
    return out


def map_from_arrays(d: dict[str, np.ndarray]) -> MapData:
    center = _ragged_from("centerline", d)
    return MapData(
        map_id=str(d["map_id"]),
        lane_ids=d["lane_ids"],
        centerline=center,
        left_boundary=Ragged(d["left_boundary"], center.offsets),
        right_boundary=Ragged(d["right_boundary"], center.offsets),
        kind=d["kind"],
        speed_limit=d["speed_limit"],
        successors=_ragged_from("successors", d),
        predecessors=_ragged_from("predecessors", d),
        left_neighbor=d["left_neighbor"],
        right_neighbor=d["right_neighbor"],
        area_ids=d["area_ids"],
        area_kind=d["area_kind"],
        area_polygons=_ragged_from("area_polygons", d),
    )


# ---------------------------------------------------------------------------------------------
# shards


def _concat(arrays: list[np.ndarray], empty_shape: tuple[int, ...], dtype: Any) -> np.ndarray:
    arrays = [a for a in arrays if len(a)]
    if not arrays:
        return np.zeros(empty_shape, dtype=dtype)
    return np.concatenate(arrays).astype(dtype, copy=False)


def _offsets(lengths: list[int]) -> np.ndarray:
    off = np.zeros(len(lengths) + 1, dtype=np.int64)
    np.cumsum(lengths, out=off[1:])
    return off


def scenarios_to_arrays(scenarios: list[Scenario], splits: list[str]) -> dict[str, np.ndarray]:
    """Pack scenarios (all with the same number of steps ``T``) into flat arrays of one shard."""
    num_steps = {s.agents.num_steps for s in scenarios}
    if len(num_steps) != 1:
        raise ValueError(f"a shard holds scenarios of one length, got step counts {num_steps}")
    (t,) = num_steps
    origins = np.stack([s.ego_states[s.current_index, :2] for s in scenarios]).astype(np.float64)
    rel_states = []
    for s, o in zip(scenarios, origins):
        st = s.agents.states.copy()
        st[..., 0:2] -= o
        st[~s.agents.valid] = 0.0
        rel_states.append(st.astype(np.float32))
    sec_items = [s.route.secondary for s in scenarios]
    restarts = [s.restart for s in scenarios]
    blobs = [np.frombuffer(r.state_xml_gz, np.uint8) if r else np.zeros(0, np.uint8) for r in restarts]
    return {
        "scenario_id": np.array([s.scenario_id for s in scenarios]),
        "map_id": np.array([s.map.map_id for s in scenarios]),
        "split": np.array(splits),
        "types": np.array([",".join(s.types) for s in scenarios]),
        "ego_index": np.array([s.ego_index for s in scenarios], np.int32),
        "current_index": np.array([s.current_index for s in scenarios], np.int32),
        "origin": origins,
        "agent_offsets": _offsets([s.agents.num_agents for s in scenarios]),
        "agent_ids": _concat([s.agents.ids for s in scenarios], (0,), "<U64"),
        "agent_types": _concat([s.agents.types for s in scenarios], (0,), np.int8),
        "agent_length": _concat([s.agents.length for s in scenarios], (0,), np.float32),
        "agent_width": _concat([s.agents.width for s in scenarios], (0,), np.float32),
        "agent_states": _concat(rel_states, (0, t, 5), np.float32),
        "agent_valid": _concat([s.agents.valid for s in scenarios], (0, t), bool),
        "primary_offsets": _offsets([len(s.route.primary) for s in scenarios]),
        "primary": _concat([s.route.primary for s in scenarios], (0,), np.int32),
        "secondary_scn_offsets": _offsets([len(r) for r in sec_items]),
        "secondary_item_lengths": _concat([r.lengths for r in sec_items], (0,), np.int64),
        "secondary_values": _concat([r.values for r in sec_items], (0,), np.int32),
        "destination": np.stack([s.route.destination for s in scenarios]).astype(np.float64),
        "tl_offsets": _offsets([len(s.traffic_lights.lane_index) for s in scenarios]),
        "tl_lane_index": _concat([s.traffic_lights.lane_index for s in scenarios], (0,), np.int32),
        "tl_states": _concat([s.traffic_lights.states for s in scenarios], (0, t), np.int8),
        "restart_time": np.array([r.sim_time_s if r else np.nan for r in restarts], np.float64),
        "restart_offsets": _offsets([len(b) for b in blobs]),
        "restart_blob": _concat(blobs, (0,), np.uint8),
    }


def scenario_from_arrays(d: dict[str, np.ndarray], i: int, map_data: MapData, source: str) -> Scenario:
    """Unpack scenario ``i`` of a shard's arrays."""
    a0, a1 = d["agent_offsets"][i], d["agent_offsets"][i + 1]
    states = d["agent_states"][a0:a1].astype(np.float64)
    valid = d["agent_valid"][a0:a1]
    states[..., 0:2] += d["origin"][i]
    states[~valid] = 0.0
    agents = AgentTracks(
        ids=d["agent_ids"][a0:a1],
        types=d["agent_types"][a0:a1],
        length=d["agent_length"][a0:a1],
        width=d["agent_width"][a0:a1],
        states=states,
        valid=valid,
    )
    p0, p1 = d["primary_offsets"][i], d["primary_offsets"][i + 1]
    s0, s1 = d["secondary_scn_offsets"][i], d["secondary_scn_offsets"][i + 1]
    item_lengths = d["secondary_item_lengths"]
    value_start = int(item_lengths[:s0].sum())
    lengths = item_lengths[s0:s1]
    sec_off = _offsets(lengths.tolist())
    sec_values = d["secondary_values"][value_start : value_start + int(sec_off[-1])]
    route = Route(
        primary=d["primary"][p0:p1],
        secondary=Ragged(sec_values, sec_off),
        destination=d["destination"][i],
    )
    t0, t1 = d["tl_offsets"][i], d["tl_offsets"][i + 1]
    lights = TrafficLights(lane_index=d["tl_lane_index"][t0:t1], states=d["tl_states"][t0:t1])
    r0, r1 = d["restart_offsets"][i], d["restart_offsets"][i + 1]
    restart = None
    if r1 > r0:
        restart = SimRestart(float(d["restart_time"][i]), d["restart_blob"][r0:r1].tobytes())
    types = tuple(t for t in str(d["types"][i]).split(",") if t)
    return Scenario(
        scenario_id=str(d["scenario_id"][i]),
        source=source,
        map=map_data,
        agents=agents,
        ego_index=int(d["ego_index"][i]),
        current_index=int(d["current_index"][i]),
        route=route,
        traffic_lights=lights,
        types=types,
        restart=restart,
    )


# ---------------------------------------------------------------------------------------------
# writer


@dataclass
class ShardRecord:
    file: str
    scenarios: int
    unit: str  # the unit of work that produced it (e.g. a SUMO run); resumption skips done units


@dataclass
class _Summary:
    """What a shard holds, for the counts: splits, types, the maps its scenarios use and the
    maps stored inside it (id -> member prefix)."""

    splits: Counter[str]
    types: Counter[str]
    uses: set[str]
    inline: dict[str, str] = field(default_factory=dict)


def _summary(d: dict[str, np.ndarray], inline: dict[str, str]) -> _Summary:
    types = Counter(t for row in d["types"].tolist() for t in row.split(",") if t)
    return _Summary(Counter(d["split"].tolist()), types, set(d["map_id"].tolist()), inline)


def inspect_shard(path: Path, scenarios: int, where: str = "its record") -> _Summary:
    """Check a shard file as resuming needs (every member there with its dtype and shape, intact
    data, ``scenarios`` scenarios, consistent offsets, its inline maps complete) without decoding
    its agents; returns what it holds. Raises :class:`InputError` naming the member."""
    layout = verified_headers(path)
    check_shard_layout(path, layout, scenarios, where)
    d = read_npz(path, SHARD_COLUMNS)
    check_offsets(path, d, {name: shape[0] for name, (shape, _) in layout.items() if shape})
    inline = {}
    for name in layout:
        prefix = name.removesuffix("map_id")
        if name.endswith(".map_id") and INLINE_PREFIX.fullmatch(prefix):
            map_id = read_npz(path, [name])[name]
            sub = {k[len(prefix) :]: np.zeros(0, dt) for k, (_, dt) in layout.items() if k.startswith(prefix)}
            check_map_arrays(path, {**sub, "map_id": map_id}, prefix)  # members there, dtypes
            inline[str(map_id)] = prefix
    return _summary(d, inline)


def _is_count(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


def _record(rec: Any) -> ShardRecord | None:
    """A shard record of an old manifest, if it is one (a file with scenarios or an empty unit)."""
    if not isinstance(rec, dict) or not isinstance(rec.get("file"), str):
        return None
    if not isinstance(rec.get("unit"), str) or not _is_count(rec.get("scenarios")):
        return None
    if not rec["file"] and rec["scenarios"]:
        return None
    return ShardRecord(rec["file"], rec["scenarios"], rec["unit"])


def _remove(path: Path) -> None:
    """Remove a file or a link (never what a link points to, never a folder)."""
    if path.is_symlink() or path.is_file():
        path.unlink(missing_ok=True)


def _map_problem(out: Path, map_id: str, rel: str) -> str | None:
    """Why the map file ``rel`` of ``map_id`` cannot be kept on resume (None when it can)."""
    why = archive_path(rel, "maps")
    if why:
        return f"{rel} {why}"
    path = out / rel
    try:
        layout = verified_headers(path)
        stored = read_npz(path, ["map_id"]).get("map_id", np.zeros(0, np.str_))
        check_map_arrays(
            path, {**{k: np.zeros(0, dt) for k, (_, dt) in layout.items()}, "map_id": stored}, ""
        )
    except InputError as e:
        return str(e)
    return None if str(stored) == map_id else f"{path}: map_id {str(stored)!r}, expected {map_id!r}"


class DatasetWriter:
    """Writes a dataset folder; resumable.

    Call :meth:`add_map` for each map, :meth:`write_shard` for each batch of scenarios (tagged
    with the unit of work that produced it), then :meth:`finish`. If ``out`` holds an incomplete
    dataset written with the same ``settings``, the writer resumes it after checking what is on
    disk: a shard that is missing, unreadable, damaged or holds another number of scenarios than
    recorded is dropped (listed in :attr:`dropped` with the reason; its file is removed), and so is
    a shard whose scenarios use a map that no kept file holds; a map file that does not read back
    is forgotten (so :meth:`add_map` writes it again). :attr:`done_units` then lists the units of
    the shards kept, and the counts (scenarios, types, splits) and maps are rebuilt from them.
    Temporary files of a killed writer and shard files the manifest does not list are removed;
    new shards take numbers never used before in the folder. :meth:`drop_units` forgets more units
    (e.g. a batch whose other shards were dropped). A complete dataset or other settings are
    refused unless ``overwrite``.
    """

    def __init__(self, out: Path, source: str, settings: dict[str, Any], overwrite: bool = False):
        self.out = Path(out)
        self.source = source
        self.settings = json.loads(json.dumps(settings))  # normalised: what JSON will give back
        self.shards: list[ShardRecord] = []
        self.maps: dict[str, str] = {}
        self.counts: Counter[str] = Counter()
        self.split_counts: Counter[str] = Counter()
        self.dropped: list[tuple[str, str]] = []  # (shard file or map id, why) dropped on resume
        self._summaries: dict[str, _Summary] = {}  # shard file -> what it holds
        self._num_scenarios = 0
        self._next_shard = 0
        self._prepare(overwrite)

    def _prepare(self, overwrite: bool) -> None:
        out = self.out
        if out.exists() and not out.is_dir():
            raise InputError(f"--out {out}: exists and is not a folder")
        manifest = out / MANIFEST
        if manifest.exists() and not overwrite:
            try:
                old = load_json_object(manifest)
            except InputError as e:
                raise InputError(f"{e}; use --overwrite to start again") from None
            complete = old.get("complete")
            if complete is True:
                raise InputError(f"--out {out}: holds a complete dataset; use --overwrite to replace it")
            if complete is not False:
                raise InputError(f"{manifest}: complete: {complete!r}, expected false; use --overwrite")
            if old.get("settings") != self.settings or old.get("source") != self.source:
                raise InputError(
                    f"--out {out}: holds an unfinished dataset made with other settings; "
                    "use the same arguments to resume or --overwrite to start again"
                )
            self._resume(old)
            return
        if out.exists() and overwrite:
            if manifest.exists() or not any(out.iterdir()):
                shutil.rmtree(out)
            else:
                raise InputError(
                    f"--out {out}: is a non-empty folder that is not a dataset; refusing to delete it"
                )
        elif out.exists() and any(out.iterdir()):
            raise InputError(f"--out {out}: is a non-empty folder that is not a dataset")
        try:
            (out / "shards").mkdir(parents=True, exist_ok=True)
            (out / "maps").mkdir(exist_ok=True)
            probe = out / ".write_probe"
            probe.write_bytes(b"")
            probe.unlink()
        except OSError as e:
            raise InputError(f"--out {out}: not writable ({e.strerror or e})") from None
        self._write_manifest(complete=False)

    def _resume(self, old: dict[str, Any]) -> None:
        """Keep what the old manifest lists and the disk holds intact; forget the rest."""
        used = [old["next_shard"] if _is_count(old.get("next_shard")) else 0]
        records = old.get("shards") if isinstance(old.get("shards"), list) else []
        for rec in records:
            r = _record(rec)
            if r is None:
                self.dropped.append((repr(rec)[:80], "not a shard record"))
                continue
            number = SHARD_NAME.fullmatch(Path(r.file).name)
            used.append(int(number[1]) + 1 if number else 0)
            if not r.file:  # a unit that wrote no scenarios
                self.shards.append(r)
                continue
            try:
                self._summaries[r.file] = self._kept(r)
            except InputError as e:
                self.dropped.append((r.file, str(e)))
                continue
            self.shards.append(r)
        maps = old.get("maps") if isinstance(old.get("maps"), dict) else {}
        for map_id, rel in maps.items():
            if isinstance(rel, str) and "#" not in rel:
                why = _map_problem(self.out, str(map_id), rel)
                if why is None:
                    self.maps[str(map_id)] = rel
                else:
                    self.dropped.append((str(map_id), why))
                    if archive_path(rel, "maps") is None:
                        _remove(self.out / rel)
        shards = self.out / "shards"
        for f in shards.iterdir() if shards.is_dir() else []:
            number = SHARD_NAME.fullmatch(f.name)
            used.append(int(number[1]) + 1 if number else 0)
        self._next_shard = max(used)
        self._forget(set())

    def _kept(self, r: ShardRecord) -> _Summary:
        """What the shard of record ``r`` holds, if it can be kept (else InputError)."""
        why = archive_path(r.file, "shards")
        if why:
            raise InputError(f"{r.file} {why}")
        if r.file in self._summaries:
            raise InputError(f"{r.file} is listed twice")
        path = self.out / r.file
        if path.is_symlink() and not path.resolve().is_relative_to(self.out.resolve()):
            raise InputError(f"{path}: a link out of the dataset folder")
        return inspect_shard(path, r.scenarios)

    def _forget(self, units: set[str]) -> None:
        """Drop the shards of ``units`` and every shard that uses a map no kept file holds, remove
        the files the manifest does not list, rebuild the counts and write the manifest."""
        self.shards = [r for r in self.shards if r.unit not in units]
        while True:
            held = {m for m, ref in self.maps.items() if "#" not in ref}
            held |= {m for r in self.shards if r.file for m in self._summaries[r.file].inline}
            lost = [r for r in self.shards if r.file and not self._summaries[r.file].uses <= held]
            if not lost:
                break
            for r in lost:
                gone = sorted(self._summaries[r.file].uses - held)
                self.dropped.append((r.file, f"its scenarios use map(s) {gone[:3]} whose file was lost"))
            self.shards = [r for r in self.shards if r not in lost]
        kept = {r.file for r in self.shards if r.file}
        self._summaries = {f: s for f, s in self._summaries.items() if f in kept}
        shards = self.out / "shards"
        for folder in (self.out, shards, self.out / "maps"):
            for f in folder.iterdir() if folder.is_dir() else []:
                stale = (f.name.startswith(".") and f.name.endswith(".tmp")) or f.name.endswith(".part")
                listed = f"shards/{f.name}" in kept
                unlisted = folder == shards and SHARD_NAME.fullmatch(f.name) and not listed
                if stale or unlisted:
                    _remove(f)
        self._rebuild()
        self._write_manifest(complete=False)

    def _rebuild(self) -> None:
        """Counts and inline maps from the summaries of the shards kept."""
        self.counts, self.split_counts = Counter(), Counter()
        self.maps = {m: ref for m, ref in self.maps.items() if "#" not in ref}
        self._num_scenarios = 0
        for r in self.shards:
            if r.file:
                s = self._summaries[r.file]
                self.counts.update(s.types)
                self.split_counts.update(s.splits)
                self._num_scenarios += r.scenarios
                for map_id, prefix in s.inline.items():
                    self.maps.setdefault(map_id, f"{r.file}#{prefix}")

    def drop_units(self, units: Iterable[str]) -> None:
        """Forget the shards of ``units`` (their files are removed), so that they are written
        again; shards that use a map stored in one of them go too. Counts and maps are rebuilt."""
        units = set(units)
        if any(r.unit in units for r in self.shards):
            self._forget(units)

    @property
    def done_units(self) -> set[str]:
        return {r.unit for r in self.shards}

    @property
    def num_scenarios(self) -> int:
        return self._num_scenarios

    def scenario_ids(self) -> set[str]:
        """Ids of the scenarios in the shards kept and written so far (read back from them)."""
        out: set[str] = set()
        for r in self.shards:
            if r.file:
                out.update(read_npz(self.out / r.file, ["scenario_id"])["scenario_id"].tolist())
        return out

    def _new_shard_name(self) -> str:
        rel = f"shards/shard_{self._next_shard:05d}.npz"
        self._next_shard += 1
        return rel

    def add_map(self, map_data: MapData, extra_files: dict[str, bytes] | None = None) -> None:
        """Store a map once (and files beside it, e.g. ``{".net.xml.gz": data}``)."""
        if map_data.map_id in self.maps:
            return
        for suffix, data in (extra_files or {}).items():
            atomic_write(self.out / "maps" / f"{map_data.map_id}{suffix}", lambda f, d=data: f.write(d))
        rel = f"maps/{map_data.map_id}.npz"
        _save_npz(self.out / rel, map_to_arrays(map_data))
        self.maps[map_data.map_id] = rel
        self._write_manifest(complete=False)

    def write_shard(self, scenarios: list[Scenario], splits: list[str], unit: str) -> None:
        """Write one shard atomically, then record it (and its unit) in the manifest.

        Maps not stored with :meth:`add_map` are stored inside the shard (real logs bring one map
        each: a million logs must not become a million map files)."""
        if unit in self.done_units:
            raise ValueError(f"unit {unit!r} was already written")
        if scenarios:
            rel = self._new_shard_name()
            arrays = scenarios_to_arrays(scenarios, splits)
            inline: dict[str, str] = {}
            for s in scenarios:
                mid = s.map.map_id
                if mid in self.maps or mid in inline:
                    continue
                prefix = f"map{len(inline)}."
                inline[mid] = prefix
                arrays.update({prefix + k: v for k, v in map_to_arrays(s.map).items()})
            _save_npz(self.out / rel, arrays)
            self.maps.update({mid: f"{rel}#{prefix}" for mid, prefix in inline.items()})
            self._summaries[rel] = _summary(arrays, inline)
        else:
            rel = ""
        self.shards.append(ShardRecord(rel, len(scenarios), unit))
        self._num_scenarios += len(scenarios)
        for s in scenarios:
            self.counts.update(s.types)
        self.split_counts.update(splits)
        self._write_manifest(complete=False)

    def add_shard_file(
        self, src: Path, scenarios: int, unit: str, inline_maps: dict[str, str], types: dict[str, int]
    ) -> None:
        """Take over a finished shard file of another dataset (hard link, else copy) as the next
        shard; ``inline_maps`` maps ids of maps stored inside it to their prefix (``map0.``)."""
        if unit in self.done_units:
            raise ValueError(f"unit {unit!r} was already written")
        rel = self._new_shard_name()
        dst = self.out / rel
        _link_or_copy(src, dst)
        d = read_npz(dst, ["split", "map_id"])
        if "split" not in d or "map_id" not in d or len(d["split"]) != scenarios:
            dst.unlink()
            raise InputError(f"{src}: {len(d.get('split', []))} scenarios, its manifest says {scenarios}")
        self.maps.update({mid: f"{rel}#{prefix}" for mid, prefix in inline_maps.items()})
        self._summaries[rel] = _Summary(
            Counter(d["split"].tolist()), Counter(types), set(d["map_id"].tolist()), dict(inline_maps)
        )
        self.shards.append(ShardRecord(rel, scenarios, unit))
        self._num_scenarios += scenarios
        self.counts.update(types)
        self.split_counts.update(d["split"].tolist())
        self._write_manifest(complete=False)

    def add_map_file(self, map_id: str, files: list[Path]) -> None:
        """Take over the stored files of map ``map_id`` (``<map_id>.npz`` and its companions)."""
        for f in files:
            dst = self.out / "maps" / f.name
            if not dst.exists():
                _link_or_copy(f, dst)
        self.maps[map_id] = f"maps/{map_id}.npz"

    def finish(self, extra: dict[str, Any] | None = None) -> dict[str, Any]:
        return self._write_manifest(complete=True, extra=extra)

    def _write_manifest(self, complete: bool, extra: dict[str, Any] | None = None) -> dict[str, Any]:
        manifest = {
            "format_version": FORMAT_VERSION,
            "source": self.source,
            "complete": complete,
            "scenarios": self._num_scenarios,
            "types": dict(sorted(self.counts.items())),
            "splits": dict(sorted(self.split_counts.items())),
            "settings": self.settings,
            "maps": self.maps,
            "shards": [r.__dict__ for r in self.shards],
            "next_shard": self._next_shard,
            **(extra or {}),
        }
        text = json.dumps(manifest, indent=1).encode()
        atomic_write(self.out / MANIFEST, lambda f: f.write(text))
        return manifest


# ---------------------------------------------------------------------------------------------
# reader


def _check_scenario(path: Path, s: Scenario) -> None:
    """What a shard's arrays alone cannot show: route and traffic-light lanes within the map
    (the agents were checked with the whole shard, :func:`~int2planner.store.checks.check_shard`)."""
    try:
        lanes = s.map.num_lanes
        for name, arr in (("route.primary", s.route.primary), ("route.secondary", s.route.secondary.values)):
            if arr.size and (arr.min() < 0 or arr.max() >= lanes):
                bad = int(arr.max() if arr.max() >= lanes else arr.min())
                raise ValueError(f"{name}: lane index {bad}, the map has {lanes} lanes")
        s.traffic_lights.validate(lanes, s.agents.num_steps)
    except ValueError as e:
        raise InputError(f"{path}: scenario {s.scenario_id}: {e}") from None


class Dataset:
    """Read access to a dataset folder: streaming over shards, lookup by id, maps cached.

    Every file is checked as it is read (see :mod:`int2planner.store.checks`): a damaged,
    inconsistent or foreign dataset raises :class:`InputError` naming the file and the field."""

    def __init__(self, root: Path | str, allow_incomplete: bool = False):
        self.root = Path(root)
        self.manifest: dict[str, Any] = read_manifest(self.root, allow_incomplete)
        self.source: str = self.manifest["source"]
        self._records = [(k, r) for k, r in enumerate(self.manifest["shards"]) if r["file"]]
        self._maps: dict[str, MapData] = {}
        self._index: dict[str, tuple[int, int]] | None = None

    def __len__(self) -> int:
        return int(self.manifest["scenarios"])

    @property
    def shard_files(self) -> list[Path]:
        return [self.root / r["file"] for _, r in self._records]

    def _inside(self, path: Path, field: str) -> Path:
        """``path`` once it is known to exist inside the dataset folder (links out are refused)."""
        try:
            real, root = path.resolve(strict=True), self.root.resolve(strict=True)
        except FileNotFoundError:
            raise InputError(f"{path}: missing ({MANIFEST} {field} lists it)") from None
        except (OSError, RuntimeError) as e:
            raise InputError(f"{path}: cannot be opened ({one_line(f'{type(e).__name__}: {e}')})") from None
        if not real.is_relative_to(root):
            raise InputError(f"{path}: a link to {real}, outside the dataset folder ({MANIFEST} {field})")
        return path

    def shard_record(self, k: int) -> dict[str, Any]:
        """The manifest record (file, scenarios, unit) of shard ``k`` (of :attr:`shard_files`)."""
        return self._records[k][1]

    def shard_path(self, k: int) -> Path:
        """The file of shard ``k``, once it is known to exist inside the dataset folder."""
        pos, rec = self._records[k]
        return self._inside(self.root / rec["file"], f"shards[{pos}].file")

    def _columns(self, k: int, names: tuple[str, ...]) -> dict[str, np.ndarray]:
        """Some columns of shard ``k`` (``scenario_id`` among them), their shapes checked."""
        pos, rec = self._records[k]
        path = self.shard_path(k)
        d = read_npz(path, names)
        layout = {n: (v.shape, v.dtype) for n, v in d.items()}
        check_shard_layout(path, layout, rec["scenarios"], f"{MANIFEST} shards[{pos}].scenarios", names)
        return d

    def _shard(self, k: int) -> dict[str, np.ndarray]:
        pos, rec = self._records[k]
        path = self.shard_path(k)
        d = read_npz(path)
        check_shard(path, d, rec["scenarios"], f"{MANIFEST} shards[{pos}].scenarios")
        return d

    def map(self, map_id: str) -> MapData:
        """The map ``map_id`` (maps in their own files are cached; maps stored inside a shard
        are cached a few at a time, so that streaming stays flat in memory)."""
        return self._map(map_id, None, "")

    def _map(self, map_id: str, shard: dict[str, np.ndarray] | None, shard_file: str) -> MapData:
        if map_id in self._maps:
            self._maps[map_id] = self._maps.pop(map_id)  # most recently used last
            return self._maps[map_id]
        rel = self.manifest["maps"].get(map_id)
        if rel is None:
            where = self.root / shard_file if shard_file else self.root / MANIFEST
            raise InputError(f"{where}: map_id: {map_id!r} is not in {MANIFEST} maps")
        file, _, prefix = rel.partition("#")
        path = self._inside(self.root / file, f"maps[{map_id!r}]")
        if prefix:
            d = shard if shard is not None and file == shard_file else read_npz(path)
            d = {k[len(prefix) :]: v for k, v in d.items() if k.startswith(prefix)}
        else:
            d = read_npz(path)
        check_map_arrays(path, d, prefix)
        try:
            m = map_from_arrays(d)
            m.validate()
        except ValueError as e:
            raise InputError(f"{path}: map {map_id!r}{f' ({prefix}*)' if prefix else ''}: {e}") from None
        if m.map_id != map_id:
            raise InputError(f"{path}: {prefix}map_id: {m.map_id!r}, {MANIFEST} maps lists it as {map_id!r}")
        if prefix:
            while len(self._maps) >= MAP_CACHE_SIZE:
                self._maps.pop(next(iter(self._maps)))
        self._maps[map_id] = m
        return m

    def map_file(self, map_id: str, suffix: str) -> Path:
        return self.root / "maps" / f"{map_id}{suffix}"

    def _scenario(self, k: int, d: dict[str, np.ndarray], i: int) -> Scenario:
        file = self._records[k][1]["file"]
        s = scenario_from_arrays(d, i, self._map(str(d["map_id"][i]), d, file), self.source)
        _check_scenario(self.root / file, s)
        return s

    def iter_shard(self, k: int, split: str | None = None) -> Iterator[Scenario]:
        d = self._shard(k)
        for i in range(len(d["scenario_id"])):
            if split is not None and str(d["split"][i]) != split:
                continue
            yield self._scenario(k, d, i)

    def __iter__(self) -> Iterator[Scenario]:
        return self.iter(split=None)

    def iter(self, split: str | None = None) -> Iterator[Scenario]:
        """Stream all scenarios (of one split), one shard in memory at a time."""
        for k in range(len(self._records)):
            yield from self.iter_shard(k, split)

    def ids(self) -> list[str]:
        return list(self._build_index())

    def scenario_types(self, split: str | None = None) -> dict[str, tuple[str, ...]]:
        """Scenario id -> its types (of one split, all when None), reading only those columns."""
        out: dict[str, tuple[str, ...]] = {}
        for k in range(len(self._records)):
            d = self._columns(k, ("scenario_id", "split", "types"))
            for sid, sp, ty in zip(d["scenario_id"].tolist(), d["split"].tolist(), d["types"].tolist()):
                if split is None or sp == split:
                    out[sid] = tuple(t for t in ty.split(",") if t)
        return out

    def _build_index(self) -> dict[str, tuple[int, int]]:
        if self._index is None:
            index: dict[str, tuple[int, int]] = {}
            for k in range(len(self._records)):
                for i, sid in enumerate(self._columns(k, ("scenario_id",))["scenario_id"].tolist()):
                    index[sid] = (k, i)
            self._index = index
        return self._index

    def get(self, scenario_id: str) -> Scenario:
        index = self._build_index()
        if scenario_id not in index:
            sample = ", ".join(list(index)[:3])
            raise InputError(f"--scenario {scenario_id}: not in {self.root} (ids look like: {sample})")
        k, i = index[scenario_id]
        return self._scenario(k, self._shard(k), i)

    def info(self) -> dict[str, Any]:
        """The ``info --json`` summary."""
        m = self.manifest
        return {
            "format_version": m["format_version"],
            "source": m["source"],
            "scenarios": m["scenarios"],
            "types": m["types"],
            "splits": m["splits"],
            "complete": m["complete"],
            "maps": len(m["maps"]),
            "shards": len(self._records),
            "settings": m["settings"],
        }
