"""Malformed-input corpus for the real-data readers (Waymo TFRecord, Argoverse 2, ScenarioNet).

Every case starts from a small *valid* synthetic input built here (no binaries are committed)
and breaks it in one way: truncation, bit flips, wrong CRCs, wrong types per field, missing
fields or columns, NaN / inf / 1e300 values, empty tracks, no ego, constant or decreasing time
stamps, huge lengths, pickles with forbidden globals or oversize allocations, non-UTF-8 text...
``tests/test_malformed_real.py`` converts each case alone (exit 2, one line naming the file and
``Case.expect``, nothing written) and, for most, inside a folder next to a good input (exit 0,
the bad input skipped with the same reason, the good one converted).

Run as a script to write the corpus to a folder for inspection (or to feed another tool), or to
print the tables of docs/robustness.md (with the SUMO network corpus of
``tests/malformed_networks.py`` and the dataset store corpus of ``tests/malformed_store_corpus.py``)::

    python tests/malformed_corpus.py OUT_DIR
    python tests/malformed_corpus.py --table
"""

from __future__ import annotations

import json
import pickle
import struct
import sys
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from int2planner.sources import tfrecord
from pbwire import f_bytes, f_double, f_float, f_varint


@dataclass(frozen=True)
class Case:
    """One malformed input: ``build(folder)`` writes it and returns (SRC to convert, the path the
    error must name); ``expect`` is a fragment of the one-line reason (usually the field)."""

    reader: str
    name: str
    what: str
    expect: str
    build: Callable[[Path], tuple[Path, Path]]
    in_folder: bool = True  # also checked inside a folder beside a good input

    @property
    def id(self) -> str:
        return f"{self.reader}-{self.name}"


# =============================================================================================
# Waymo: a tiny protobuf encoder and a valid Scenario


WAYMO_STEPS = 91


def w_state(x: float, y: float = 0.0, heading: float = 0.0, vx: float = 8.0, valid: bool = True) -> bytes:
    """An ObjectState (center_x 2, center_y 3, length 5, width 6, heading 8, vx 9, vy 10, valid 11)."""
    s = f_double(2, x) + f_double(3, y) + f_double(4, 0.0) + f_float(5, 4.5) + f_float(6, 2.0)
    return (
        s
        + f_float(7, 1.5)
        + f_float(8, heading)
        + f_float(9, vx)
        + f_float(10, 0.0)
        + f_varint(11, int(valid))
    )


def w_ego(n: int = WAYMO_STEPS, steps: dict[int, dict[str, Any]] | None = None) -> list[bytes]:
    """The ego's states (x = 5 + 0.8 k); ``steps={k: {field: value}}`` overrides some of them."""
    return [w_state(**{"x": 5.0 + 0.8 * k, **(steps or {}).get(k, {})}) for k in range(n)]


def w_track(tid: int, typ: int, states: list[bytes]) -> bytes:
    return f_varint(1, tid) + f_varint(2, typ) + b"".join(f_bytes(3, s) for s in states)


def w_point(x: float, y: float) -> bytes:
    return f_double(1, x) + f_double(2, y) + f_double(3, 0.0)


def w_lane(
    fid: int, pts: list[tuple[float, float]], exits: tuple[int, ...] = (), entries: tuple[int, ...] = ()
):
    lane = f_double(1, 25.0) + f_varint(2, 2) + b"".join(f_bytes(8, w_point(*p)) for p in pts)
    lane += b"".join(f_varint(9, e) for e in entries) + b"".join(f_varint(10, e) for e in exits)
    return f_bytes(8, f_varint(1, fid) + f_bytes(3, lane))


def w_default_tracks(n: int = WAYMO_STEPS) -> list[bytes]:
    ped = [w_state(30.0, 3.0, vx=0.0, valid=k < 50) for k in range(n)]
    return [w_track(7, 2, ped), w_track(5, 1, w_ego(n))]


def w_default_map() -> list[bytes]:
    xs = np.linspace(0.0, 60.0, 13)
    crosswalk = b"".join(f_bytes(1, w_point(*p)) for p in [(60, -2), (64, -2), (64, 6), (60, 6)])
    return [
        w_lane(100, [(x, 0.0) for x in xs], exits=(101,)),
        w_lane(101, [(60.0 + x, 0.0) for x in xs], entries=(100,)),
        w_lane(102, [(x, 3.6) for x in xs]),
        f_bytes(8, f_varint(1, 300) + f_bytes(8, crosswalk)),
    ]


def waymo_scenario(
    sid: bytes = b"corpus01",
    stamps: bytes | None = None,
    tracks: list[bytes] | None = None,
    sdc: int | None = 1,
    features: list[bytes] | None = None,
    dyn: list[bytes] | None = None,
    extra: bytes = b"",
) -> bytes:
    """A serialized Scenario (scenario_id 5, timestamps 1, tracks 2, dynamic states 7, map 8,
    sdc_track_index 6, current_time_index 10); every part can be replaced."""
    n = WAYMO_STEPS
    if stamps is None:
        stamps = f_bytes(1, struct.pack(f"<{n}d", *(0.1 * k for k in range(n))))
    tracks = w_default_tracks() if tracks is None else tracks
    features = w_default_map() if features is None else features
    if dyn is None:
        dyn = [f_varint(1, 101) + f_varint(2, 6 if k < 45 else 4) for k in range(n)]
        dyn = [f_bytes(1, d) for d in dyn]
    msg = (f_bytes(5, sid) if sid is not None else b"") + stamps
    msg += b"".join(f_bytes(2, t) for t in tracks) + b"".join(f_bytes(7, d) for d in dyn)
    msg += b"".join(features) + (f_varint(6, sdc) if sdc is not None else b"") + f_varint(10, 10)
    return msg + extra


def frame(payload: bytes, length: int | None = None, length_crc: int | None = None) -> bytes:
    """One TFRecord record; ``length`` / ``length_crc`` override the header fields."""
    head = struct.pack("<Q", len(payload) if length is None else length)
    crc = tfrecord.masked_crc32c(head) if length_crc is None else length_crc
    return head + struct.pack("<I", crc) + payload + struct.pack("<I", tfrecord.masked_crc32c(payload))


