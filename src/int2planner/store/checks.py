"""Checks of what a dataset folder holds: the manifest, the shard and the map archives.

Every check raises :class:`InputError` with one line naming the file and the field (a manifest
key, an archive member) and what is wrong with it; nothing else escapes, whatever the bytes on
disk. Archives are read member by member without pickles: a member holding Python objects is
refused from its header, before its data is read, and a header whose shape does not match the
bytes that follow it is refused before anything is allocated for it.
"""

from __future__ import annotations

import io
import json
import re
import zipfile
import zlib
from collections.abc import Iterable
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np

from int2planner.errors import InputError
from int2planner.scenario.types import AgentType

FORMAT_VERSION = 1
MANIFEST = "manifest.json"
MANIFEST_MAX_BYTES = 256 << 20  # a million scenarios take a few MB; more is not a manifest
DEFLATE_MAX_RATIO = 1100  # deflate cannot expand more than ~1032:1, a larger claim is a lie
_HEAD_BYTES = 16 + 65536  # an .npy header is at most 64 KiB (numpy's own limit is 10 000 bytes)
_CHUNK_BYTES = 1 << 18
_READ_ERRORS = (
    OSError,
    EOFError,
    ValueError,
    zipfile.BadZipFile,
    zipfile.LargeZipFile,
    zlib.error,
    NotImplementedError,
    RuntimeError,
)

# Shard members: (dtype kinds, shape). Shape letters are sizes fixed by the first member that has
# them: n scenarios, A agents, T steps, R primary lanes, Q secondary routes, V their lanes, M lights
# and B bytes of restart states; "n+1" is an offsets array.
SHARD_SPEC: dict[str, tuple[str, tuple[str | int, ...]]] = {
    "scenario_id": ("U", ("n",)),
    "map_id": ("U", ("n",)),
    "split": ("U", ("n",)),
    "types": ("U", ("n",)),
    "ego_index": ("iu", ("n",)),
    "current_index": ("iu", ("n",)),
    "origin": ("f", ("n", 2)),
    "agent_offsets": ("iu", ("n+1",)),
    "agent_ids": ("U", ("A",)),
    "agent_types": ("iu", ("A",)),
    "agent_length": ("f", ("A",)),
    "agent_width": ("f", ("A",)),
    "agent_states": ("f", ("A", "T", 5)),
    "agent_valid": ("b", ("A", "T")),
    "primary_offsets": ("iu", ("n+1",)),
    "primary": ("iu", ("R",)),
    "secondary_scn_offsets": ("iu", ("n+1",)),
    "secondary_item_lengths": ("iu", ("Q",)),
    "secondary_values": ("iu", ("V",)),
    "destination": ("f", ("n", 2)),
    "tl_offsets": ("iu", ("n+1",)),
    "tl_lane_index": ("iu", ("M",)),
    "tl_states": ("iu", ("M", "T")),
    "restart_time": ("f", ("n",)),
    "restart_offsets": ("iu", ("n+1",)),
    "restart_blob": ("u", ("B",)),
}
# offsets member -> the member it cuts into scenarios
SHARD_OFFSETS = {
    "agent_offsets": "agent_ids",
    "primary_offsets": "primary",
    "secondary_scn_offsets": "secondary_item_lengths",
    "tl_offsets": "tl_lane_index",
    "restart_offsets": "restart_blob",
}
# the columns that tell what a shard holds without its agents (resumption, indexes, counts)
SHARD_COLUMNS = ("scenario_id", "map_id", "split", "types", *SHARD_OFFSETS)
MAP_SPEC: dict[str, str] = {  # member -> dtype kinds (shapes: MapData.validate)
    "map_id": "U",
    "lane_ids": "U",
    "kind": "iu",
    "speed_limit": "f",
    "left_neighbor": "iu",
    "right_neighbor": "iu",
    "area_ids": "U",
    "area_kind": "iu",
    "left_boundary": "f",
    "right_boundary": "f",
    "centerline.values": "f",
    "centerline.offsets": "iu",
    "successors.values": "iu",
    "successors.offsets": "iu",
    "predecessors.values": "iu",
    "predecessors.offsets": "iu",
    "area_polygons.values": "f",
    "area_polygons.offsets": "iu",
}
_KIND_NAMES = {"U": "text", "iu": "integers", "u": "unsigned integers", "f": "floats", "b": "booleans"}
INLINE_PREFIX = re.compile(r"map\d+\.")


