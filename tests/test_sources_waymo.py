"""Waymo Open Motion adapter: TFRecord framing and CRCs, the wire decoder, conversion.

Known answers come from two inputs: the real WOMD sample record (values read once from the file
and written down here) and a small Scenario built here with a wire-format *encoder* that shares
no code with the decoder (lanes, boundaries, neighbours, tracks and traffic-light states all
chosen by hand).
"""

from __future__ import annotations

import struct

import numpy as np
import pytest

from int2planner.errors import InputError
from int2planner.scenario.types import AgentType, AreaKind, LaneKind, TrafficLightState
from int2planner.sources import tfrecord, waymo
from int2planner.sources.common import scenarios_from_log
from int2planner.sources.convert import convert_dataset
from int2planner.store import Dataset
from pbwire import _varint, f_bytes, f_double, f_float, f_varint
from realdata import real_path

# ---------------------------------------------------------------------------------------------
# a tiny protobuf encoder (test side only)


def map_point(x: float, y: float) -> bytes:
    return f_double(1, x) + f_double(2, y) + f_double(3, 0.0)


def lane_feature(fid, pts, exits=(), entries=(), left_nb=None, right_bound=None, mph=25.0) -> bytes:
    lane = f_double(1, mph) + f_varint(2, 2)
    lane += b"".join(f_bytes(8, map_point(*p)) for p in pts)
    if entries:
        lane += f_bytes(9, b"".join(_varint(e) for e in entries))  # packed
    for e in exits:
        lane += f_varint(10, e)  # unpacked: both encodings must decode
    if left_nb is not None:
        lane += f_bytes(11, f_varint(1, left_nb) + f_varint(2, 0) + f_varint(3, len(pts) - 1))
    if right_bound is not None:
        lane += f_bytes(14, f_varint(1, 0) + f_varint(2, len(pts) - 1) + f_varint(3, right_bound))
    return f_bytes(8, f_varint(1, fid) + f_bytes(3, lane))


def scenario_bytes(light_lane: int = 101) -> bytes:
    n = 91
    xs = np.linspace(0, 100, 21)
    feats = [
        lane_feature(100, [(x / 2, 0.0) for x in xs], exits=[101], left_nb=102, right_bound=200),
        lane_feature(101, [(50 + x / 2, 0.0) for x in xs], entries=[100]),
        lane_feature(102, [(x / 2, 3.6) for x in xs]),
        # road line 200 at y = -2.0 (the right boundary of lane 100)
        f_bytes(
            8,
            f_varint(1, 200)
            + f_bytes(4, f_varint(1, 2) + b"".join(f_bytes(2, map_point(x / 2, -2.0)) for x in xs)),
        ),
        # crosswalk 300
        f_bytes(
            8,
            f_varint(1, 300)
            + f_bytes(8, b"".join(f_bytes(1, map_point(*p)) for p in [(60, -2), (64, -2), (64, 6), (60, 6)])),
        ),
    ]

    def track(tid, typ, x0, speed, valid_steps, length=4.5, width=2.0):
        st = b""
        for k in range(n):
            ok = k in valid_steps
            s = f_double(2, x0 + speed * 0.1 * k) + f_double(3, 0.0) + f_double(4, 0.0)
            s += f_float(5, length) + f_float(6, width) + f_float(7, 1.5) + f_float(8, 0.0)
            s += f_float(9, speed) + f_float(10, 0.0) + f_varint(11, int(ok))
            st += f_bytes(3, s)
        return f_varint(1, tid) + f_varint(2, typ) + st

    tracks = [track(7, 2, 30.0, 0.0, range(0, 50), 0.6, 0.6), track(5, 1, 5.0, 8.0, range(n))]
    dyn = []
    for k in range(n):
        state = 6 if k < 45 else (5 if k < 60 else 4)  # GO, CAUTION, STOP
        dyn.append(f_bytes(1, f_varint(1, light_lane) + f_varint(2, state)))
    msg = f_bytes(5, b"synthetic01")
    msg += f_bytes(1, b"".join(struct.pack("<d", 0.1 * k) for k in range(n)))
    msg += b"".join(f_bytes(2, t) for t in tracks)
    msg += b"".join(f_bytes(7, d) for d in dyn)
    msg += b"".join(feats)
    msg += f_varint(6, 1) + f_varint(10, 10)
    return msg