def good_waymo(folder: Path, sid: str = "good01") -> str:
    """A valid one-record TFRecord in ``folder``; returns its scenario id."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{sid}.tfrecord").write_bytes(frame(waymo_scenario(sid.encode())))
    return sid


def _w_file(data: bytes) -> Callable[[Path], tuple[Path, Path]]:
    def build(folder: Path) -> tuple[Path, Path]:
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / "bad.tfrecord"
        path.write_bytes(data)
        return path, path

    return build


def _w(**kw: Any) -> Callable[[Path], tuple[Path, Path]]:
    return _w_file(frame(waymo_scenario(**kw)))


def _flip(data: bytes, at: int, mask: int = 0x01) -> bytes:
    return data[:at] + bytes([data[at] ^ mask]) + data[at + 1 :]


def _stamps(values: list[float]) -> bytes:
    return f_bytes(1, struct.pack(f"<{len(values)}d", *values))


def _ego_with(steps: dict[int, dict[str, Any]]) -> list[bytes]:
    ped = [w_state(30.0, 3.0, vx=0.0, valid=k < 50) for k in range(WAYMO_STEPS)]
    return [w_track(7, 2, ped), w_track(5, 1, w_ego(steps=steps))]


def _waymo_cases() -> list[Case]:
    C = partial(Case, "waymo")
    good = frame(waymo_scenario())
    n = WAYMO_STEPS
    t = [0.1 * k for k in range(n)]
    xs = np.linspace(0.0, 60.0, 13)
    return [
        C("empty-file", "a file of 0 bytes", "holds no log", _w_file(b"")),
        C(
            "truncated-header",
            "cut inside the first record header",
            "truncated TFRecord header",
            _w_file(good[:5]),
        ),
        C(
            "truncated-payload",
            "cut in the middle of the payload",
            "truncated TFRecord",
            _w_file(good[: len(good) // 2]),
        ),
        C("truncated-footer", "the payload CRC cut short", "truncated TFRecord", _w_file(good[:-2])),
        C(
            "bad-length-crc",
            "a bit flipped in the length CRC",
            "length CRC mismatch",
            _w_file(_flip(good, 8)),
        ),
        C(
            "bad-data-crc",
            "a bit flipped in the payload CRC",
            "data CRC mismatch",
            _w_file(_flip(good, len(good) - 1)),
        ),
        C(
            "payload-bit-flip",
            "a bit flipped in the payload",
            "data CRC mismatch",
            _w_file(_flip(good, 40, 0x10)),
        ),
        C(
            "huge-length",
            "length field 2^40 (its CRC valid)",
            "implausible TFRecord length",
            _w_file(frame(b"x", length=1 << 40)[:12] + b"x" * 8),
        ),
        C(
            "length-past-end",
            "length field 1 GB on a small file (CRC valid)",
            "needs 1000000000 bytes",
            _w_file(frame(b"x", length=10**9)),
        ),
        C(
            "trailing-garbage",
            "3 junk bytes after a good record",
            "truncated TFRecord header of record 1",
            _w_file(good + b"\x01\x02\x03"),
        ),
        C(
            "not-protobuf",
            "a record whose payload is not a protobuf message",
            "runs past the end",
            _w_file(frame(b"\x0a\xff\xff\xff\x0f")),
        ),
        C(
            "varint-too-long",
            "an 11-byte varint",
            "varint longer than 10 bytes",
            _w_file(frame(b"\x08" + b"\xff" * 10 + b"\x01")),
        ),
        C(
            "unknown-wire-type",
            "a field of wire type 3 (groups)",
            "unsupported wire type",
            _w_file(frame(b"\x0b")),
        ),
        C("field-number-0", "a field with number 0", "field number 0", _w_file(frame(b"\x00\x01"))),
        C("no-scenario-id", "scenario_id missing", "no scenario_id", _w(sid=None)),
        C(
            "scenario-id-not-utf8",
            "scenario_id is not UTF-8",
            "scenario_id: invalid utf-8",
            _w(sid=b"\xff\xfe"),
        ),
        C(
            "no-timestamps",
            "timestamps_seconds missing",
            "timestamps_seconds: 0 time stamp(s)",
            _w(stamps=b""),
        ),
        C(
            "timestamps-not-doubles",
            "timestamps_seconds as a varint",
            "timestamps_seconds: field 1: expected doubles",
            _w(stamps=f_varint(1, 3)),
        ),
        C(
            "constant-timestamps",
            "all 91 stamps equal",
            "timestamps not strictly increasing at index 1",
            _w(stamps=_stamps([1.0] * n)),
        ),
        C(
            "decreasing-timestamps",
            "the stamps run backwards from step 50",
            "timestamps not strictly increasing at index 50",
            _w(stamps=_stamps(t[:50] + [4.0 - 0.1 * k for k in range(n - 50)])),
        ),
        C(
            "nan-timestamp",
            "stamp 10 is NaN",
            "timestamps_seconds: NaN at index 10",
            _w(stamps=_stamps([*t[:10], float("nan"), *t[11:]])),
        ),
        C(
            "timestamps-jump",
            "a 1e6 s gap between two steps",
            "timestamps jump by",
            _w(stamps=_stamps(t[:30] + [1e6 + x for x in t[30:]])),
        ),
        C("zero-tracks", "no tracks (so no ego)", "sdc_track_index 1 outside the 0 tracks", _w(tracks=[])),
        C("sdc-out-of-range", "sdc_track_index 9 of 2 tracks", "sdc_track_index 9 outside", _w(sdc=9)),
        C("no-sdc", "sdc_track_index missing", "sdc_track_index -1 outside", _w(sdc=None)),
        C(
            "ego-nan-x",
            "the ego's center_x is NaN at step 30",
            "center_x/center_y: NaN at index (30, 0)",
            _w(tracks=_ego_with({30: {"x": float("nan")}})),
        ),
        C(
            "ego-inf-y",
            "the ego's center_y is inf at step 5",
            "center_x/center_y: inf at index (5, 1)",
            _w(tracks=_ego_with({5: {"x": 9.0, "y": float("inf")}})),
        ),
        C(
            "ego-1e300",
            "the ego's center_x is 1e300",
            "beyond ±1e+08 m",
            _w(tracks=_ego_with({40: {"x": 1e300}})),
        ),
        C(
            "ego-heading-nan",
            "the ego's heading is NaN",
            "heading: NaN",
            _w(tracks=_ego_with({3: {"x": 7.4, "heading": float("nan")}})),
        ),
        C(
            "ego-speed-huge",
            "the ego's velocity_x is 1e30",
            "velocity_x/velocity_y: 1e+30",
            _w(tracks=_ego_with({3: {"x": 7.4, "vx": 1e30}})),
        ),
        C(
            "track-states-short",
            "a track with 90 of 91 states",
            "has 90 states, expected 91",
            _w(tracks=[w_track(5, 1, w_ego(90))], sdc=0),
        ),
        C(
            "empty-track",
            "a track with no states",
            "has 0 states, expected 91",
            _w(tracks=[w_track(7, 2, []), w_track(5, 1, w_ego())]),
        ),
        C(
            "duplicate-track-ids",
            "two tracks with id 5",
            "duplicate track ids",
            _w(tracks=[w_track(5, 1, w_ego()), w_track(5, 1, w_ego())]),
        ),
        C(
            "track-not-message",
            "a track field holding a varint",
            "tracks[0]: expected a length-delimited value",
            _w(tracks=[], extra=f_varint(2, 7), sdc=0),
        ),
        C(
            "state-x-wrong-type",
            "center_x written as a varint",
            "field 2: expected a fixed64",
            _w(tracks=[w_track(5, 1, [f_varint(2, 1) + f_varint(11, 1)] * n)], sdc=0),
        ),
        C(
            "ego-never-valid",
            "the ego is invalid at every step",
            "valid for at most 0 consecutive",
            _w(tracks=[w_track(5, 1, [w_state(1.0, valid=False)] * n)], sdc=0),
        ),
        C(
            "ego-too-short",
            "the ego is valid for 40 steps only",
            "valid for at most 40 consecutive",
            _w(tracks=[w_track(5, 1, [w_state(5 + 0.8 * k, valid=k < 40) for k in range(n)])], sdc=0),
        ),
        C("no-map", "no map features at all", "no lane with at least 2 distinct points", _w(features=[])),
        C(
            "lane-one-point",
            "the only lane has a single point",
            "no lane with at least 2 distinct points",
            _w(features=[w_lane(100, [(0.0, 0.0)])]),
        ),
        C(
            "lane-nan-point",
            "a lane point with x = NaN",
            "lane polyline: NaN",
            _w(features=[w_lane(100, [(0.0, 0.0), (float("nan"), 0.0), (60.0, 0.0)])]),
        ),
        C(
            "map-point-1e300",
            "a lane point with y = 1e300",
            "beyond ±1e+08 m",
            _w(features=[w_lane(100, [(x, 1e300 if x > 30 else 0.0) for x in xs])]),
        ),
        C(
            "dynamic-states-count",
            "50 dynamic map states for 91 steps",
            "50 dynamic map states, expected 91",
            _w(dyn=[f_bytes(1, f_varint(1, 101) + f_varint(2, 6))] * 50),
        ),
        C(
            "submessage-past-end",
            "a map feature whose lane runs past its end",
            "runs past the end",
            _w(features=[f_bytes(8, f_varint(1, 100) + b"\x1a\x50\x01")]),
        ),
    ]


# =============================================================================================
# ScenarioNet: a valid unified-scenario dict


SN_STEPS = 201


def sn_scenario(sid: str = "corpus-sn") -> dict[str, Any]:
    """A valid ScenarioNet scenario: ego along y = 0 at 8 m/s, a pedestrian, three lanes (with
    polygons and links), a road line, a crosswalk and one traffic light, 201 steps at 10 Hz."""
    n = SN_STEPS
    t = 0.1 * np.arange(n)

    def track(x0: float, y: float, speed: float, valid: np.ndarray, kind: str, meta: str) -> dict:
        pos = np.zeros((n, 3))
        pos[:, 0], pos[:, 1] = x0 + speed * t, y
        vel = np.zeros((n, 2))
        vel[:, 0] = speed
        return {
            "type": kind,
            "state": {
                "position": pos,
                "heading": np.zeros(n),
                "velocity": vel,
                "valid": valid,
                "length": np.full((n, 1), 4.5 if kind == "VEHICLE" else 0.7),
                "width": np.full((n, 1), 2.0 if kind == "VEHICLE" else 0.7),
            },
            "metadata": {"type": meta, "object_id": "x"},
        }

    def lane(x0: float, y: float, exits: list[str], entries: list[str]) -> dict:
        xs = np.linspace(x0, x0 + 120.0, 25)
        line = np.stack([xs, np.full_like(xs, y), np.zeros_like(xs)], axis=1)
        poly = np.array(
            [[x0, y - 1.75, 0], [x0 + 120, y - 1.75, 0], [x0 + 120, y + 1.75, 0], [x0, y + 1.75, 0]]
        )
        return {
            "type": "LANE_SURFACE_STREET",
            "polyline": line,
            "polygon": poly,
            "speed_limit_kmh": 50.0,
            "exit_lanes": exits,
            "entry_lanes": entries,
            "left_neighbor": [],
            "right_neighbor": [],
        }

    road_line = np.stack([np.linspace(0, 240, 25), np.full(25, -1.8), np.zeros(25)], axis=1)
    return {
        "id": sid,
        "version": "corpus",
        "length": n,
        "metadata": {
            "sdc_id": "ego",
            "ts": t,
            "coordinate": "right-handed",
            "scenario_id": sid,
            "dataset": "corpus",
            "number_summary": {"num_objects": 2},
        },
        "tracks": {
            "ego": track(5.0, 0.0, 8.0, np.ones(n, bool), "VEHICLE", "vehicle.car"),
            "ped": track(80.0, 4.0, 0.0, np.arange(n) < 60, "PEDESTRIAN", "human.pedestrian.adult"),
        },
        "map_features": {
            "100": lane(0.0, 0.0, ["101"], []),
            "101": lane(120.0, 0.0, [], ["100"]),
            "102": lane(0.0, 3.6, [], []),
            "200": {"type": "ROAD_LINE_SOLID_SINGLE_WHITE", "polyline": road_line},
            "300": {
                "type": "CROSSWALK",
                "polygon": np.array([[60, -2, 0], [64, -2, 0], [64, 6, 0], [60, 6, 0]]),
            },
        },
        "dynamic_map_states": {
            "101": {"type": "TRAFFIC_LIGHT", "lane": "101", "state": {"object_state": ["LANE_STATE_GO"] * n}}
        },
    }


def good_scenarionet(folder: Path, sid: str = "good-sn") -> str:
    """A valid ScenarioNet pickle in ``folder``; returns its scenario id."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"sd_{sid}.pkl").write_bytes(pickle.dumps(sn_scenario(sid), protocol=4))
    return sid


