"""Hand-made maps and scenarios with obvious geometry, for tests with known answers.

The road map: two parallel eastbound lanes ``A_0`` (right, y = 0) and ``A_1`` (left, y = 3.5)
from x = 0 to 100 m, each followed by a straight connector through a junction (x 100 -> 120) to
``B_0`` / ``B_1`` (x 120 -> 220), plus a left-turn connector from ``A_1`` to a northbound lane
``C_0`` (x = 110, y 13.5 -> 113.5), a right-turn connector from ``A_0`` to a southbound lane
``D_0`` (x = 110, y -10 -> -110), and a crosswalk across ``B`` at x = 130.
"""

from __future__ import annotations

import numpy as np

from int2planner.scenario.containers import AgentTracks, MapData, Ragged, Route, Scenario, TrafficLights
from int2planner.scenario.types import AgentState, AgentType, LaneKind

LANE_W = 3.5


def _line(p0, p1, n=11) -> np.ndarray:
    return np.linspace(np.asarray(p0, float), np.asarray(p1, float), n)


def _arc(center, radius, a0, a1, n=11) -> np.ndarray:
    t = np.linspace(a0, a1, n)
    return np.stack([center[0] + radius * np.cos(t), center[1] + radius * np.sin(t)], axis=1)


def _offset(pts: np.ndarray, d: float) -> np.ndarray:
    seg = np.diff(pts, axis=0)
    seg /= np.linalg.norm(seg, axis=1, keepdims=True)
    nrm = np.stack([-seg[:, 1], seg[:, 0]], 1)
    nn = np.zeros_like(pts)
    nn[:-1] += nrm
    nn[1:] += nrm
    nn /= np.linalg.norm(nn, axis=1, keepdims=True)
    return pts + d * nn


def road_map() -> MapData:
    lanes = {
        "A_0": (_line((0, 0), (100, 0)), LaneKind.LANE),
        "A_1": (_line((0, 3.5), (100, 3.5)), LaneKind.LANE),
        ":J_0": (_line((100, 0), (120, 0), 5), LaneKind.CONNECTOR),
        ":J_1": (_line((100, 3.5), (120, 3.5), 5), LaneKind.CONNECTOR),
        ":J_L": (_arc((100, 13.5), 10.0, -np.pi / 2, 0.0), LaneKind.CONNECTOR),  # left turn
        "B_0": (_line((120, 0), (220, 0)), LaneKind.LANE),
        "B_1": (_line((120, 3.5), (220, 3.5)), LaneKind.LANE),
        ":J_R": (_arc((100, -10.0), 10.0, np.pi / 2, 0.0), LaneKind.CONNECTOR),  # right turn
        "C_0": (_line((110, 13.5), (110, 113.5)), LaneKind.LANE),
        "D_0": (_line((110, -10), (110, -110)), LaneKind.LANE),
        "X_0": (_line((130, -3), (130, 6.5), 3), LaneKind.CROSSWALK),
    }
    ids = list(lanes)
    idx = {k: i for i, k in enumerate(ids)}
    succ = {
        "A_0": [":J_0", ":J_R"],
        "A_1": [":J_1", ":J_L"],
        ":J_0": ["B_0"],
        ":J_1": ["B_1"],
        ":J_L": ["C_0"],
        ":J_R": ["D_0"],
    }
    pred: dict[str, list[str]] = {}
    for a, bs in succ.items():
        for b in bs:
            pred.setdefault(b, []).append(a)
    centers = [lanes[k][0] for k in ids]
    widths = [4.0 if lanes[k][1] == LaneKind.CROSSWALK else LANE_W for k in ids]
    left_nb = np.full(len(ids), -1, np.int32)
    right_nb = np.full(len(ids), -1, np.int32)
    for a, b in (("A_0", "A_1"), ("B_0", "B_1")):
        left_nb[idx[a]] = idx[b]
        right_nb[idx[b]] = idx[a]
    center = Ragged.from_list(centers, np.float64, width=2)
    return MapData(
        map_id="road",
        lane_ids=np.array(ids),
        centerline=center,
        left_boundary=Ragged(
            np.concatenate([_offset(c, w / 2) for c, w in zip(centers, widths)]), center.offsets
        ),
        right_boundary=Ragged(
            np.concatenate([_offset(c, -w / 2) for c, w in zip(centers, widths)]), center.offsets
        ),
        kind=np.array([lanes[k][1] for k in ids], np.int8),
        speed_limit=np.full(len(ids), 13.9, np.float32),
        successors=Ragged.from_list(
            [np.array([idx[s] for s in succ.get(k, [])], np.int32) for k in ids], np.int32
        ),
        predecessors=Ragged.from_list(
            [np.array([idx[s] for s in pred.get(k, [])], np.int32) for k in ids], np.int32
        ),
        left_neighbor=left_nb,
        right_neighbor=right_nb,
    )


