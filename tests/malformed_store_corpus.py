"""Malformed-input corpus for the dataset store's readers (``info``, ``render``, ``evaluate``,
``simulate``).

Every case starts from a small *valid* dataset written here by the real writer (two shards, a map
in its own file and a map inside a shard; nothing binary is committed) and breaks it in one way:
the manifest (not JSON, not UTF-8, a list, missing or mistyped fields, a string or future
``format_version``, counts that do not add up, paths out of the folder), the folder itself, a shard
(missing, empty, truncated, bit-flipped, not a zip, members missing or of the wrong dtype or shape,
inconsistent offsets, NaN positions, pickled object arrays, lying headers, links out of the folder)
or a map. ``tests/test_malformed_store.py`` runs each case through every command that reads it:
exit 2, one line naming the file and :attr:`StoreCase.expect` (the field), nothing written.

Run as a script to write the corpus to a folder, or to print the table of docs/robustness.md::

    python tests/malformed_store_corpus.py OUT_DIR
    python tests/malformed_store_corpus.py --table
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import shutil
import struct
import sys
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from int2planner.store import DatasetWriter
from scenes import scenario, straight

READERS = ("info", "render", "evaluate", "simulate")
SHARD_READERS = ("render", "evaluate", "simulate")
SHARD0 = "shards/shard_00000.npz"  # s0 (val), s1 (train); map "road" in maps/road.npz
SHARD1 = "shards/shard_00001.npz"  # s2 (train); its map "log2" inside the shard (prefix map0.)
MAP = "maps/road.npz"

Build = Callable[[Path], tuple[Path, Path]]


@dataclass(frozen=True)
class StoreCase:
    """One malformed dataset: ``build(ds)`` breaks the valid dataset folder ``ds`` in place and
    returns (the ``--data`` to pass, the path the error must name); ``expect`` is a fragment of
    the one-line error (the field); ``commands`` the readers that see it; ``scenario`` the one
    ``render`` asks for."""

    name: str
    what: str
    expect: str
    build: Build
    commands: tuple[str, ...] = READERS
    scenario: str = "s0"


# ---------------------------------------------------------------------------------------------
# the valid dataset


def _scenarios() -> list[Any]:
    out = []
    for k in range(3):
        lights = {":J_0": 3} if k == 0 else None
        s = scenario(straight(5 + k, 0, 8), others=[(straight(30 + k, 3.5, 6), 0, 4.2, 1.8)], lights=lights)
        out.append(dataclasses.replace(s, scenario_id=f"s{k}", types=("high_magnitude_speed",)))
    last = out[2]
    out[2] = dataclasses.replace(last, map=dataclasses.replace(last.map, map_id="log2"))
    return out


def write_valid(ds: Path) -> Path:
    """The valid dataset every case breaks (3 scenarios in 2 shards, 2 maps)."""
    s = _scenarios()
    w = DatasetWriter(ds, source="test", settings={"corpus": "store"})
    w.add_map(s[0].map)
    w.write_shard(s[:2], ["val", "train"], unit="u0")
    w.write_shard(s[2:], ["train"], unit="u1")  # no add_map: the map goes inside the shard
    w.finish()
    return ds


# ---------------------------------------------------------------------------------------------
# mutations


def _manifest(change: Callable[[dict[str, Any]], Any]) -> Build:
    """Edit the manifest's JSON in place."""

    def build(ds: Path) -> tuple[Path, Path]:
        path = ds / "manifest.json"
        m = json.loads(path.read_text())
        change(m)  # in place
        path.write_text(json.dumps(m))
        return ds, path

    return build


def _manifest_bytes(make: Callable[[bytes], bytes]) -> Build:
    def build(ds: Path) -> tuple[Path, Path]:
        path = ds / "manifest.json"
        path.write_bytes(make(path.read_bytes()))
        return ds, path

    return build