def _sn_file(data: bytes) -> Callable[[Path], tuple[Path, Path]]:
    def build(folder: Path) -> tuple[Path, Path]:
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / "sd_bad.pkl"
        path.write_bytes(data)
        return path, path

    return build


def _sn(mutate: Callable[[dict[str, Any]], Any], protocol: int = 4) -> Callable[[Path], tuple[Path, Path]]:
    """The valid scenario changed by ``mutate`` (in place, or returning a replacement)."""
    d = sn_scenario()
    d = mutate(d) or d
    return _sn_file(pickle.dumps(d, protocol=protocol))


def _set(path: str, value: Any) -> Callable[[dict[str, Any]], None]:
    """A mutation setting ``d[k1][k2]...`` (keys separated by '/') to ``value``."""

    def mutate(d: dict[str, Any]) -> None:
        *parents, last = path.split("/")
        for k in parents:
            d = d[k]
        d[last] = value

    return mutate


def _drop(path: str) -> Callable[[dict[str, Any]], None]:
    def mutate(d: dict[str, Any]) -> None:
        *parents, last = path.split("/")
        for k in parents:
            d = d[k]
        del d[last]

    return mutate


def _ego_pos(step: int, value: float) -> Callable[[dict[str, Any]], None]:
    def mutate(d: dict[str, Any]) -> None:
        d["tracks"]["ego"]["state"]["position"][step, 0] = value

    return mutate


class _CreatesFile:
    """Unpickling this with plain pickle would call open(path, 'w')."""

    def __reduce__(self) -> tuple[Any, ...]:
        return (open, ("/tmp/int2planner-corpus-pwned", "w"))


def _nested(depth: int) -> Any:
    x: Any = 1
    for _ in range(depth):
        x = [x]
    return x


# raw pickles (protocol 2 text opcodes, so that the bytes read as what they do)
_BYTEARRAY_8GB = b"\x80\x02cbuiltins\nbytearray\n\x8a\x05\x00\x00\x00\x00\x02\x85R."
_LIST_RANGE_1E9 = b"\x80\x02cbuiltins\nlist\n(cbuiltins\nrange\n(J\x00\xca\x9a;tRtR."
_OBJECT_ARRAY_1E9 = (
    b"\x80\x02cnumpy.core.multiarray\n_reconstruct\ncnumpy\nndarray\nK\x00\x85U\x01b\x87R"
    b"(K\x01J\x00\xca\x9a;\x85cnumpy\ndtype\nU\x02O8K\x00K\x01\x87R(K\x03U\x01|NNNJ\xff\xff\xff\xff"
    b"J\xff\xff\xff\xffK?tb\x89]K\x01atb."
)
_RECONSTRUCT_1GB = (
    b"\x80\x02cnumpy.core.multiarray\n_reconstruct\ncnumpy\nndarray\n(J\x00\xca\x9a;tU\x01b\x87R."
)
_BINBYTES8_8GB = b"\x80\x04\x8e" + struct.pack("<Q", 8 << 30) + b"abc"
_OS_SYSTEM = b"cos\nsystem\n(S'echo pwned'\ntR."
_NUMPY_LOAD = b"\x80\x02cnumpy\nload\n(S'x.npy'\ntR."
_DEFAULTDICT_EVAL = b"\x80\x02ccollections\ndefaultdict\ncbuiltins\neval\n\x85R."
_DEFAULTDICT_DTYPE = b"\x80\x02ccollections\ndefaultdict\ncnumpy\ndtype\n\x85R."
_INT_CALLED = b"\x80\x02cbuiltins\nint\n(S'12'\ntR."
_NOT_UTF8 = b"\x80\x04}\x94X\x02\x00\x00\x00\xff\xfe\x94K\x01s."  # a dict key of invalid UTF-8