# ---------------------------------------------------------------------------------------------
# framing


def test_crc32c_known_value_and_fallback_agree():
    assert tfrecord.crc32c(b"123456789") == 0xE3069283
    assert tfrecord._crc32c_table(b"123456789") == 0xE3069283
    data = bytes(range(256)) * 3
    assert tfrecord._crc32c_table(data) == tfrecord.crc32c(data)


def test_write_then_read_records(tmp_path):
    p = tmp_path / "x.tfrecord"
    tfrecord.write_records(p, [b"a", b"", b"hello" * 100])
    assert list(tfrecord.iter_records(p)) == [b"a", b"", b"hello" * 100]


@pytest.mark.parametrize(
    "corrupt, message",
    [
        (lambda b: b[:-7], "truncated"),
        (lambda b: b[:5], "truncated TFRecord header"),
        (lambda b: b[:20] + bytes([b[20] ^ 0xFF]) + b[21:], "data CRC mismatch"),
        (lambda b: b[:8] + bytes([b[8] ^ 0x01]) + b[9:], "length CRC mismatch"),
        (lambda b: b[:-1] + bytes([b[-1] ^ 0x01]), "data CRC mismatch"),
    ],
    ids=["truncated-payload", "truncated-header", "payload-byte", "length-crc", "data-crc"],
)
def test_bad_framing_raises_input_error_naming_the_file(tmp_path, corrupt, message):
    good = tmp_path / "good.tfrecord"
    tfrecord.write_records(good, [scenario_bytes()])
    bad = tmp_path / "bad.tfrecord"
    bad.write_bytes(corrupt(good.read_bytes()))
    with pytest.raises(InputError, match=message) as e:
        list(waymo.read_file(bad))
    assert str(bad) in str(e.value)


def test_payload_that_is_not_a_scenario(tmp_path):
    p = tmp_path / "junk.tfrecord"
    tfrecord.write_records(p, [b"\x0a\xff\xff\xff\x0f"])  # length-delimited field past the end
    with pytest.raises(InputError, match="record 0 is not a valid Waymo Scenario"):
        list(waymo.read_file(p))


# ---------------------------------------------------------------------------------------------
# synthetic scenario: decoder and conversion known answers


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    p = tmp_path_factory.mktemp("wm") / "synthetic.tfrecord"
    tfrecord.write_records(p, [scenario_bytes()])
    (log,) = list(waymo.read_file(p))
    (s,), _ = scenarios_from_log(log)
    return log, s


def test_synthetic_decode(synthetic):
    log, _ = synthetic
    m = log.map
    assert log.log_id == "synthetic01"
    assert log.agent_ids.tolist() == ["7", "5"] and log.ego_index == 1
    assert log.agent_types.tolist() == [AgentType.PEDESTRIAN, AgentType.CAR]
    assert log.valid[0].sum() == 50 and log.valid[1].all()
    np.testing.assert_allclose(log.states[1, 20, :2], [5.0 + 8.0 * 2.0, 0.0])
    np.testing.assert_allclose(log.length, [0.6, 4.5], rtol=1e-6)
    a, b, c = (m.lane_index[k] for k in ("100", "101", "102"))
    assert m.successors[a].tolist() == [b] and m.predecessors[b].tolist() == [a]
    assert m.left_neighbor[a] == c and m.right_neighbor[a] == -1
    np.testing.assert_allclose(m.speed_limit[a], 25.0 * 0.44704, rtol=1e-6)
    # right boundary of lane 100 from road line 200 (y = -2), left at the default half width
    np.testing.assert_allclose(m.right_boundary[a][:, 1], -2.0, atol=1e-9)
    np.testing.assert_allclose(m.left_boundary[a][:, 1], 1.75, atol=1e-9)
    assert m.kind.tolist() == [LaneKind.LANE] * 3
    assert m.area_kind.tolist() == [AreaKind.CROSSWALK]


