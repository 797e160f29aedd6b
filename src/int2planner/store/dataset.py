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

Agent states are stored as float32 offsets from a per-scenario float64 origin (the ego at t0), so
precision stays at the millimetre level even in UTM-sized coordinates.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import zipfile
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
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

FORMAT_VERSION = 1
MANIFEST = "manifest.json"
MAP_CACHE_SIZE = 16  # maps stored inside shards kept in memory at once


def _atomic_write_bytes(path: Path, write: Any) -> None:
    """Write a file through a temporary sibling and rename it into place."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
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
    _atomic_write_bytes(path, lambda f: _write_npz(f, arrays))


def _load_npz(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
        raise InputError(f"{path}: unreadable dataset file ({e})") from None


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


class DatasetWriter:
    """Writes a dataset folder; resumable.

    Call :meth:`add_map` for each map, :meth:`write_shard` for each batch of scenarios (tagged
    with the unit of work that produced it), then :meth:`finish`. If ``out`` holds an incomplete
    dataset written with the same ``settings``, the writer resumes it: :attr:`done_units` lists
    the units already written. A complete dataset or other settings are refused unless
    ``overwrite``.
    """

    def __init__(self, out: Path, source: str, settings: dict[str, Any], overwrite: bool = False):
        self.out = Path(out)
        self.source = source
        self.settings = json.loads(json.dumps(settings))  # normalised: what JSON will give back
        self.shards: list[ShardRecord] = []
        self.maps: dict[str, str] = {}
        self.counts: Counter[str] = Counter()
        self.split_counts: Counter[str] = Counter()
        self._prepare(overwrite)

    def _prepare(self, overwrite: bool) -> None:
        out = self.out
        if out.exists() and not out.is_dir():
            raise InputError(f"--out {out}: exists and is not a folder")
        manifest = out / MANIFEST
        if manifest.exists() and not overwrite:
            try:
                old = json.loads(manifest.read_text())
            except (OSError, json.JSONDecodeError) as e:
                raise InputError(f"{manifest}: unreadable manifest ({e}); use --overwrite") from None
            if old.get("complete"):
                raise InputError(f"--out {out}: holds a complete dataset; use --overwrite to replace it")
            if old.get("settings") != self.settings or old.get("source") != self.source:
                raise InputError(
                    f"--out {out}: holds an unfinished dataset made with other settings; "
                    "use the same arguments to resume or --overwrite to start again"
                )
            self.shards = [ShardRecord(**r) for r in old.get("shards", [])]
            self.shards = [r for r in self.shards if (out / r.file).exists()]
            self.maps = dict(old.get("maps", {}))
            self.counts = Counter(old.get("types", {}))
            self.split_counts = Counter(old.get("splits", {}))
            self._num_scenarios = sum(r.scenarios for r in self.shards)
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
        self._num_scenarios = 0
        self._write_manifest(complete=False)

    @property
    def done_units(self) -> set[str]:
        return {r.unit for r in self.shards}

    @property
    def num_scenarios(self) -> int:
        return self._num_scenarios

    def add_map(self, map_data: MapData, extra_files: dict[str, bytes] | None = None) -> None:
        """Store a map once (and files beside it, e.g. ``{".net.xml.gz": data}``)."""
        if map_data.map_id in self.maps:
            return
        for suffix, data in (extra_files or {}).items():
            _atomic_write_bytes(
                self.out / "maps" / f"{map_data.map_id}{suffix}", lambda f, d=data: f.write(d)
            )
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
            rel = f"shards/shard_{len(self.shards):05d}.npz"
            arrays = scenarios_to_arrays(scenarios, splits)
            inline: dict[str, str] = {}
            for s in scenarios:
                mid = s.map.map_id
                if mid in self.maps or mid in inline:
                    continue
                prefix = f"map{len(inline)}."
                inline[mid] = f"{rel}#{prefix}"
                arrays.update({prefix + k: v for k, v in map_to_arrays(s.map).items()})
            _save_npz(self.out / rel, arrays)
            self.maps.update(inline)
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
        rel = f"shards/shard_{len(self.shards):05d}.npz"
        dst = self.out / rel
        _link_or_copy(src, dst)
        with np.load(dst, allow_pickle=False) as z:
            splits = [str(x) for x in z["split"]]
        if len(splits) != scenarios:
            raise InputError(f"{src}: {len(splits)} scenarios, its manifest says {scenarios}")
        self.maps.update({mid: f"{rel}#{prefix}" for mid, prefix in inline_maps.items()})
        self.shards.append(ShardRecord(rel, scenarios, unit))
        self._num_scenarios += scenarios
        self.counts.update(types)
        self.split_counts.update(splits)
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
            **(extra or {}),
        }
        text = json.dumps(manifest, indent=1).encode()
        _atomic_write_bytes(self.out / MANIFEST, lambda f: f.write(text))
        return manifest


# ---------------------------------------------------------------------------------------------
# reader


class Dataset:
    """Read access to a dataset folder: streaming over shards, lookup by id, maps cached."""

    def __init__(self, root: Path | str, allow_incomplete: bool = False):
        self.root = Path(root)
        path = self.root / MANIFEST
        if not path.is_file():
            raise InputError(f"{self.root}: not a dataset (no {MANIFEST})")
        try:
            self.manifest: dict[str, Any] = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise InputError(f"{path}: unreadable manifest ({e})") from None
        version = self.manifest.get("format_version")
        if version != FORMAT_VERSION:
            raise InputError(f"{path}: format_version {version}, this int2planner reads {FORMAT_VERSION}")
        if not self.manifest.get("complete") and not allow_incomplete:
            raise InputError(
                f"{self.root}: incomplete dataset (its writer was interrupted); "
                "rerun the same command to resume it"
            )
        self.source: str = self.manifest["source"]
        self._maps: dict[str, MapData] = {}
        self._index: dict[str, tuple[int, int]] | None = None

    def __len__(self) -> int:
        return int(self.manifest["scenarios"])

    @property
    def shard_files(self) -> list[Path]:
        return [self.root / r["file"] for r in self.manifest["shards"] if r["file"]]

    def map(self, map_id: str, shard: dict[str, np.ndarray] | None = None) -> MapData:
        """The map ``map_id`` (maps in their own files are cached; maps stored inside a shard
        are cached a few at a time, so that streaming stays flat in memory)."""
        if map_id in self._maps:
            self._maps[map_id] = self._maps.pop(map_id)  # most recently used last
            return self._maps[map_id]
        rel = self.manifest["maps"].get(map_id)
        if rel is None:
            raise InputError(f"{self.root}: scenario refers to unknown map {map_id!r}")
        if "#" in rel:
            file, prefix = rel.split("#", 1)
            d = shard if shard is not None else _load_npz(self.root / file)
            m = map_from_arrays({k[len(prefix) :]: v for k, v in d.items() if k.startswith(prefix)})
            while len(self._maps) >= MAP_CACHE_SIZE:
                self._maps.pop(next(iter(self._maps)))
        else:
            m = map_from_arrays(_load_npz(self.root / rel))
        self._maps[map_id] = m
        return m

    def map_file(self, map_id: str, suffix: str) -> Path:
        return self.root / "maps" / f"{map_id}{suffix}"

    def _shard(self, k: int) -> dict[str, np.ndarray]:
        return _load_npz(self.shard_files[k])

    def iter_shard(self, k: int, split: str | None = None) -> Iterator[Scenario]:
        d = self._shard(k)
        for i in range(len(d["scenario_id"])):
            if split is not None and str(d["split"][i]) != split:
                continue
            yield scenario_from_arrays(d, i, self.map(str(d["map_id"][i]), d), self.source)

    def __iter__(self) -> Iterator[Scenario]:
        return self.iter(split=None)

    def iter(self, split: str | None = None) -> Iterator[Scenario]:
        """Stream all scenarios (of one split), one shard in memory at a time."""
        for k in range(len(self.shard_files)):
            yield from self.iter_shard(k, split)

    def ids(self) -> list[str]:
        return list(self._build_index())

    def scenario_types(self, split: str | None = None) -> dict[str, tuple[str, ...]]:
        """Scenario id -> its types (of one split, all when None), reading only those columns."""
        out: dict[str, tuple[str, ...]] = {}
        for f in self.shard_files:
            try:
                with np.load(f, allow_pickle=False) as z:
                    ids, splits, types = z["scenario_id"], z["split"], z["types"]
            except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as e:
                raise InputError(f"{f}: unreadable dataset file ({e})") from None
            for sid, sp, ty in zip(ids.tolist(), splits.tolist(), types.tolist(), strict=True):
                if split is None or sp == split:
                    out[sid] = tuple(t for t in ty.split(",") if t)
        return out

    def _build_index(self) -> dict[str, tuple[int, int]]:
        if self._index is None:
            index: dict[str, tuple[int, int]] = {}
            for k, f in enumerate(self.shard_files):
                with np.load(f, allow_pickle=False) as z:
                    for i, sid in enumerate(z["scenario_id"].tolist()):
                        index[sid] = (k, i)
            self._index = index
        return self._index

    def get(self, scenario_id: str) -> Scenario:
        index = self._build_index()
        if scenario_id not in index:
            sample = ", ".join(list(index)[:3])
            raise InputError(f"--scenario {scenario_id}: not in {self.root} (ids look like: {sample})")
        k, i = index[scenario_id]
        d = self._shard(k)
        return scenario_from_arrays(d, i, self.map(str(d["map_id"][i]), d), self.source)

    def info(self) -> dict[str, Any]:
        """The ``info --json`` summary."""
        m = self.manifest
        return {
            "format_version": m["format_version"],
            "source": m["source"],
            "scenarios": m["scenarios"],
            "types": m["types"],
            "splits": m.get("splits", {}),
            "complete": m["complete"],
            "maps": len(m.get("maps", {})),
            "shards": len(self.shard_files),
            "settings": m.get("settings", {}),
        }