def one_line(text: str) -> str:
    """``text`` on one line (for messages that quote a library's error)."""
    return re.sub(r"\s*[\r\n]+\s*", " ", text).strip()


def _why(e: BaseException) -> str:
    """``module.Error: message`` on one line (``zlib.error`` alone would say just ``error``)."""
    kind = type(e)
    name = kind.__name__ if kind.__module__ == "builtins" else f"{kind.__module__}.{kind.__name__}"
    return one_line(f"{name}: {e}")


# ---------------------------------------------------------------------------------------------
# the manifest


def _kind(v: Any) -> str:
    """What a JSON value is, in JSON's words."""
    if isinstance(v, bool):
        return "true/false"
    if v is None:
        return "null"
    names = {str: "a string", int: "an integer", float: "a number", list: "an array", dict: "an object"}
    return names.get(type(v), type(v).__name__)


def load_json_object(path: Path) -> dict[str, Any]:
    """The JSON object in ``path`` (at most :data:`MANIFEST_MAX_BYTES`, UTF-8)."""
    try:
        if not path.is_file():
            raise InputError(f"{path}: not a file")
        size = path.stat().st_size
        if size > MANIFEST_MAX_BYTES:
            raise InputError(f"{path}: {size} bytes, more than a manifest can be ({MANIFEST_MAX_BYTES})")
        raw = path.read_bytes()
    except OSError as e:
        raise InputError(f"{path}: cannot be read ({e.strerror or e})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise InputError(f"{path}: not UTF-8 text (byte 0x{raw[e.start]:02x} at offset {e.start})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(f"{path}: unreadable manifest (not JSON: {one_line(str(e))})") from None
    except RecursionError:
        raise InputError(f"{path}: unreadable manifest (JSON nested too deeply)") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: unreadable manifest ({_kind(data)}, expected an object)")
    return data


def read_manifest(root: Path, allow_incomplete: bool = False) -> dict[str, Any]:
    """The checked manifest of the dataset folder ``root`` (see :func:`check_manifest`)."""
    if not root.exists():
        raise InputError(f"{root}: does not exist (expected a dataset folder)")
    if not root.is_dir():
        raise InputError(f"{root}: is a file, not a dataset folder")
    path = root / MANIFEST
    if not path.exists():
        raise InputError(f"{root}: not a dataset (no {MANIFEST} in the folder)")
    manifest = load_json_object(path)
    check_manifest(path, manifest, allow_incomplete)
    return manifest


def _field(
    path: Path, obj: dict[str, Any], key: str, types: tuple[type, ...], what: str, at: str = ""
) -> Any:
    """``obj[key]`` if it is one of ``types`` (``at`` names the object: ``shards[3].``)."""
    if key not in obj:
        raise InputError(f"{path}: {at.rstrip('.') + ': ' if at else ''}no '{key}' field")
    v = obj[key]
    if not isinstance(v, types) or (isinstance(v, bool) and bool not in types):
        raise InputError(f"{path}: {at}{key}: {_kind(v)} ({_short(v)}), expected {what}")
    return v


def _short(v: Any) -> str:
    """A value as JSON, cut to 40 characters (a large array or object by its size alone)."""
    if isinstance(v, list | dict) and len(v) > 8:
        return f"{len(v)} entries"
    text = json.dumps(v) if not isinstance(v, float) else repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


def _count(path: Path, field: str, v: Any) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        raise InputError(f"{path}: {field}: {_short(v)}, expected a count (an integer >= 0)")
    return v


def _counts(path: Path, m: dict[str, Any], key: str) -> dict[str, int]:
    d = _field(path, m, key, (dict,), "an object of counts")
    for k, v in d.items():
        _count(path, f"{key}[{k!r}]", v)
    return d


def archive_path(rel: str, folder: str) -> str | None:
    """Why ``rel`` is not ``<folder>/<name>.npz`` inside a dataset folder (None when it is)."""
    if "\x00" in rel or "\\" in rel:
        return "holds a NUL or a backslash"
    p = PurePosixPath(rel)
    if p.is_absolute():
        return "is an absolute path"
    if ".." in p.parts:
        return "leaves the dataset folder (..)"
    if len(p.parts) != 2 or p.parts[0] != folder or p.suffix != ".npz" or p.name.startswith("."):
        return f"expected {folder}/<name>.npz"
    return None


def check_manifest(path: Path, m: dict[str, Any], allow_incomplete: bool = False) -> None:
    """Raise :class:`InputError` naming the field unless ``m`` is a manifest this code reads:
    every field there with its type, shard and map files inside the folder, counts that add up,
    and ``complete`` true unless ``allow_incomplete`` (checked first after the version: an
    unfinished dataset is refused as that, whatever its writer left)."""
    if "format_version" not in m:
        raise InputError(f"{path}: no 'format_version' field")
    version = m["format_version"]
    if isinstance(version, bool) or not isinstance(version, int):
        raise InputError(
            f"{path}: format_version: {_kind(version)} ({_short(version)}), "
            f"expected the integer {FORMAT_VERSION}"
        )
    if version > FORMAT_VERSION:
        raise InputError(
            f"{path}: format_version {version}: written by a newer int2planner "
            f"(this one reads format_version {FORMAT_VERSION}); upgrade int2planner to read it"
        )
    if version != FORMAT_VERSION:
        raise InputError(
            f"{path}: format_version {version}: unknown (this int2planner reads {FORMAT_VERSION})"
        )
    if not _field(path, m, "complete", (bool,), "true or false") and not allow_incomplete:
        raise InputError(
            f"{path}: complete is false: an incomplete dataset (its writer was interrupted); "
            "rerun the same command to resume it"
        )
    _field(path, m, "source", (str,), "a string")
    scenarios = _count(path, "scenarios", _field(path, m, "scenarios", (int,), "an integer"))
    _counts(path, m, "types")
    splits = _counts(path, m, "splits")
    _field(path, m, "settings", (dict,), "an object")
    if "next_shard" in m:
        _count(path, "next_shard", m["next_shard"])
    shards = _field(path, m, "shards", (list,), "an array of shard records")
    files: set[str] = set()
    total = 0
    for k, rec in enumerate(shards):
        if not isinstance(rec, dict):
            raise InputError(f"{path}: shards[{k}]: {_kind(rec)}, expected an object")
        f = _field(path, rec, "file", (str,), "a string", f"shards[{k}].")
        n = _count(
            path, f"shards[{k}].scenarios", _field(path, rec, "scenarios", (int,), "a count", f"shards[{k}].")
        )
        _field(path, rec, "unit", (str,), "a string", f"shards[{k}].")
        if f == "":
            if n:
                raise InputError(f"{path}: shards[{k}]: {n} scenarios but no file")
            continue
        why = archive_path(f, "shards")
        if why:
            raise InputError(f"{path}: shards[{k}].file: {_short(f)} {why}")
        if f in files:
            raise InputError(f"{path}: shards[{k}].file: {f} is listed twice")
        files.add(f)
        total += n
    if total != scenarios:
        raise InputError(f"{path}: scenarios: {scenarios}, but the shards hold {total}")
    if sum(splits.values()) != scenarios:
        raise InputError(
            f"{path}: splits: {_short(splits)} add up to {sum(splits.values())}, scenarios is {scenarios}"
        )
    maps = _field(path, m, "maps", (dict,), "an object")
    for map_id, ref in maps.items():
        if not isinstance(ref, str):
            raise InputError(f"{path}: maps[{map_id!r}]: {_kind(ref)}, expected a string")
        file, sep, prefix = ref.partition("#")
        why = archive_path(file, "shards" if sep else "maps")
        if why:
            raise InputError(f"{path}: maps[{map_id!r}]: {_short(ref)} {why}")
        if sep and (file not in files or not INLINE_PREFIX.fullmatch(prefix)):
            raise InputError(f"{path}: maps[{map_id!r}]: {_short(ref)} is not a map inside a listed shard")


# ---------------------------------------------------------------------------------------------
# archives


def open_npz(path: Path) -> tuple[zipfile.ZipFile, dict[str, zipfile.ZipInfo]]:
    """The open zip archive ``path`` and its ``.npy`` members by array name."""
    try:
        z = zipfile.ZipFile(path)
    except FileNotFoundError:
        raise InputError(f"{path}: missing") from None
    except IsADirectoryError:
        raise InputError(f"{path}: unreadable (a folder, expected an .npz file)") from None
    except OSError as e:
        raise InputError(f"{path}: cannot be read ({e.strerror or e})") from None
    except _READ_ERRORS as e:
        raise InputError(f"{path}: unreadable (not an .npz archive, {_size(path)}: {_why(e)})") from None
    members = {i.filename[:-4]: i for i in z.infolist() if i.filename.endswith(".npy")}
    return z, members


def _size(path: Path) -> str:
    try:
        return f"{path.stat().st_size} bytes"
    except OSError:
        return "size unknown"


def _header(path: Path, name: str, head: bytes) -> tuple[tuple[int, ...], np.dtype, bool, int]:
    """(shape, dtype, fortran order, data offset) from the first bytes of a ``.npy`` member."""
    f = io.BytesIO(head)
    try:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
        elif version == (2, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
        else:
            raise ValueError(f"unsupported .npy version {version}")
    except (*_READ_ERRORS, SyntaxError, TypeError, RecursionError, MemoryError) as e:
        raise InputError(f"{path}: member {name}: unreadable .npy header ({_why(e)})") from None
    if dtype.hasobject:
        raise InputError(f"{path}: member {name}: holds Python objects (a pickle); refused")
    if dtype.kind not in "biufcUS":
        raise InputError(f"{path}: member {name}: dtype {dtype} is not supported")
    return tuple(int(s) for s in shape), dtype, bool(fortran), f.tell()


def _claimed(path: Path, info: zipfile.ZipInfo, name: str) -> None:
    """Refuse a member claiming more than deflate can give, before anything is allocated."""
    if info.file_size > info.compress_size * DEFLATE_MAX_RATIO + 4096:
        raise InputError(
            f"{path}: member {name}: claims {info.file_size} bytes from {info.compress_size} compressed"
        )


def _raw(path: Path, z: zipfile.ZipFile, info: zipfile.ZipInfo, name: str) -> bytes:
    """Decompress member ``info`` to its end (which checks its CRC) keeping only its first bytes
    (its header)."""
    _claimed(path, info, name)
    try:
        with z.open(info) as f:
            head = f.read(_HEAD_BYTES)
            got = len(head)
            while chunk := f.read(_CHUNK_BYTES):
                got += len(chunk)
    except _READ_ERRORS as e:
        raise InputError(f"{path}: member {name}: unreadable ({_why(e)})") from None
    if got != info.file_size:
        raise InputError(f"{path}: member {name}: {got} bytes, its zip entry says {info.file_size}")
    return head


def verified_headers(path: Path) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """Shape and dtype of every member of ``path`` from its header, each checked against the
    member's size, every member's data read through once (CRC) without keeping it."""
    z, members = open_npz(path)
    with z:
        out = {}
        for name, info in members.items():
            shape, dtype, _, offset = _header(path, name, _raw(path, z, info, name))
            _check_size(path, name, shape, dtype, info.file_size - offset)
            out[name] = (shape, dtype)
    return out


def _check_size(path: Path, name: str, shape: tuple[int, ...], dtype: np.dtype, have: int) -> None:
    need = int(np.prod(shape, dtype=object)) * dtype.itemsize
    if need != have:
        raise InputError(
            f"{path}: member {name}: header says shape {shape} of {dtype} ({need} bytes), "
            f"the member holds {have}"
        )


def read_npz(path: Path, names: Iterable[str] | None = None) -> dict[str, np.ndarray]:
    """The arrays of ``path`` (only ``names`` when given; a missing one is skipped)."""
    z, members = open_npz(path)
    with z:
        out = {}
        for name in members if names is None else [n for n in names if n in members]:
            out[name] = _read_member(path, z, members[name], name)
    return out


def _read_member(path: Path, z: zipfile.ZipFile, info: zipfile.ZipInfo, name: str) -> np.ndarray:
    """One member as an array, read in chunks into an array allocated from its checked header
    (never unpickled: object dtypes are refused from the header)."""
    _claimed(path, info, name)
    try:
        with z.open(info) as f:  # chunked: one huge read is much slower
            head = f.read(_HEAD_BYTES)
            shape, dtype, fortran, offset = _header(path, name, head)
            _check_size(path, name, shape, dtype, info.file_size - offset)
            flat = np.empty(int(np.prod(shape)), dtype)
            raw = flat.view(np.uint8)
            got = len(head) - offset
            raw[:got] = np.frombuffer(head, np.uint8, offset=offset)
            while chunk := f.read(_CHUNK_BYTES):
                if got + len(chunk) > len(raw):
                    break
                raw[got : got + len(chunk)] = np.frombuffer(chunk, np.uint8)
                got += len(chunk)
    except _READ_ERRORS as e:
        raise InputError(f"{path}: member {name}: unreadable ({_why(e)})") from None
    if got != len(raw):
        raise InputError(f"{path}: member {name}: {got + offset} bytes, its zip entry says {info.file_size}")
    return flat.reshape(shape, order="F" if fortran else "C")


# ---------------------------------------------------------------------------------------------
# shards and maps


def check_shard_layout(
    path: Path,
    layout: dict[str, tuple[tuple[int, ...], np.dtype]],
    expected: int | None,
    where: str,
    names: Iterable[str] | None = None,
) -> dict[str, int]:
    """Check every member of :data:`SHARD_SPEC` (of ``names``, which start with ``scenario_id``)
    is in ``layout`` (name -> shape, dtype) with its dtype and shape, and that the shard holds
    ``expected`` scenarios (``where`` says who expects them); returns the sizes by letter."""
    sizes: dict[str, int] = {}
    wanted = SHARD_SPEC if names is None else {n: SHARD_SPEC[n] for n in names}
    for name, (kinds, dims) in wanted.items():
        if name not in layout:
            raise InputError(f"{path}: no member '{name}' (every shard has it)")
        shape, dtype = layout[name]
        if dtype.kind not in kinds:
            raise InputError(f"{path}: {name}: dtype {dtype}, expected {_KIND_NAMES[kinds]}")
        if len(shape) == len(dims):
            for dim, got in zip(dims, shape):
                if isinstance(dim, str) and dim != "n+1":
                    sizes.setdefault(dim, got)
        want = [dim if isinstance(dim, int) else sizes.get(dim.removesuffix("+1")) for dim in dims]
        want = [w + 1 if d == "n+1" and w is not None else w for d, w in zip(dims, want)]
        if list(shape) != want:
            shown = ", ".join(str(d) if w is None or d == w else f"{d}={w}" for d, w in zip(dims, want))
            raise InputError(f"{path}: {name}: shape {shape}, expected ({shown})")
    if expected is not None and sizes["n"] != expected:
        raise InputError(f"{path}: scenario_id: {sizes['n']} scenarios, {where} says {expected}")
    return sizes


def check_offsets(path: Path, d: dict[str, np.ndarray], lengths: dict[str, int] | None = None) -> None:
    """Each offsets member starts at 0, never decreases and ends at its member's length (from
    ``lengths`` where given, else from ``d``)."""
    for off, target in SHARD_OFFSETS.items():
        o = d[off]
        size = lengths[target] if lengths is not None else len(d[target])
        if o[0] != 0:
            raise InputError(f"{path}: {off}: starts at {o[0]}, expected 0")
        down = np.flatnonzero(np.diff(o) < 0)
        if down.size:
            raise InputError(f"{path}: {off}: decreases at index {down[0] + 1}")
        if o[-1] != size:
            raise InputError(f"{path}: {off}: ends at {o[-1]}, but {target} holds {size}")


def check_shard(path: Path, d: dict[str, np.ndarray], expected: int | None, where: str) -> None:
    """Raise :class:`InputError` naming the member unless the arrays ``d`` of shard ``path`` are
    a consistent shard of ``expected`` scenarios (dtypes, shapes, offsets, finite values, each
    scenario's ego where its origin says)."""
    sizes = check_shard_layout(path, {k: (v.shape, v.dtype) for k, v in d.items()}, expected, where)
    check_offsets(path, d)
    lengths = d["secondary_item_lengths"]
    if lengths.size and (lengths.min() < 0 or lengths.sum() != len(d["secondary_values"])):
        raise InputError(
            f"{path}: secondary_item_lengths: add up to {lengths.sum()}, "
            f"secondary_values holds {len(d['secondary_values'])}"
        )
    for name in ("origin", "destination", "agent_length", "agent_width"):
        _finite(path, name, d[name])
    states, valid = d["agent_states"], d["agent_valid"]
    finite = np.isfinite(states)
    if not finite.all():
        _finite(path, "agent_states", np.where(valid[..., None], states, 0.0), " at a valid step")
    ids = d["scenario_id"]
    agents = np.diff(d["agent_offsets"])
    ego, now = d["ego_index"].astype(np.int64), d["current_index"].astype(np.int64)
    for name, arr, hi in (("ego_index", ego, agents), ("current_index", now, sizes["T"])):
        bad = np.flatnonzero((arr < 0) | (arr >= hi))
        if bad.size:
            i = int(bad[0])
            top = int(np.broadcast_to(hi, arr.shape)[i])
            raise InputError(f"{path}: {name}: {arr[i]} for scenario {ids[i]}, expected in [0, {top})")
    rows = d["agent_offsets"][:-1].astype(np.int64) + ego
    off = np.flatnonzero(np.any(states[rows, now, :2] != 0.0, axis=-1)) if len(rows) else []
    if len(off):
        raise InputError(
            f"{path}: agent_offsets: scenario {ids[off[0]]}'s ego (agent {ego[off[0]]} from "
            f"offset {rows[off[0]] - ego[off[0]]}) is not at its origin at t0; the offsets do not "
            "match the agents"
        )
    _check_agents(path, d, agents)


def _check_agents(path: Path, d: dict[str, np.ndarray], agents: np.ndarray) -> None:
    """Agent types known, box sizes positive, headings in (-pi, pi] where valid, ids unique within
    each scenario (the whole shard at once: what ``AgentTracks.validate`` checks per scenario)."""
    types = d["agent_types"]
    bad = np.flatnonzero(~np.isin(types, [int(t) for t in AgentType]))
    if bad.size:
        raise InputError(f"{path}: agent_types: {types[bad[0]]} at index {bad[0]}, not an AgentType (0..6)")
    for name in ("agent_length", "agent_width"):
        bad = np.flatnonzero(d[name] <= 0)
        if bad.size:
            raise InputError(f"{path}: {name}: {d[name][bad[0]]} at index {bad[0]}, expected > 0 m")
    heading = d["agent_states"][..., 2]
    out = (np.abs(heading) > np.pi + 1e-6) & d["agent_valid"]
    if out.any():
        at = tuple(int(i) for i in np.argwhere(out)[0])
        raise InputError(f"{path}: agent_states: heading {heading[at]} at index {at}, expected in (-pi, pi]")
    owner = np.repeat(np.arange(len(agents)), agents)
    order = np.lexsort((d["agent_ids"], owner))
    ids, owner = d["agent_ids"][order], owner[order]
    same = np.flatnonzero((ids[1:] == ids[:-1]) & (owner[1:] == owner[:-1]))
    if same.size:
        sid = d["scenario_id"][owner[same[0]]]
        raise InputError(f"{path}: agent_ids: {str(ids[same[0]])!r} twice in scenario {sid}")


def _finite(path: Path, name: str, arr: np.ndarray, where: str = "") -> None:
    bad = np.argwhere(~np.isfinite(arr))
    if bad.size:
        at = tuple(int(i) for i in bad[0])
        raise InputError(f"{path}: {name}: {arr[at]} at index {at}{where}, expected a finite number")


def check_map_arrays(path: Path, d: dict[str, np.ndarray], prefix: str) -> None:
    """Every :data:`MAP_SPEC` member present (named with ``prefix``) with its dtype."""
    for name, kinds in MAP_SPEC.items():
        if name not in d:
            raise InputError(f"{path}: no member '{prefix}{name}' (every map has it)")
        if d[name].dtype.kind not in kinds:
            raise InputError(f"{path}: {prefix}{name}: dtype {d[name].dtype}, expected {_KIND_NAMES[kinds]}")
    if d["map_id"].ndim != 0:
        raise InputError(f"{path}: {prefix}map_id: shape {d['map_id'].shape}, expected a single text")