def _set(key: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def change(m: dict[str, Any]) -> None:
        m[key] = value

    return change


def _drop(key: str) -> Callable[[dict[str, Any]], None]:
    def change(m: dict[str, Any]) -> None:
        del m[key]

    return change


def _shard_file(value: Any) -> Callable[[dict[str, Any]], None]:
    """Point shards[0].file at ``value``."""

    def change(m: dict[str, Any]) -> None:
        m["shards"][0]["file"] = value

    return change


def _file(rel: str, make: Callable[[bytes], bytes]) -> Build:
    def build(ds: Path) -> tuple[Path, Path]:
        path = ds / rel
        path.write_bytes(make(path.read_bytes()))
        return ds, path

    return build


def _load(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _save(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write the arrays as numpy would (pickles allowed: some cases hold them on purpose)."""
    with path.open("wb") as f:
        np.savez_compressed(f, **arrays)


def _arrays(rel: str, change: Callable[[dict[str, np.ndarray]], Any]) -> Build:
    def build(ds: Path) -> tuple[Path, Path]:
        path = ds / rel
        d = _load(path)
        change(d)
        _save(path, d)
        return ds, path

    return build


def _put(name: str, value: Any) -> Callable[[dict[str, np.ndarray]], None]:
    def change(d: dict[str, np.ndarray]) -> None:
        d[name] = np.asarray(value) if not callable(value) else value(d[name])

    return change


def _del(name: str) -> Callable[[dict[str, np.ndarray]], None]:
    def change(d: dict[str, np.ndarray]) -> None:
        del d[name]

    return change


def _at(index: tuple[int, ...], value: Any) -> Callable[[np.ndarray], np.ndarray]:
    def change(a: np.ndarray) -> np.ndarray:
        a = a.copy()
        a[index] = value
        return a

    return change


def _delete(rel: str) -> Build:
    def build(ds: Path) -> tuple[Path, Path]:
        (ds / rel).unlink()
        return ds, ds / rel

    return build


def _folder_instead(rel: str) -> Build:
    def build(ds: Path) -> tuple[Path, Path]:
        (ds / rel).unlink()
        (ds / rel).mkdir()
        return ds, ds / rel

    return build


def _link_outside(ds: Path) -> tuple[Path, Path]:
    outside = ds.parent / "elsewhere.npz"
    shutil.copy(ds / SHARD0, outside)
    (ds / SHARD0).unlink()
    (ds / SHARD0).symlink_to(outside)
    return ds, ds / SHARD0


def _link_loop(ds: Path) -> tuple[Path, Path]:
    (ds / SHARD0).unlink()
    (ds / SHARD0).symlink_to(ds / SHARD0)
    return ds, ds / SHARD0


def _outside_copy(rel_of: Callable[[Path], str]) -> Build:
    """A valid shard copied outside the folder and shards[0].file pointing at it."""

    def build(ds: Path) -> tuple[Path, Path]:
        shutil.copy(ds / SHARD0, ds.parent / "outside.npz")
        return _manifest(_shard_file(rel_of(ds)))(ds)

    return build


def _missing_data(ds: Path) -> tuple[Path, Path]:
    return ds.parent / "nowhere", ds.parent / "nowhere"


def _plain_file(ds: Path) -> tuple[Path, Path]:
    f = ds.parent / "plain.txt"
    f.write_text("not a dataset\n")
    return f, f


def _no_manifest(ds: Path) -> tuple[Path, Path]:
    (ds / "manifest.json").unlink()
    return ds, ds


def _sparse_manifest(ds: Path) -> tuple[Path, Path]:
    path = ds / "manifest.json"
    with path.open("r+b") as f:
        f.truncate(300 << 20)  # sparse: nothing is written
    return ds, path


def _count_mismatch(m: dict[str, Any]) -> None:
    """shards[0] says 3 scenarios (the shard holds 2); totals kept consistent."""
    m["shards"][0]["scenarios"] = 3
    m["scenarios"] = 4
    m["splits"]["val"] += 1


def _doubled_splits(m: dict[str, Any]) -> None:
    m["splits"] = {k: 2 * v for k, v in m["splits"].items()}


def _flip_member(rel: str, member: str) -> Build:
    """Flip one byte in the middle of a member's compressed data (its CRC no longer matches)."""

    def build(ds: Path) -> tuple[Path, Path]:
        path = ds / rel
        data = bytearray(path.read_bytes())
        with zipfile.ZipFile(path) as z:
            info = z.getinfo(f"{member}.npy")
        name_len, extra_len = struct.unpack("<HH", data[info.header_offset + 26 : info.header_offset + 30])
        start = info.header_offset + 30 + name_len + extra_len
        data[start + info.compress_size // 2] ^= 0x5A
        path.write_bytes(bytes(data))
        return ds, path

    return build


def _npy(header_shape: tuple[int, ...], descr: str, payload: bytes) -> bytes:
    f = io.BytesIO()
    header = {"descr": descr, "fortran_order": False, "shape": header_shape}
    np.lib.format.write_array_header_1_0(f, header)
    return f.getvalue() + payload


def _replace_member(rel: str, member: str, data: bytes) -> Build:
    """Rewrite ``rel`` with member ``member`` replaced by raw ``.npy`` bytes."""

    def build(ds: Path) -> tuple[Path, Path]:
        path = ds / rel
        with zipfile.ZipFile(path) as z:
            members = {i.filename: z.read(i) for i in z.infolist()}
        members[f"{member}.npy"] = data
        with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
            for name, blob in members.items():
                z.writestr(name, blob)
        return ds, path

    return build


def _size_lie(rel: str, member: str, size: int) -> Build:
    """Patch the central directory so that ``member`` claims ``size`` bytes uncompressed."""

    def build(ds: Path) -> tuple[Path, Path]:
        path = ds / rel
        d = _load(path)
        with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:  # no zip64: 32-bit sizes
            for k, v in d.items():
                buf = io.BytesIO()
                np.lib.format.write_array(buf, v, allow_pickle=False)
                z.writestr(f"{k}.npy", buf.getvalue())
        data = bytearray(path.read_bytes())
        name = f"{member}.npy".encode()
        at = data.index(b"PK\x01\x02")  # the first central directory entry
        while data[at + 46 : at + 46 + struct.unpack("<H", data[at + 28 : at + 30])[0]] != name:
            at = data.index(b"PK\x01\x02", at + 4)
        data[at + 24 : at + 28] = struct.pack("<I", size)  # its uncompressed size
        path.write_bytes(bytes(data))
        return ds, path

    return build


class _CreatesFile:
    """Unpickling this with plain pickle would call open(path, 'w')."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)

    def __reduce__(self) -> tuple[Any, ...]:
        return (open, (self.path, "w"))


def _pickled_ids(ds: Path) -> tuple[Path, Path]:
    path = ds / SHARD0
    d = _load(path)
    ids = np.empty(len(d["agent_ids"]), dtype=object)
    ids[:] = [_CreatesFile(ds.parent / "PWNED")] * len(ids)
    d["agent_ids"] = ids
    _save(path, d)
    return ds, path


# ---------------------------------------------------------------------------------------------
# the cases


def _folder_cases() -> list[StoreCase]:
    C = StoreCase
    return [
        C("data-missing", "--data names no folder", "does not exist", _missing_data),
        C("data-is-a-file", "--data names a plain file", "is a file, not a dataset folder", _plain_file),
        C("no-manifest", "a folder without manifest.json", "no manifest.json", _no_manifest),
        C(
            "manifest-is-a-folder",
            "manifest.json is a folder",
            "not a file",
            _folder_instead("manifest.json"),
        ),
    ]


def _manifest_cases() -> list[StoreCase]:
    C = StoreCase
    outside = "../outside.npz"
    return [
        C("manifest-empty", "manifest.json of 0 bytes", "not JSON", _manifest_bytes(lambda b: b"")),
        C(
            "manifest-not-json",
            "manifest.json is `{not json`",
            "not JSON",
            _manifest_bytes(lambda b: b"{not json"),
        ),
        C(
            "manifest-truncated",
            "manifest.json cut at half",
            "not JSON",
            _manifest_bytes(lambda b: b[: len(b) // 2]),
        ),
        C(
            "manifest-not-utf8",
            "a 0xff byte in a string",
            "not UTF-8 text (byte 0xff",
            _manifest_bytes(lambda b: b.replace(b'"test"', b'"te\xffst"')),
        ),
        C(
            "manifest-utf16",
            "manifest.json saved as UTF-16",
            "not UTF-8 text (byte 0xff at offset 0)",
            _manifest_bytes(lambda b: b.decode().encode("utf-16")),
        ),
        C(
            "manifest-list",
            "a JSON array",
            "an array, expected an object",
            _manifest_bytes(lambda b: b"[" + b + b"]"),
        ),
        C("manifest-null", "JSON null", "null, expected an object", _manifest_bytes(lambda b: b"null")),
        C(
            "manifest-huge",
            "a 300 MiB manifest.json (sparse)",
            "more than a manifest can be",
            _sparse_manifest,
        ),
        C(
            "manifest-deep",
            "arrays nested 100 000 deep",
            "JSON nested too deeply",
            _manifest_bytes(lambda b: b"[" * 100_000 + b"]" * 100_000),
        ),
        C(
            "format-version-missing",
            "no format_version",
            "no 'format_version' field",
            _manifest(_drop("format_version")),
        ),
        C(
            "format-version-string",
            'format_version "1"',
            'format_version: a string ("1"), expected the integer 1',
            _manifest(_set("format_version", "1")),
        ),
        C(
            "format-version-float",
            "format_version 1.0",
            "format_version: a number (1.0)",
            _manifest(_set("format_version", 1.0)),
        ),
        C(
            "format-version-bool",
            "format_version true",
            "format_version: true/false",
            _manifest(_set("format_version", True)),
        ),
        C(
            "format-version-future",
            "format_version 2",
            "format_version 2: written by a newer int2planner",
            _manifest(_set("format_version", 2)),
        ),
        C(
            "format-version-zero",
            "format_version 0",
            "format_version 0: unknown",
            _manifest(_set("format_version", 0)),
        ),
        C(
            "complete-false",
            "complete false (info still shows it)",
            "complete is false",
            _manifest(_set("complete", False)),
            SHARD_READERS,
        ),
        C("complete-missing", "no complete", "no 'complete' field", _manifest(_drop("complete"))),
        C(
            "complete-string",
            'complete "true"',
            "complete: a string",
            _manifest(_set("complete", "true")),
        ),
        C("source-missing", "no source", "no 'source' field", _manifest(_drop("source"))),
        C("source-number", "source 7", "source: an integer", _manifest(_set("source", 7))),
        C(
            "scenarios-string",
            'scenarios "3"',
            "scenarios: a string",
            _manifest(_set("scenarios", "3")),
        ),
        C(
            "scenarios-negative",
            "scenarios -1",
            "scenarios: -1, expected a count",
            _manifest(_set("scenarios", -1)),
        ),
        C(
            "scenarios-nan",
            "scenarios NaN (Python's JSON extension)",
            "scenarios: a number (nan)",
            _manifest_bytes(lambda b: b.replace(b'"scenarios": 3', b'"scenarios": NaN')),
        ),
        C(
            "scenarios-mismatch",
            "scenarios 99 for shards of 3",
            "scenarios: 99, but the shards hold 3",
            _manifest(_set("scenarios", 99)),
        ),
        C(
            "splits-doubled",
            "split counts doubled (the old resume bug)",
            "splits: {",
            _manifest(_doubled_splits),
        ),
        C("splits-missing", "no splits", "no 'splits' field", _manifest(_drop("splits"))),
        C("types-list", "types is an array", "types: an array", _manifest(_set("types", []))),
        C(
            "types-negative",
            "a type counted -2 times",
            "types['high_magnitude_speed']: -2",
            _manifest(_set("types", {"high_magnitude_speed": -2})),
        ),
        C("settings-missing", "no settings", "no 'settings' field", _manifest(_drop("settings"))),
        C("shards-missing", "no shards", "no 'shards' field", _manifest(_drop("shards"))),
        C("shards-object", "shards is an object", "shards: an object", _manifest(_set("shards", {}))),
        C(
            "shard-record-string",
            "shards[0] is a string",
            "shards[0]: a string, expected an object",
            _manifest(lambda m: m["shards"].__setitem__(0, SHARD0)),
        ),
        C(
            "shard-record-no-file",
            "shards[0] without file",
            "shards[0]: no 'file' field",
            _manifest(lambda m: m["shards"][0].pop("file")),
        ),
        C(
            "shard-record-count-text",
            'shards[0].scenarios "2"',
            "shards[0].scenarios: a string",
            _manifest(lambda m: m["shards"][0].__setitem__("scenarios", "2")),
        ),
        C(
            "shard-path-traversal",
            f"shards[0].file `{outside}` (a valid shard lies there)",
            'shards[0].file: "../outside.npz" leaves the dataset folder',
            _outside_copy(lambda ds: outside),
        ),
        C(
            "shard-path-traversal-deep",
            "shards[0].file `shards/../../outside.npz`",
            'shards[0].file: "shards/../../outside.npz" leaves the dataset folder',
            _outside_copy(lambda ds: "shards/../../outside.npz"),
        ),
        C(
            "shard-path-absolute",
            "shards[0].file an absolute path to a valid shard",
            "is an absolute path",
            _outside_copy(lambda ds: str(ds.parent / "outside.npz")),
        ),
        C(
            "shard-path-not-shards",
            "shards[0].file `maps/road.npz`",
            'shards[0].file: "maps/road.npz" expected shards/<name>.npz',
            _manifest(_shard_file(MAP)),
        ),
        C(
            "shard-listed-twice",
            "shards[1].file the same as shards[0].file",
            "shards[1].file: shards/shard_00000.npz is listed twice",
            _manifest(lambda m: m["shards"][1].__setitem__("file", SHARD0)),
        ),
        C(
            "map-path-traversal",
            "maps['road'] `../road.npz`",
            "maps['road']: \"../road.npz\" leaves the dataset folder",
            _manifest(lambda m: m["maps"].__setitem__("road", "../road.npz")),
        ),
        C(
            "map-in-unlisted-shard",
            "maps['log2'] inside a shard the manifest does not list",
            "maps['log2']: \"shards/shard_00009.npz#map0.\" is not a map inside a listed shard",
            _manifest(lambda m: m["maps"].__setitem__("log2", "shards/shard_00009.npz#map0.")),
        ),
    ]


def _shard_cases() -> list[StoreCase]:
    def case(name: str, what: str, expect: str, build: Build, scenario: str = "s0") -> StoreCase:
        commands = SHARD_READERS if scenario == "s0" else ("render", "evaluate")
        return StoreCase(name, what, expect, build, commands, scenario)

    nan = float("nan")
    return [
        case(
            "shard-missing",
            "shard 0 deleted",
            "missing (manifest.json shards[0].file lists it)",
            _delete(SHARD0),
        ),
        case(
            "shard-empty", "shard 0 of 0 bytes", "not an .npz archive, 0 bytes", _file(SHARD0, lambda b: b"")
        ),
        case(
            "shard-truncated",
            "shard 0 cut at half",
            "not an .npz archive",
            _file(SHARD0, lambda b: b[: len(b) // 2]),
        ),
        case(
            "shard-text",
            "shard 0 is a text file",
            "not an .npz archive",
            _file(SHARD0, lambda b: b"hello\n" * 50),
        ),
        case(
            "shard-is-npy",
            "shard 0 is a bare .npy array",
            "not an .npz archive",
            _file(SHARD0, lambda b: _npy((3,), "<f8", bytes(24))),
        ),
        case(
            "shard-is-a-folder",
            "shard 0 is a folder",
            "a folder, expected an .npz file",
            _folder_instead(SHARD0),
        ),
        case(
            "shard-bit-flip",
            "a byte flipped in agent_states' compressed data",
            "member agent_states: unreadable",
            _flip_member(SHARD0, "agent_states"),
        ),
        case(
            "shard-link-outside",
            "shard 0 a symbolic link to a valid shard outside the folder",
            "outside the dataset folder (manifest.json shards[0].file)",
            _link_outside,
        ),
        case("shard-link-loop", "shard 0 a symbolic link to itself", "cannot be opened", _link_loop),
        case(
            "missing-agent-states",
            "no agent_states member",
            "no member 'agent_states'",
            _arrays(SHARD0, _del("agent_states")),
        ),
        case(
            "missing-offsets",
            "no agent_offsets member",
            "no member 'agent_offsets'",
            _arrays(SHARD0, _del("agent_offsets")),
        ),
        case(
            "agent-states-int",
            "agent_states as int32",
            "agent_states: dtype int32, expected floats",
            _arrays(SHARD0, _put("agent_states", lambda a: a.astype(np.int32))),
        ),
        case(
            "agent-states-text",
            "agent_states as text",
            "agent_states: dtype <U",
            _arrays(SHARD0, _put("agent_states", lambda a: a.astype(str))),
        ),
        case(
            "agent-states-4-columns",
            "agent_states with 4 state columns",
            "agent_states: shape (4, 101, 4), expected (A=4, T=101, 5)",
            _arrays(SHARD0, _put("agent_states", lambda a: a[..., :4])),
        ),
        case(
            "origin-1d",
            "origin of shape (n,)",
            "origin: shape (2,), expected (n=2, 2)",
            _arrays(SHARD0, _put("origin", lambda a: a[:, 0])),
        ),
        case(
            "valid-short",
            "agent_valid one step short",
            "agent_valid: shape (4, 100), expected (A=4, T=101)",
            _arrays(SHARD0, _put("agent_valid", lambda a: a[:, :-1])),
        ),
        case(
            "count-mismatch",
            "shards[0].scenarios 3, the shard holds 2",
            "scenario_id: 2 scenarios, manifest.json shards[0].scenarios says 3",
            _then(_manifest(_count_mismatch), SHARD0),
        ),
        case(
            "offsets-shifted",
            "agent_offsets [0, 1, 4] for 2 + 2 agents (CRC valid)",
            "agent_offsets: scenario s1's ego",
            _arrays(SHARD0, _put("agent_offsets", np.array([0, 1, 4]))),
        ),
        case(
            "offsets-decreasing",
            "agent_offsets [0, 5, 4]",
            "agent_offsets: decreases at index 2",
            _arrays(SHARD0, _put("agent_offsets", np.array([0, 5, 4]))),
        ),
        case(
            "offsets-past-end",
            "agent_offsets ending at 5 of 4 agents",
            "agent_offsets: ends at 5, but agent_ids holds 4",
            _arrays(SHARD0, _put("agent_offsets", np.array([0, 2, 5]))),
        ),
        case(
            "offsets-not-from-0",
            "primary_offsets starting at 1",
            "primary_offsets: starts at 1",
            _arrays(SHARD0, _put("primary_offsets", lambda a: a + 1)),
        ),
        case(
            "secondary-lengths",
            "secondary_item_lengths adding up past secondary_values",
            "secondary_item_lengths: add up to",
            _arrays(SHARD0, _secondary_past_end),
        ),
        case(
            "nan-position",
            "an agent's x NaN at a valid step",
            "agent_states: nan at index (1, 30, 0) at a valid step",
            _arrays(SHARD0, _put("agent_states", _at((1, 30, 0), nan))),
        ),
        case(
            "inf-origin",
            "origin x inf",
            "origin: inf at index (1, 0)",
            _arrays(SHARD0, _put("origin", _at((1, 0), np.inf))),
        ),
        case(
            "nan-destination",
            "destination NaN",
            "destination: nan",
            _arrays(SHARD0, _put("destination", _at((0, 1), nan))),
        ),
        case(
            "pickled-object-array",
            "agent_ids a pickled object array (unpickling would create a file)",
            "member agent_ids: holds Python objects (a pickle); refused",
            _pickled_ids,
        ),
        case(
            "header-huge-shape",
            "an .npy header claiming 10^12 floats in 8 bytes",
            "member agent_length: header says shape (1000000000000,)",
            _replace_member(SHARD0, "agent_length", _npy((10**12,), "<f4", bytes(8))),
        ),
        case(
            "header-garbage",
            "an .npy header that is not a dict",
            "member agent_width: unreadable .npy header",
            _replace_member(SHARD0, "agent_width", b"\x93NUMPY\x01\x00\x10\x00" + b"not a header!!!\n"),
        ),
        case(
            "zip-size-lie",
            "agent_states claims 4 GB uncompressed (central directory)",
            "member agent_states: claims 4000000000 bytes",
            _size_lie(SHARD0, "agent_states", 4_000_000_000),
        ),
        case(
            "ego-index-out-of-range",
            "ego_index 7 of 2 agents",
            "ego_index: 7 for scenario s0, expected in [0, 2)",
            _arrays(SHARD0, _put("ego_index", _at((0,), 7))),
        ),
        case(
            "current-index-out-of-range",
            "current_index 500 of 101 steps",
            "current_index: 500 for scenario s0, expected in [0, 101)",
            _arrays(SHARD0, _put("current_index", _at((0,), 500))),
        ),
        case(
            "agent-type-unknown",
            "an agent type 99",
            "agent_types: 99 at index 1, not an AgentType",
            _arrays(SHARD0, _put("agent_types", _at((1,), 99))),
        ),
        case(
            "agent-length-zero",
            "an agent 0 m long",
            "agent_length: 0.0 at index 1, expected > 0 m",
            _arrays(SHARD0, _put("agent_length", _at((1,), 0.0))),
        ),
        case(
            "agent-ids-duplicate",
            "two agents of s0 with the id 'ego'",
            "agent_ids: 'ego' twice in scenario s0",
            _arrays(SHARD0, _put("agent_ids", _at((1,), "ego"))),
        ),
        case(
            "heading-out-of-range",
            "a heading of 7 rad at a valid step",
            "agent_states: heading 7.0 at index (1, 30), expected in (-pi, pi]",
            _arrays(SHARD0, _put("agent_states", _at((1, 30, 2), 7.0))),
        ),
        case(
            "route-lane-out-of-range",
            "a primary route lane 999 of 11",
            "scenario s0: route.primary: lane index 999, the map has 11 lanes",
            _arrays(SHARD0, _put("primary", _at((0,), 999))),
        ),
        case(
            "light-lane-out-of-range",
            "a traffic light on lane 50 of 11",
            "scenario s0: traffic_lights.lane_index: out of range",
            _arrays(SHARD0, _put("tl_lane_index", _at((0,), 50))),
        ),
        case(
            "light-state-unknown",
            "a traffic light state 9",
            "scenario s0: traffic_lights.states: values must be TrafficLightState",
            _arrays(SHARD0, _put("tl_states", _at((0, 5), 9))),
        ),
        case(
            "unknown-map-id",
            "a scenario whose map_id the manifest does not list",
            "map_id: 'nowhere' is not in manifest.json maps",
            _arrays(SHARD0, _put("map_id", np.array(["nowhere", "road"]))),
        ),
        case(
            "inline-map-missing-member",
            "the map inside shard 1 lacks lane_ids",
            "no member 'map0.lane_ids'",
            _arrays(SHARD1, _del("map0.lane_ids")),
            scenario="s2",
        ),
        case(
            "inline-map-bad-successor",
            "the map inside shard 1 has a successor lane 999",
            "map 'log2' (map0.*): map.successors: lane index out of range",
            _arrays(SHARD1, _put("map0.successors.values", _at((0,), 999))),
            scenario="s2",
        ),
    ]


def _then(build: Build, rel: str) -> Build:
    """``build``, but the error names the file ``rel``."""

    def then(ds: Path) -> tuple[Path, Path]:
        data, _ = build(ds)
        return data, ds / rel

    return then


def _secondary_past_end(d: dict[str, np.ndarray]) -> None:
    d["secondary_scn_offsets"] = np.array([0, 1, 1])
    d["secondary_item_lengths"] = np.array([3])
    d["secondary_values"] = np.zeros(2, np.int32)


def _map_cases() -> list[StoreCase]:
    def case(name: str, what: str, expect: str, build: Build) -> StoreCase:
        return StoreCase(name, what, expect, build, SHARD_READERS)

    return [
        case(
            "map-missing",
            "maps/road.npz deleted",
            "missing (manifest.json maps['road'] lists it)",
            _delete(MAP),
        ),
        case(
            "map-truncated",
            "maps/road.npz cut at half",
            "not an .npz archive",
            _file(MAP, lambda b: b[: len(b) // 2]),
        ),
        case(
            "map-missing-member", "no lane_ids member", "no member 'lane_ids'", _arrays(MAP, _del("lane_ids"))
        ),
        case(
            "map-centerline-text",
            "centerline points as text",
            "centerline.values: dtype <U",
            _arrays(MAP, _put("centerline.values", lambda a: a.astype(str))),
        ),
        case(
            "map-nan-point",
            "a centerline point NaN",
            "map 'road': map.centerline.values: non-finite value",
            _arrays(MAP, _put("centerline.values", _at((3, 0), float("nan")))),
        ),
        case(
            "map-kind-unknown",
            "a lane kind 99",
            "map 'road': map.kind: unknown LaneKind values [99]",
            _arrays(MAP, _put("kind", _at((0,), 99))),
        ),
        case(
            "map-id-mismatch",
            "the file's map_id is another map's",
            "map_id: 'other', manifest.json maps lists it as 'road'",
            _arrays(MAP, _put("map_id", np.array("other"))),
        ),
    ]


def all_cases() -> list[StoreCase]:
    """Every case: the folder, the manifest, the shards, the maps."""
    return [*_folder_cases(), *_manifest_cases(), *_shard_cases(), *_map_cases()]


def table(cases: list[StoreCase]) -> str:
    """The corpus as a Markdown table (docs/robustness.md, section "Dataset store")."""
    out = [
        f"### Dataset store: {len(cases)} cases",
        "",
        "| case | what is malformed | read by | expected outcome |",
        "|---|---|---|---|",
    ]
    for c in cases:
        expect = c.expect.replace("|", "\\|")
        what = c.what.replace("|", "\\|")
        out.append(f"| `{c.name}` | {what} | {', '.join(c.commands)} | exit 2, one line: `{expect}` |")
    out.append("")
    return "\n".join(out)


def main(argv: list[str]) -> int:
    if argv == ["--table"]:
        print(table(all_cases()))
        return 0
    if len(argv) != 1:
        print(__doc__, file=sys.stderr)
        return 2
    root = Path(argv[0])
    for c in all_cases():
        ds = write_valid(root / c.name / "ds")
        data, _ = c.build(ds)
        print(f"{c.name}: {data}")
    return 0


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    sys.exit(main(sys.argv[1:]))