def _scenarionet_cases() -> list[Case]:
    C = partial(Case, "scenarionet")
    good = pickle.dumps(sn_scenario(), protocol=4)
    n = SN_STEPS
    nan, inf = float("nan"), float("inf")
    return [
        C("empty-file", "a file of 0 bytes", "not a readable pickle (EOFError", _sn_file(b"")),
        C(
            "truncated",
            "the pickle cut at half its length",
            "not a readable pickle",
            _sn_file(good[: len(good) // 2]),
        ),
        C(
            "protocol-byte-flipped",
            "the protocol byte set to 7",
            "unsupported pickle protocol",
            _sn_file(_flip(good, 1, 0x03)),
        ),
        C(
            "text-file",
            "a text file named .pkl",
            "not a readable pickle",
            _sn_file(b"# notes\nnot a pickle\n"),
        ),
        C(
            "top-level-list",
            "a pickled list instead of a dict",
            "expected a dict",
            _sn_file(pickle.dumps([1, 2])),
        ),
        C(
            "global-os-system",
            "a pickle calling os.system",
            "disallowed global os.system",
            _sn_file(_OS_SYSTEM),
        ),
        C(
            "global-io-open",
            "a metadata value whose reduce calls open()",
            "disallowed global io.open",
            _sn(_set("metadata/x", _CreatesFile())),
        ),
        C(
            "global-numpy-load",
            "a pickle calling numpy.load",
            "disallowed global numpy.load",
            _sn_file(_NUMPY_LOAD),
        ),
        C(
            "defaultdict-eval",
            "a defaultdict whose factory is eval",
            "disallowed global builtins.eval",
            _sn_file(_DEFAULTDICT_EVAL),
        ),
        C(
            "defaultdict-dtype",
            "a defaultdict whose factory is numpy.dtype",
            "is not a builtin type",
            _sn_file(_DEFAULTDICT_DTYPE),
        ),
        C(
            "int-called",
            "builtins.int called (admitted only as a factory)",
            "builtins.int may not be called",
            _sn_file(_INT_CALLED),
        ),
        C(
            "bytearray-8gb",
            "bytearray(8 GiB) in 30 bytes",
            "bytearray() would allocate 8589934592 bytes",
            _sn_file(_BYTEARRAY_8GB),
        ),
        C("list-range-1e9", "list(range(10**9))", "range() would allocate", _sn_file(_LIST_RANGE_1E9)),
        C(
            "object-array-1e9",
            "an object array of shape (10**9,) with one element",
            "object array data does not match its shape",
            _sn_file(_OBJECT_ARRAY_1E9),
        ),
        C(
            "reconstruct-1gb",
            "_reconstruct asked for a 1 GB array",
            "_reconstruct() would allocate 1000000000 bytes",
            _sn_file(_RECONSTRUCT_1GB),
        ),
        C(
            "binbytes-8gb",
            "a BINBYTES8 of 8 GiB in a 15-byte file",
            "not a readable pickle",
            _sn_file(_BINBYTES8_8GB),
        ),
        C(
            "key-not-utf8",
            "a dict key that is not UTF-8",
            "not a readable pickle (UnicodeDecodeError",
            _sn_file(_NOT_UTF8),
        ),
        C(
            "id-surrogate",
            "the scenario id is a lone surrogate",
            "id: '\\ud800' is not valid text",
            _sn(_set("id", "\ud800")),
        ),
        C(
            "too-deep",
            "a metadata value nested 300 lists deep",
            "nested deeper than 100 levels",
            _sn(_set("metadata/deep", _nested(300))),
        ),
        C("no-metadata", "metadata missing", "no 'metadata'", _sn(_drop("metadata"))),
        C(
            "metadata-list",
            "metadata is a list",
            "metadata: a list, expected a dict",
            _sn(_set("metadata", [1])),
        ),
        C(
            "map-features-list",
            "map_features is a list",
            "map_features: a list, expected a dict",
            _sn(_set("map_features", [1, 2])),
        ),
        C("tracks-list", "tracks is a list", "tracks: a list, expected a dict", _sn(_set("tracks", []))),
        C("no-sdc-id", "metadata sdc_id missing", "no metadata 'sdc_id'", _sn(_drop("metadata/sdc_id"))),
        C(
            "no-ego-track",
            "sdc_id names no track",
            "metadata sdc_id 'av' is not a track",
            _sn(_set("metadata/sdc_id", "av")),
        ),
        C(
            "zero-tracks",
            "an empty tracks dict",
            "metadata sdc_id 'ego' is not a track",
            _sn(_set("tracks", {})),
        ),
        C(
            "length-text",
            "length is the text '201'",
            "length: a str, expected an integer",
            _sn(_set("length", "201")),
        ),
        C(
            "length-huge",
            "length is 10**12",
            "length: 1000000000000, expected 2 to 100000",
            _sn(_set("length", 10**12)),
        ),
        C(
            "constant-timestamps",
            "every metadata ts stamp is 0",
            "timestamps not strictly increasing at index 1",
            _sn(_set("metadata/ts", np.zeros(n))),
        ),
        C(
            "decreasing-timestamps",
            "metadata ts runs backwards",
            "timestamps not strictly increasing at index 1",
            _sn(_set("metadata/ts", -0.1 * np.arange(n))),
        ),
        C(
            "timestamps-text",
            "metadata ts holds strings",
            "metadata ts: values of type <U",
            _sn(_set("metadata/ts", [str(k) for k in range(n)])),
        ),
        C(
            "timestamps-short",
            "200 stamps for 201 steps",
            "metadata ts: shape (200,), expected (201,)",
            _sn(_set("metadata/ts", 0.1 * np.arange(n - 1))),
        ),
        C(
            "timestamps-nan",
            "a NaN stamp",
            "metadata ts: NaN at index 7",
            _sn(_set("metadata/ts", np.where(np.arange(n) == 7, nan, 0.1 * np.arange(n)))),
        ),
        C(
            "sample-rate-negative",
            "no ts and sample_rate -1",
            "sample_rate: -1",
            _sn(lambda d: d["metadata"].update(ts=None, sample_rate=-1.0)),
        ),
        C(
            "coordinate-unknown",
            "an unsupported coordinate system",
            "coordinate 'left-handed' is not supported",
            _sn(_set("metadata/coordinate", "left-handed")),
        ),
        C(
            "position-1d",
            "the ego position is 1-D",
            "state position: shape (201,), expected (201, 2 or 3)",
            _sn(_set("tracks/ego/state/position", np.zeros(n))),
        ),
        C(
            "position-text",
            "the ego position holds strings",
            "state position: values of type <U",
            _sn(_set("tracks/ego/state/position", np.full((n, 3), "1.0"))),
        ),
        C(
            "ego-nan",
            "the ego's x is NaN at a valid step",
            "tracks['ego'] state position: NaN at index (12, 0)",
            _sn(_ego_pos(12, nan)),
        ),
        C("ego-inf", "the ego's x is inf", "state position: inf at index (3, 0)", _sn(_ego_pos(3, inf))),
        C("ego-1e300", "the ego's x is 1e300", "beyond ±1e+08 m", _sn(_ego_pos(50, 1e300))),
        C(
            "no-heading",
            "the ego state has no heading",
            "no tracks['ego'] state 'heading'",
            _sn(_drop("tracks/ego/state/heading")),
        ),
        C(
            "velocity-huge",
            "the ego velocity is 1e300",
            "state velocity: 1e+300",
            _sn(_set("tracks/ego/state/velocity", np.full((n, 2), 1e300))),
        ),
        C(
            "valid-short",
            "valid has 10 entries",
            "state valid: shape (10,), expected (201)",
            _sn(_set("tracks/ego/state/valid", np.ones(10))),
        ),
        C(
            "state-list",
            "a track's state is a list",
            "tracks['ped'] state: a list, expected a dict",
            _sn(_set("tracks/ped/state", [1, 2])),
        ),
        C(
            "ego-never-valid",
            "the ego is invalid at every step",
            "valid for at most 0 consecutive",
            _sn(_set("tracks/ego/state/valid", np.zeros(n, bool))),
        ),
        C(
            "polyline-1d",
            "a lane polyline is 1-D",
            "map_features['100'] polyline: shape (25,), expected (any, 2 or 3)",
            _sn(_set("map_features/100/polyline", np.arange(25.0))),
        ),
        C(
            "polyline-text",
            "a lane polyline holds strings",
            "map_features['101'] polyline: values of type",
            _sn(_set("map_features/101/polyline", [["a", "b"]] * 3)),
        ),
        C(
            "polyline-nan",
            "a lane point is NaN",
            "map_features['102'] polyline: NaN",
            _sn(lambda d: d["map_features"]["102"]["polyline"].__setitem__((4, 1), nan)),
        ),
        C(
            "feature-list",
            "a map feature is a list",
            "map_features['300']: a list, expected a dict",
            _sn(_set("map_features/300", [0])),
        ),
        C(
            "no-lanes",
            "map_features is empty",
            "no lane with at least 2 distinct points",
            _sn(_set("map_features", {})),
        ),
        C(
            "speed-limit-text",
            "speed_limit_kmh is text",
            "speed_limit_kmh: a str, expected a number",
            _sn(_set("map_features/100/speed_limit_kmh", "fast")),
        ),
        C(
            "boundary-index-text",
            "a boundary reference's lane_start_index is 'abc'",
            "left_boundaries[0] lane_start_index: 'abc'",
            _sn(
                lambda d: d["map_features"]["102"].update(
                    polygon=None, left_boundaries=[{"boundary_feature_id": "200", "lane_start_index": "abc"}]
                )
            ),
        ),
        C(
            "lights-list",
            "dynamic_map_states is a list",
            "dynamic_map_states: a list, expected a dict",
            _sn(_set("dynamic_map_states", [1])),
        ),
        C(
            "light-state-number",
            "a light's object_state is a number",
            "object_state: a int, expected a list",
            _sn(_set("dynamic_map_states/101/state/object_state", 3)),
        ),
    ]


# =============================================================================================
# Argoverse 2: a valid forecasting scenario and sensor log


AV2_ID = "00000000-0000-4000-8000-00000000c0de"
AV2_STEPS = 110
AV2_T0_NS = 315986559459579000


def av2_map(lane_x: tuple[float, float, float] = (0.0, 60.0, 120.0)) -> dict[str, Any]:
    """A valid AV2 vector map: two lane segments in a row along y = 0, a crossing, a drivable area."""

    def pts(xs: list[float], y: float) -> list[dict[str, float]]:
        return [{"x": float(x), "y": y, "z": 0.0} for x in xs]

    a, b, c = lane_x
    lanes = {}
    for lid, (x0, x1), succ, pred in ((1, (a, b), [2], []), (2, (b, c), [], [1])):
        xs = list(np.linspace(x0, x1, 7))
        lanes[str(lid)] = {
            "id": lid,
            "is_intersection": False,
            "lane_type": "VEHICLE",
            "left_lane_boundary": pts(xs, 1.75),
            "right_lane_boundary": pts(xs, -1.75),
            "centerline": pts(xs, 0.0),
            "left_lane_mark_type": "SOLID_WHITE",
            "right_lane_mark_type": "SOLID_WHITE",
            "left_neighbor_id": None,
            "right_neighbor_id": None,
            "predecessors": pred,
            "successors": succ,
        }
    return {
        "lane_segments": lanes,
        "pedestrian_crossings": {"10": {"id": 10, "edge1": pts([60, 60], -3.0), "edge2": pts([63, 63], 3.0)}},
        "drivable_areas": {
            "20": {
                "id": 20,
                "area_boundary": [{"x": x, "y": y, "z": 0.0} for x, y in [(a, -5), (c, -5), (c, 5), (a, 5)]],
            }
        },
    }


def av2_forecast_columns(sid: str = AV2_ID) -> dict[str, list[Any]]:
    """Columns of a valid scenario parquet: the AV over 110 steps, a pedestrian over 30."""
    n = AV2_STEPS
    cols: dict[str, list[Any]] = {k: [] for k in _AV2_TYPES}
    for tid, kind, steps, x0, speed in (
        ("AV", "vehicle", range(n), 5.0, 8.0),
        ("p1", "pedestrian", range(30), 70.0, 0.0),
    ):
        for k in steps:
            row = {
                "observed": k < 50,
                "track_id": tid,
                "object_type": kind,
                "object_category": 1 if tid == "AV" else 2,
                "timestep": k,
                "position_x": x0 + speed * 0.1 * k,
                "position_y": 0.0 if tid == "AV" else 4.0,
                "heading": 0.0,
                "velocity_x": speed,
                "velocity_y": 0.0,
                "scenario_id": sid,
                "start_timestamp": float(AV2_T0_NS),
                "end_timestamp": float(AV2_T0_NS + (n - 1) * 100_000_000),
                "num_timestamps": n,
                "focal_track_id": "AV",
                "city": "corpus",
            }
            for key, v in row.items():
                cols[key].append(v)
    return cols


_AV2_TYPES = {
    "observed": "bool",
    "track_id": "string",
    "object_type": "string",
    "object_category": "int64",
    "timestep": "int64",
    "position_x": "float64",
    "position_y": "float64",
    "heading": "float64",
    "velocity_x": "float64",
    "velocity_y": "float64",
    "scenario_id": "string",
    "start_timestamp": "float64",
    "end_timestamp": "float64",
    "num_timestamps": "int64",
    "focal_track_id": "string",
    "city": "string",
}


def _table(cols: dict[str, list[Any]], types: dict[str, str]):
    import pyarrow as pa

    return pa.table({k: pa.array(v, type=types.get(k)) for k, v in cols.items()})


def write_av2_forecast(
    folder: Path,
    cols: dict[str, list[Any]] | None = None,
    types: dict[str, str] | None = None,
    map_json: Any = None,
    map_text: bytes | None = None,
    sid: str = AV2_ID,
) -> Path:
    """A forecasting folder ``folder/<sid>`` (parquet + map); returns it."""
    import pyarrow.parquet as pq

    d = folder / sid
    d.mkdir(parents=True, exist_ok=True)
    cols = av2_forecast_columns(sid) if cols is None else cols
    pq.write_table(_table(cols, {**_AV2_TYPES, **(types or {})}), d / f"scenario_{sid}.parquet")
    if map_text is None:
        map_text = json.dumps(av2_map() if map_json is None else map_json).encode()
    (d / f"log_map_archive_{sid}.json").write_bytes(map_text)
    return d


def good_av2(folder: Path, sid: str = "00000000-0000-4000-8000-00000000900d") -> str:
    """A valid forecasting folder under ``folder``; returns its scenario id."""
    write_av2_forecast(folder, sid=sid)
    return sid


SENSOR_ID = "00000000-0000-4000-8000-0000005e4507"
SENSOR_STEPS = 120


def sensor_columns() -> tuple[dict[str, list[Any]], dict[str, list[Any]]]:
    """(annotations, ego poses) of a valid 12 s sensor log: a car 10 m ahead of the ego at every
    sweep, a pedestrian for 60 sweeps; the ego drives along x at 8 m/s."""
    ann: dict[str, list[Any]] = {k: [] for k in _ANN_TYPES}
    poses: dict[str, list[Any]] = {k: [] for k in _POSE_TYPES}
    for k in range(SENSOR_STEPS):
        ts = AV2_T0_NS + k * 100_000_000
        for uuid, cat, x, y, size, steps in (
            ("car-1", "REGULAR_VEHICLE", 10.0, 0.0, (4.5, 2.0), SENSOR_STEPS),
            ("ped-1", "PEDESTRIAN", 5.0, 4.0, (0.6, 0.6), 60),
        ):
            if k >= steps:
                continue
            row = {
                "timestamp_ns": ts,
                "track_uuid": uuid,
                "category": cat,
                "length_m": size[0],
                "width_m": size[1],
            }
            row |= {
                "height_m": 1.5,
                "qw": 1.0,
                "qx": 0.0,
                "qy": 0.0,
                "qz": 0.0,
                "tx_m": x,
                "ty_m": y,
                "tz_m": 0.0,
            }
            row["num_interior_pts"] = 10
            for key, v in row.items():
                ann[key].append(v)
        pose = {
            "timestamp_ns": ts,
            "qw": 1.0,
            "qx": 0.0,
            "qy": 0.0,
            "qz": 0.0,
            "tx_m": 5.0 + 0.8 * k,
            "ty_m": 0.0,
            "tz_m": 0.0,
        }
        for key, v in pose.items():
            poses[key].append(v)
    return ann, poses


_ANN_TYPES = {
    "timestamp_ns": "int64",
    "track_uuid": "string",
    "category": "string",
    "length_m": "float64",
    "width_m": "float64",
    "height_m": "float64",
    "qw": "float64",
    "qx": "float64",
    "qy": "float64",
    "qz": "float64",
    "tx_m": "float64",
    "ty_m": "float64",
    "tz_m": "float64",
    "num_interior_pts": "int64",
}
_POSE_TYPES = {k: _ANN_TYPES[k] for k in ("timestamp_ns", "qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m")}


def write_av2_sensor(
    folder: Path,
    ann: dict[str, list[Any]] | None = None,
    poses: dict[str, list[Any]] | None = None,
    ann_types: dict[str, str] | None = None,
    map_json: Any = None,
    with_poses: bool = True,
    with_map: bool = True,
) -> Path:
    """A sensor-log folder ``folder/<SENSOR_ID>``; returns it."""
    import pyarrow.feather as feather

    d = folder / SENSOR_ID
    (d / "map").mkdir(parents=True, exist_ok=True)
    a0, p0 = sensor_columns()
    feather.write_feather(
        _table(a0 if ann is None else ann, {**_ANN_TYPES, **(ann_types or {})}), d / "annotations.feather"
    )
    if with_poses:
        feather.write_feather(
            _table(p0 if poses is None else poses, _POSE_TYPES), d / "city_SE3_egovehicle.feather"
        )
    if with_map:
        text = json.dumps(av2_map() if map_json is None else map_json)
        (d / "map" / f"log_map_archive_{SENSOR_ID}____CORPUS_city_1.json").write_text(text)
    return d


def _fc(
    change: Callable[[dict[str, list[Any]]], Any] | None = None,
    types: dict[str, str] | None = None,
    names: str = "parquet",
    src: str = "folder",
    **kw: Any,
) -> Callable[[Path], tuple[Path, Path]]:
    """A forecasting folder with ``change`` applied to its columns; the error names the parquet
    (``names='parquet'``), the map JSON (``'map'``) or the folder (``'folder'``)."""

    def build(folder: Path) -> tuple[Path, Path]:
        cols = av2_forecast_columns()
        if change is not None:
            cols = change(cols) or cols
        d = write_av2_forecast(folder, cols=cols, types=types, **kw)
        parquet = d / f"scenario_{AV2_ID}.parquet"
        named = {"parquet": parquet, "map": d / f"log_map_archive_{AV2_ID}.json", "folder": d}[names]
        return (parquet if src == "parquet" else d), named

    return build


def _col(name: str, values: Callable[[list[Any]], list[Any]]) -> Callable[[dict[str, list[Any]]], None]:
    def change(cols: dict[str, list[Any]]) -> None:
        cols[name] = values(cols[name])

    return change


def _at(row: int, value: Any) -> Callable[[list[Any]], list[Any]]:
    return lambda v: [value if i == row else x for i, x in enumerate(v)]


def _av_only(steps: int) -> Callable[[dict[str, list[Any]]], dict[str, list[Any]]]:
    """Keep the AV's first ``steps`` rows only (and the pedestrian)."""

    def change(cols: dict[str, list[Any]]) -> dict[str, list[Any]]:
        keep = [
            i for i, (t, k) in enumerate(zip(cols["track_id"], cols["timestep"])) if t != "AV" or k < steps
        ]
        return {c: [v[i] for i in keep] for c, v in cols.items()}

    return change


def _map_change(change: Callable[[dict[str, Any]], Any]) -> dict[str, Any]:
    m = av2_map()
    change(m)
    return m


def _sensor(
    ann: Callable[[dict[str, list[Any]]], Any] | None = None,
    poses: Callable[[dict[str, list[Any]]], Any] | None = None,
    names: str = "annotations",
    **kw: Any,
) -> Callable[[Path], tuple[Path, Path]]:
    def build(folder: Path) -> tuple[Path, Path]:
        a, p = sensor_columns()
        if ann is not None:
            a = ann(a) or a
        if poses is not None:
            p = poses(p) or p
        d = write_av2_sensor(folder, ann=a, poses=p, **kw)
        named = {
            "annotations": d / "annotations.feather",
            "poses": d / "city_SE3_egovehicle.feather",
            "folder": d,
        }
        return d, named.get(names, d / "map")

    return build


def _file(data: bytes, name: str) -> Callable[[Path], tuple[Path, Path]]:
    """A forecasting folder whose ``name`` file is replaced by ``data``."""

    def build(folder: Path) -> tuple[Path, Path]:
        d = write_av2_forecast(folder)
        path = d / name.format(id=AV2_ID)
        path.write_bytes(data(path.read_bytes()) if callable(data) else data)
        return d, path

    return build


def _extra_map(folder: Path) -> tuple[Path, Path]:
    d = write_av2_forecast(folder)
    (d / "log_map_archive_second.json").write_text(json.dumps(av2_map()))
    return d, d


def _no_map(folder: Path) -> tuple[Path, Path]:
    d = write_av2_forecast(folder)
    (d / f"log_map_archive_{AV2_ID}.json").unlink()
    return d, d


def _stray_file(folder: Path) -> tuple[Path, Path]:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "notes.txt"
    path.write_text("not an AV2 file\n")
    return path, path


def _binary_ids(cols: dict[str, list[Any]]) -> None:
    cols["track_id"] = [b"\xff\xfe" + t.encode() for t in cols["track_id"]]


def _av2_cases() -> list[Case]:
    C = partial(Case, "av2")
    nan, inf = float("nan"), float("inf")
    pq_name = "scenario_{id}.parquet"
    map_name = "log_map_archive_{id}.json"
    lane1 = lambda m: m["lane_segments"]["1"]  # noqa: E731
    return [
        # forecasting parquet: the file
        C(
            "parquet-empty-file",
            "scenario parquet of 0 bytes",
            "not a readable parquet file",
            _file(b"", pq_name),
        ),
        C(
            "parquet-truncated",
            "scenario parquet cut at half",
            "not a readable parquet file",
            _file(lambda b: b[: len(b) // 2], pq_name),
        ),
        C(
            "parquet-magic-flipped",
            "the footer magic PAR1 -> PAR3",
            "not a readable parquet file",
            _file(lambda b: b[:-1] + b"3", pq_name),
        ),
        C(
            "parquet-is-text",
            "a CSV named scenario_*.parquet",
            "not a readable parquet file",
            _file(b"track_id,timestep\nAV,0\n", pq_name),
        ),
        # forecasting parquet: columns
        C(
            "position-x-text",
            "position_x holds text",
            "column position_x: string values, expected numbers",
            _fc(_col("position_x", lambda v: [str(x) for x in v]), types={"position_x": "string"}),
        ),
        C(
            "missing-heading",
            "no heading column",
            "missing column(s) heading",
            _fc(lambda c: c.pop("heading") and None),
        ),
        C(
            "timestep-float",
            "timestep as floats",
            "column timestep: double values, expected integers",
            _fc(_col("timestep", lambda v: [float(x) for x in v]), types={"timestep": "float64"}),
        ),
        C(
            "observed-int",
            "observed as integers",
            "column observed: int64 values, expected booleans",
            _fc(_col("observed", lambda v: [int(x) for x in v]), types={"observed": "int64"}),
        ),
        C(
            "track-id-null",
            "a null track_id",
            "column track_id: empty (null) at row 3",
            _fc(_col("track_id", _at(3, None))),
        ),
        C(
            "track-id-not-utf8",
            "track ids as non-UTF-8 bytes",
            "column track_id: binary values, expected text",
            _fc(_binary_ids, types={"track_id": "binary"}),
        ),
        C(
            "av-position-nan",
            "the AV's position_x is NaN",
            "column position_x: NaN at index 5",
            _fc(_col("position_x", _at(5, nan))),
        ),
        C(
            "av-velocity-inf",
            "the AV's velocity_x is inf",
            "column velocity_x: inf at index 2",
            _fc(_col("velocity_x", _at(2, inf))),
        ),
        C(
            "av-position-1e300",
            "the AV's position_y is 1e300",
            "column position_y: 1e+300, beyond",
            _fc(_col("position_y", _at(9, 1e300))),
        ),
        C(
            "heading-nan",
            "a NaN heading",
            "column heading: NaN at index 0",
            _fc(_col("heading", _at(0, nan))),
        ),
        C(
            "timestep-out-of-range",
            "a timestep of 200 (of 110)",
            "column timestep: 200 at row 4, outside [0, 110)",
            _fc(_col("timestep", _at(4, 200))),
        ),
        C(
            "timestep-negative",
            "a timestep of -1",
            "column timestep: -1 at row 0",
            _fc(_col("timestep", _at(0, -1))),
        ),
        C(
            "num-timestamps-huge",
            "num_timestamps 10**12",
            "column num_timestamps: 1000000000000, expected 2 to 100000",
            _fc(_col("num_timestamps", lambda v: [10**12] * len(v))),
        ),
        C(
            "num-timestamps-one",
            "num_timestamps 1",
            "column num_timestamps: 1, expected 2",
            _fc(_col("num_timestamps", lambda v: [1] * len(v))),
        ),
        C(
            "constant-timestamps",
            "end_timestamp equal to start_timestamp",
            "timestamps not strictly increasing",
            _fc(_col("end_timestamp", lambda v: [float(AV2_T0_NS)] * len(v))),
        ),
        C(
            "decreasing-timestamps",
            "end_timestamp before start_timestamp",
            "is not after start_timestamp",
            _fc(_col("end_timestamp", lambda v: [float(AV2_T0_NS - 10**9)] * len(v))),
        ),
        C(
            "timestamps-spread",
            "11 s of stamps stretched to 11 days",
            "timestamps jump by",
            _fc(_col("end_timestamp", lambda v: [x + 1e15 for x in v])),
        ),
        C(
            "no-av-track",
            "no AV track (no ego)",
            "no 'AV' track",
            _fc(_col("track_id", lambda v: ["AV0" if t == "AV" else t for t in v])),
        ),
        C(
            "zero-rows",
            "a parquet with the columns but no rows",
            "no rows",
            _fc(lambda c: {k: [] for k in c}),
        ),
        C(
            "unknown-object-type",
            "an object_type 'spaceship'",
            "column object_type: unknown value 'spaceship'",
            _fc(_col("object_type", _at(0, "spaceship"))),
        ),
        C(
            "object-category-7",
            "an object_category of 7",
            "column object_category: 7 at row 1",
            _fc(_col("object_category", _at(1, 7))),
        ),
        C(
            "duplicate-row",
            "the AV logged twice at timestep 0",
            "a track has two rows for one timestep",
            _fc(_col("timestep", _at(1, 0))),
        ),
        C(
            "av-too-short",
            "the AV logged for 40 steps only",
            "valid for at most 40 consecutive",
            _fc(_av_only(40), names="folder"),
        ),
        C(
            "file-not-av2",
            "convert av2 FILE on a stray text file",
            "not an AV2 input",
            _stray_file,
            in_folder=False,
        ),
        C(
            "file-parquet-bad",
            "convert av2 FILE on a parquet with position_x text",
            "column position_x",
            _fc(
                _col("position_x", lambda v: [str(x) for x in v]),
                types={"position_x": "string"},
                src="parquet",
            ),
            in_folder=False,
        ),
        # forecasting map
        C(
            "no-map",
            "the folder has no log_map_archive_*.json",
            "expected one log_map_archive_*.json, found 0",
            _no_map,
        ),
        C(
            "two-maps",
            "the folder has two map files",
            "expected one log_map_archive_*.json, found 2",
            _extra_map,
        ),
        C(
            "map-truncated",
            "map JSON cut at half",
            "unreadable AV2 map (JSONDecodeError",
            _file(lambda b: b[: len(b) // 2], map_name),
        ),
        C(
            "map-not-utf8",
            "map JSON with a 0xff byte",
            "unreadable AV2 map (UnicodeDecodeError",
            _file(lambda b: b"\xff" + b, map_name),
        ),
        C("map-json-list", "map JSON is a list", "unreadable AV2 map (TypeError", _file(b"[1, 2]", map_name)),
        C(
            "map-no-lanes-key",
            "map JSON without lane_segments",
            "unreadable AV2 map (KeyError: 'lane_segments')",
            _fc(map_json=_map_change(lambda m: m.pop("lane_segments")), names="map"),
        ),
        C(
            "map-lane-type",
            "a lane_type 'HOVERCRAFT'",
            "unreadable AV2 map (ValueError",
            _fc(map_json=_map_change(lambda m: lane1(m).update(lane_type="HOVERCRAFT")), names="map"),
        ),
        C(
            "map-boundary-nan",
            "a lane boundary point x = NaN",
            "lane_segments[1] left_lane_boundary: NaN",
            _fc(map_json=_map_change(lambda m: lane1(m)["left_lane_boundary"][2].update(x=nan)), names="map"),
        ),
        C(
            "map-boundary-text",
            "a lane boundary point x = 'abc'",
            "left_lane_boundary: values of type",
            _fc(
                map_json=_map_change(lambda m: lane1(m)["left_lane_boundary"][2].update(x="abc")), names="map"
            ),
        ),
        C(
            "map-boundary-one-point",
            "a right boundary of one point",
            "right_lane_boundary: 1 point(s), expected at least 2",
            _fc(
                map_json=_map_change(
                    lambda m: lane1(m).update(right_lane_boundary=lane1(m)["right_lane_boundary"][:1])
                ),
                names="map",
            ),
        ),
        C(
            "map-successors-int",
            "successors is a number",
            "successors: a int, expected a list",
            _fc(map_json=_map_change(lambda m: lane1(m).update(successors=2)), names="map"),
        ),
        C(
            "map-crossing-3-points",
            "a crossing edge of 3 points",
            "pedestrian_crossings[10] edge1: 3 point(s), expected 2",
            _fc(
                map_json=_map_change(
                    lambda m: m["pedestrian_crossings"]["10"]["edge1"].append({"x": 61.0, "y": 0.0, "z": 0.0})
                ),
                names="map",
            ),
        ),
        # sensor log
        C(
            "annotations-truncated",
            "annotations.feather cut at half",
            "not a readable feather file",
            lambda f: _truncate_sensor(f, "annotations.feather"),
        ),
        C(
            "annotations-missing-qw",
            "no qw column",
            "missing column(s) qw",
            _sensor(ann=lambda a: a.pop("qw") and None),
        ),
        C(
            "annotations-tx-nan",
            "a cuboid tx_m is NaN",
            "annotations.feather: column tx_m: NaN at index 7",
            _sensor(ann=_col("tx_m", _at(7, nan))),
        ),
        C(
            "annotations-zero-quaternion",
            "a cuboid rotation of all zeros",
            "quaternion of norm 0 at row 3",
            _sensor(ann=lambda a: a["qw"].__setitem__(3, 0.0)),
        ),
        C(
            "annotations-length-text",
            "length_m holds text",
            "column length_m: string values, expected numbers",
            _sensor(ann=_col("length_m", lambda v: [str(x) for x in v]), ann_types={"length_m": "string"}),
        ),
        C(
            "annotations-empty",
            "annotations.feather with no rows",
            "no annotations",
            _sensor(ann=lambda a: {k: [] for k in a}),
        ),
        C(
            "annotations-one-sweep",
            "every cuboid at one timestamp",
            "1 time stamp(s), expected 2",
            _sensor(ann=_col("timestamp_ns", lambda v: [AV2_T0_NS] * len(v))),
        ),
        C(
            "annotations-gap",
            "a sweep 1000 s after the others",
            "timestamps jump by 1000",
            _sensor(
                ann=_col("timestamp_ns", lambda v: [*v[:-1], v[-1] + 10**12]),
                poses=_col("timestamp_ns", lambda v: [*v[:-1], v[-1] + 10**12]),
            ),
        ),
        C(
            "poses-missing",
            "no city_SE3_egovehicle.feather",
            "no city_SE3_egovehicle.feather",
            _sensor(names="folder", with_poses=False),
        ),
        C(
            "poses-1e300",
            "an ego pose tx_m of 1e300",
            "city_SE3_egovehicle.feather: column tx_m: 1e+300",
            _sensor(poses=_col("tx_m", _at(11, 1e300)), names="poses"),
        ),
        C(
            "poses-missing-sweep",
            "no ego pose at the first sweep",
            "no ego pose at annotation timestamp",
            _sensor(poses=lambda p: {k: v[1:] for k, v in p.items()}, names="poses"),
        ),
        C(
            "sensor-no-map",
            "a sensor log without its map",
            "expected one log_map_archive_*.json, found 0",
            _sensor(names="map", with_map=False),
        ),
    ]


def _truncate_sensor(folder: Path, name: str) -> tuple[Path, Path]:
    d = write_av2_sensor(folder)
    data = (d / name).read_bytes()
    (d / name).write_bytes(data[: len(data) // 2])
    return d, d / name


GOOD: dict[str, Callable[[Path], str]] = {
    "waymo": good_waymo,
    "scenarionet": good_scenarionet,
    "av2": good_av2,
}


def all_cases() -> list[Case]:
    """Every case, Waymo first, then AV2, then ScenarioNet."""
    return [*_waymo_cases(), *_av2_cases(), *_scenarionet_cases()]


def table(cases: list[Case]) -> str:
    """The corpus as Markdown tables, one section per reader (docs/robustness.md)."""
    titles = {
        "waymo": "Waymo (TFRecord of Scenario protos)",
        "av2": "Argoverse 2",
        "scenarionet": "ScenarioNet",
    }
    out = []
    for reader, title in titles.items():
        rows = [c for c in cases if c.reader == reader]
        out += [
            f"### {title}: {len(rows)} cases",
            "",
            "| case | what is malformed | expected outcome |",
            "|---|---|---|",
        ]
        for c in rows:
            folder = "; in a folder: exit 0, skipped with this reason" if c.in_folder else ""
            expect = c.expect.replace("|", "\\|")
            out.append(f"| `{c.name}` | {c.what} | exit 2, one line: `{expect}`{folder} |")
        out.append("")
    return "\n".join(out)


def main(argv: list[str]) -> int:
    if argv == ["--table"]:
        import malformed_networks
        import malformed_store_corpus

        print(table(all_cases()))
        print(malformed_networks.table(malformed_networks.all_cases()))
        print(malformed_store_corpus.table(malformed_store_corpus.all_cases()))
        return 0
    if len(argv) != 1:
        print(__doc__, file=sys.stderr)
        return 2
    root = Path(argv[0])
    for c in all_cases():
        src, _ = c.build(root / c.reader / c.name)
        print(f"{c.id}: {src}")
    import malformed_networks

    for n in malformed_networks.all_cases():
        print(f"sumo-network-{n.name}: {n.build(root / 'sumo-network' / n.name)}")
    import malformed_store_corpus

    malformed_store_corpus.main([str(root / "store")])
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