def test_synthetic_window_route_and_lights(synthetic):
    _, s = synthetic
    m = s.map
    assert s.agents.num_steps == 91 and s.current_index == 20 and s.num_future == 70
    np.testing.assert_allclose(s.ego_states[s.current_index, :2], [21.0, 0.0])
    assert [m.lane_ids[i] for i in s.route.primary[:2]] == ["100", "101"]
    np.testing.assert_allclose(s.route.destination, [5.0 + 8.0 * 9.0, 0.0], atol=1e-6)
    (lane,) = s.traffic_lights.lane_index.tolist()
    assert m.lane_ids[lane] == "101"
    st = s.traffic_lights.states[0]
    assert st[44] == TrafficLightState.GREEN and st[45] == TrafficLightState.YELLOW
    assert st[60] == TrafficLightState.RED and st[-1] == TrafficLightState.RED
    # the pedestrian is valid at source steps 0..49 only
    assert s.agents.valid[0].sum() == 50
    s.validate()


# ---------------------------------------------------------------------------------------------
# the real WOMD sample


def test_real_record_known_values(tmp_path):
    src = real_path("waymo", "womd_scenario_input.tfrecord")
    (log,) = list(waymo.read_file(src))
    assert log.log_id == "ee519cf571686d19"
    assert log.num_steps == 91 and len(log.agent_ids) == 257
    assert log.ego_index == 256 and log.agent_ids[256] == "2893"
    assert log.map.num_lanes == 114 and int(np.sum(log.map.area_kind == AreaKind.CROSSWALK)) == 4
    report = convert_dataset("waymo", src, tmp_path / "ds")
    assert report.scenarios == 1 and report.converted == 1 and not report.skipped
    ds = Dataset(tmp_path / "ds")
    s = ds.get("ee519cf571686d19")
    assert s.agents.num_steps == 91 and s.current_index == 20
    np.testing.assert_allclose(s.ego_states[20, :2], log.states[256, 20, :2], atol=1e-3)
    assert ds.manifest["conversion"]["future_steps"] == {"70": 1}
    # the ego's logged future lies along its primary route
    from int2planner.scenario.lanegraph import route_polyline

    line = route_polyline(s.map, s.route.primary)
    fut = s.ego_states[20:, :2]
    d = np.min(np.linalg.norm(fut[:, None] - line[None], axis=-1), axis=1)
    assert d.max() < 2.0


@pytest.mark.parametrize("value", [float("nan"), float("inf"), 1e300], ids=["nan", "inf", "1e300"])
def test_real_record_with_a_bad_ego_position_names_the_field(tmp_path, capsys, value):
    """The real record with the ego's x at step 20 patched: exit 2, one line, no warnings."""
    import warnings

    from int2planner.cli import main

    src = real_path("waymo", "womd_scenario_input.tfrecord")
    (payload,) = list(tfrecord.iter_records(src))
    (log,) = list(waymo.read_file(src))
    x = struct.pack("<d", log.states[log.ego_index, 20, 0])
    assert payload.count(x) == 1
    bad = tmp_path / "bad.tfrecord"
    tfrecord.write_records(bad, [payload.replace(x, struct.pack("<d", value))])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a numpy RuntimeWarning would fail the conversion
        assert main(["convert", "waymo", str(bad), "--out", str(tmp_path / "ds")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(bad) in err
    assert f"tracks[{log.ego_index}] (id 2893) states center_x/center_y" in err and "at index (20, 0)" in err
    assert not (tmp_path / "ds").exists()