def track(xy: np.ndarray, heading: np.ndarray | float | None = None) -> np.ndarray:
    """(T, S) states from positions (T, 2) with velocity by finite differences (10 Hz)."""
    xy = np.asarray(xy, float)
    vel = np.gradient(xy, 0.1, axis=0)
    if heading is None:
        heading = np.arctan2(vel[:, 1], vel[:, 0])
    st = np.zeros((len(xy), len(AgentState)))
    st[:, AgentState.X] = xy[:, 0]
    st[:, AgentState.Y] = xy[:, 1]
    st[:, AgentState.HEADING] = np.broadcast_to(heading, (len(xy),))
    st[:, AgentState.VX] = vel[:, 0]
    st[:, AgentState.VY] = vel[:, 1]
    return st


def straight(x0: float, y: float, speed: float, steps: int = 101, accel: float = 0.0) -> np.ndarray:
    """(T, S) a box driving east along y from x0 (at t = 0) with constant acceleration."""
    t = np.arange(steps) * 0.1
    v = np.maximum(speed + accel * t, 0.0)
    x = x0 + np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * 0.1)])
    st = np.zeros((steps, len(AgentState)))
    st[:, AgentState.X] = x
    st[:, AgentState.Y] = y
    st[:, AgentState.VX] = v
    return st


def scenario(
    ego: np.ndarray,
    others: list[tuple[np.ndarray, AgentType, float, float]] = (),
    primary: list[str] = ("A_0", ":J_0", "B_0"),
    secondary: list[list[str]] = (),
    lights: dict[str, int] | None = None,
    ego_length: float = 4.5,
) -> Scenario:
    """A scenario on :func:`road_map`; ``others`` are (states (T, S), type, length, width)."""
    m = road_map()
    t = ego.shape[0]
    states = np.stack([ego] + [o[0] for o in others])
    lights = lights or {}
    return Scenario(
        scenario_id="hand",
        source="test",
        map=m,
        agents=AgentTracks(
            ids=np.array(["ego"] + [f"a{i}" for i in range(len(others))]),
            types=np.array([AgentType.CAR] + [o[1] for o in others], np.int8),
            length=np.array([ego_length] + [o[2] for o in others], np.float32),
            width=np.array([1.9] + [o[3] for o in others], np.float32),
            states=states,
            valid=np.ones(states.shape[:2], bool),
        ),
        ego_index=0,
        current_index=20,
        route=Route(
            primary=np.array([m.lane_index[x] for x in primary], np.int32),
            secondary=Ragged.from_list(
                [np.array([m.lane_index[x] for x in s], np.int32) for s in secondary], np.int32
            ),
            destination=np.array(m.centerline[m.lane_index[primary[-1]]][-1]),
        ),
        traffic_lights=TrafficLights(
            lane_index=np.array([m.lane_index[k] for k in lights], np.int32),
            states=np.array([[v] * t for v in lights.values()], np.int8).reshape(len(lights), t),
        ),
    )
