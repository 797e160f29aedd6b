"""The SUMO world of one closed-loop episode (libsumo, one simulation per process).

SUMO restarts from the scenario's saved state (:class:`SimRestart`) on the dataset's stored
network. The ego is a SUMO vehicle placed every step with ``moveToXY`` (front bumper, SUMO
angle) under speed mode 0 and lane-change mode 0, so SUMO never moves it by itself. An ego that
a plan took off every lane (or far off the network) leaves SUMO for the rest of the episode:
libsumo 1.28 segfaults when such a vehicle is placed again. From then on the other agents no
longer see it (reactive mode); the metrics still score its boxes against the map and the agents.

- **non-reactive**: the other agents follow their logged states exactly: vehicles are placed with
  ``moveToXY`` (``keepRoute=2``) and their observed states are the logged ones. Persons are
  observed from the log too but left to SUMO's pedestrian model inside SUMO (which replays them
  from the exact restart): ``person.moveToXY`` crashed libsumo 1.28 (a segfault in the next
  ``simulationStep``), and nothing in non-reactive SUMO reacts to a person anyway.
  Vehicles and persons that SUMO has but that are not among the scenario's agents (far from the
  ego, or inserted later) are removed, at the restart and whenever they depart.
- **reactive**: SUMO's car-following, lane-change and pedestrian models drive every other agent,
  and they see the ego; observed states are read from SUMO. Agents that come within
  ``agent_radius_m`` of the ego and are not scenario agents join the world as new rows.

Traffic-light states of the scenario's controlled lanes are read from SUMO in both modes.
"""

from __future__ import annotations

import contextlib
import gzip
import tempfile
from collections import deque
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path

import numpy as np

from int2planner.geometry import wrap_angle
from int2planner.scenario.containers import Scenario
from int2planner.scenario.types import AgentState, AgentType
from int2planner.sources.sumo import tools
from int2planner.sources.sumo.recorder import TL_CODES, VCLASS_TO_TYPE, sumo_options


class Mode(StrEnum):
    NONREACTIVE = "nonreactive"
    REACTIVE = "reactive"


class SumoError(RuntimeError):
    """SUMO failed (the scenario is recorded as failed)."""


def front_from_centre(xy: np.ndarray, heading: float, length: float) -> np.ndarray:
    """(2,) front bumper [m] of a box centred at ``xy`` (SUMO's reference point)."""
    return xy + 0.5 * length * np.array([np.cos(heading), np.sin(heading)])


FRONT_PATH_POINTS = 100  # front-bumper positions kept per vehicle (reactive mode), >= 5 cm apart


def box_from_front_path(path: np.ndarray, length: float) -> tuple[np.ndarray, float]:
    """Box centre (2,) [m] and heading [rad] of a vehicle from its front-bumper path.

    ``path`` (T, 3): x, y [m], heading [rad] of the front bumper, oldest first, the last row now.
    The rear bumper is where the front was ``length`` metres of driving earlier (before the path's
    start: straight back along its first heading), as the dataset's boxes are made
    (:func:`~int2planner.sources.sumo.recorder.boxes_from_fronts`); the box spans rear to front.
    """
    front = path[-1, :2]
    back = path[::-1, :2]  # newest first
    seg = np.linalg.norm(np.diff(back, axis=0), axis=1)
    dist = np.concatenate([[0.0], np.cumsum(seg)])  # driven from back[i] to now
    i = int(np.searchsorted(dist, length))
    if i >= len(dist):  # not far enough driven: extend straight back from the oldest point
        h0 = path[0, 2]
        rear = back[-1] - (length - dist[-1]) * np.array([np.cos(h0), np.sin(h0)])
    else:
        w = (length - dist[i - 1]) / max(seg[i - 1], 1e-9)
        rear = back[i - 1] + w * (back[i] - back[i - 1])
    d = front - rear
    heading = float(np.arctan2(d[1], d[0])) if np.hypot(*d) > 1e-3 else float(path[-1, 2])
    return 0.5 * (front + rear), heading


def sumo_angle(heading: float) -> float:
    """SUMO angle [deg, clockwise from north] of a heading [rad, counter-clockwise from east]."""
    return float(90.0 - np.degrees(heading))


@dataclass(frozen=True)
class Observation:
    """Agents seen by the world at one step: ``ids`` (K,), ``types`` (K,) int8 :class:`AgentType`,
    ``length``, ``width`` (K,) [m], ``states`` (K, S) box centres (:class:`AgentState`)."""

    ids: list[str]
    types: np.ndarray
    length: np.ndarray
    width: np.ndarray
    states: np.ndarray


class SumoWorld:
    """SUMO around one scenario; use as a context manager (``start`` ... ``close``)."""

    def __init__(self, scenario: Scenario, net_path: Path, mode: Mode, agent_radius_m: float = 80.0):
        if scenario.restart is None:
            raise ValueError(
                f"scenario {scenario.scenario_id}: no SUMO restart state (generate with --horizon-s 15)"
            )
        self.scenario = scenario
        self.net_path = Path(net_path)
        self.mode = Mode(mode)
        self.agent_radius_m = agent_radius_m
        a = scenario.agents
        self.ego_id = str(a.ids[scenario.ego_index])
        self.ego_length = float(a.length[scenario.ego_index])
        self.known = {str(x): i for i, x in enumerate(a.ids.tolist())}
        self._ls = None
        self._tmp: tempfile.TemporaryDirectory | None = None
        self._ego_ready = False
        self.ego_in_sumo = True
        self._types: dict[str, tuple[AgentType, float, float]] = {}
        self._fronts: dict[str, deque] = {}  # reactive: vehicle -> recent (x, y, heading) of its front

    # -- lifecycle -------------------------------------------------------------------------
    def __enter__(self) -> SumoWorld:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def start(self) -> None:
        import libsumo as ls

        self._ls = ls
        self._tmp = tempfile.TemporaryDirectory(prefix="int2planner-sim-")
        state = Path(self._tmp.name) / "state.xml"
        state.write_bytes(gzip.decompress(self.scenario.restart.state_xml_gz))
        try:
            ls.start([tools.binary("sumo"), "-n", str(self.net_path), *sumo_options(0)])
            ls.simulation.loadState(str(state))
        except Exception as e:
            raise SumoError(f"restart failed: {type(e).__name__}: {e}") from e
        self._setup_lights()
        if self.mode == Mode.NONREACTIVE:
            self._remove_unknown(ls.vehicle.getIDList(), ls.person.getIDList())
        else:
            self._subscribe(ls.vehicle.getIDList(), ls.person.getIDList())

    def close(self) -> None:
        if self._ls is not None:
            with contextlib.suppress(Exception):  # already closed after a fatal SUMO error
                self._ls.close()
            self._ls = None
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    # -- traffic lights ----------------------------------------------------------------------
    def _setup_lights(self) -> None:
        ls = self._ls
        tl = self.scenario.traffic_lights
        lane_ids = self.scenario.map.lane_ids
        wanted = {str(lane_ids[i]): row for row, i in enumerate(tl.lane_index.tolist())}
        self._tl_plan: list[tuple[str, np.ndarray, np.ndarray]] = []
        for tls in ls.trafficlight.getIDList():
            links, rows = [], []
            for k, group in enumerate(ls.trafficlight.getControlledLinks(tls)):
                for _in_lane, out_lane, via in group:
                    row = wanted.get(via) if via in wanted else wanted.get(out_lane)
                    if row is not None:
                        links.append(k)
                        rows.append(row)
            if rows:
                self._tl_plan.append((tls, np.array(links), np.array(rows)))
        self._code = np.zeros(256, np.int8)
        for ch, code in TL_CODES.items():
            self._code[ord(ch)] = code

    def traffic_lights(self) -> np.ndarray:
        """(M,) int8 :class:`TrafficLightState` of the scenario's controlled lanes now."""
        out = np.zeros(len(self.scenario.traffic_lights.lane_index), np.int8)
        for tls, links, rows in self._tl_plan:
            code = np.frombuffer(self._ls.trafficlight.getRedYellowGreenState(tls).encode(), np.uint8)
            ok = links < len(code)
            out[rows[ok]] = self._code[code[links[ok]]]
        return out

    # -- agents ------------------------------------------------------------------------------
    def _remove_unknown(self, vehicles, persons) -> None:
        ls = self._ls
        for v in vehicles:
            if v not in self.known:
                ls.vehicle.remove(v)
        for p in persons:
            if p not in self.known:
                ls.person.remove(p)

    def _subscribe(self, vehicles, persons) -> None:
        """Vehicles are read through subscriptions; persons with getters (person subscription
        results came back mixed up between persons in libsumo 1.28)."""
        from libsumo import constants as tc

        for v in vehicles:
            self._ls.vehicle.subscribe(v, [tc.VAR_POSITION, tc.VAR_ANGLE, tc.VAR_SPEED, tc.VAR_SPEED_LAT])

    def _info(self, aid: str, person: bool) -> tuple[AgentType, float, float]:
        """(type, length, width) of a SUMO agent, cached."""
        info = self._types.get(aid)
        if info is None:
            api = self._ls.person if person else self._ls.vehicle
            vclass = "pedestrian" if person else api.getVehicleClass(aid)
            t = VCLASS_TO_TYPE.get(vclass, AgentType.CAR)
            info = self._types[aid] = (t, float(api.getLength(aid)), float(api.getWidth(aid)))
        return info

    def _place(self, api, aid: str, centre: np.ndarray, heading: float, length: float) -> None:
        f = front_from_centre(centre, heading, length)
        x, y, angle = float(f[0]), float(f[1]), sumo_angle(heading)
        api.moveToXY(aid, "", -1, x, y, angle=angle, keepRoute=2)

    def step(self, k: int, ego_centre: np.ndarray, ego_heading: float) -> None:
        """Advance SUMO to scenario step ``k`` with the ego at ``ego_centre`` (2,), ``ego_heading``;
        in non-reactive mode the other agents are placed at their logged step ``k``."""
        ls = self._ls
        try:
            vehicles = set(ls.vehicle.getIDList())
            if self.ego_in_sumo and self.ego_id in vehicles:
                if not self._ego_ready:
                    ls.vehicle.setSpeedMode(self.ego_id, 0)
                    ls.vehicle.setLaneChangeMode(self.ego_id, 0)
                    self._ego_ready = True
                try:
                    # Left off every lane by the last placement (keepRoute=2 keeps the XY but no
                    # lane): placing it again segfaults libsumo 1.28 in the next simulationStep
                    # (seen after a learned plan spun the ego round on an edge; cf. sumo#5029).
                    if not ls.vehicle.getLaneID(self.ego_id):
                        raise ls.TraCIException(f"ego off every lane at step {k}")
                    self._place(ls.vehicle, self.ego_id, ego_centre, ego_heading, self.ego_length)
                except ls.TraCIException:
                    # far off the network: the ego leaves SUMO (others no longer see it); the
                    # metrics still score its simulated box against the map and the other agents
                    ls.vehicle.unsubscribe(self.ego_id)  # else the next step asks for it
                    ls.vehicle.remove(self.ego_id)
                    self.ego_in_sumo = False
            elif self._ego_ready:
                self.ego_in_sumo = False  # SUMO removed it (end of its route)
            if self.mode == Mode.NONREACTIVE:
                self._replay_others(k, vehicles)
            ls.simulationStep()
            if self.mode == Mode.NONREACTIVE:
                self._remove_unknown(
                    ls.simulation.getDepartedIDList(), ls.simulation.getDepartedPersonIDList()
                )
            else:
                self._subscribe(ls.simulation.getDepartedIDList(), ls.simulation.getDepartedPersonIDList())
                self._record_fronts()
        except Exception as e:
            if isinstance(e, SumoError):
                raise
            raise SumoError(f"step {k}: {type(e).__name__}: {e}") from e

    def _replay_others(self, k: int, vehicles: set[str]) -> None:
        a = self.scenario.agents
        if k >= a.num_steps:
            return
        ls = self._ls
        for aid, i in self.known.items():
            if i == self.scenario.ego_index or not a.valid[i, k]:
                continue
            st = a.states[i, k]
            if aid not in vehicles:
                continue
            api = ls.vehicle
            try:
                self._place(
                    api, aid, st[: AgentState.Y + 1], float(st[AgentState.HEADING]), float(a.length[i])
                )
            except ls.TraCIException:
                continue  # e.g. a vehicle that SUMO is about to remove; observations come from the log

    def _record_fronts(self) -> None:
        from libsumo import constants as tc

        dt = self.scenario.dt
        for aid, r in self._ls.vehicle.getAllSubscriptionResults().items():
            if tc.VAR_POSITION not in r:
                continue
            x, y = r[tc.VAR_POSITION][:2]
            h = np.radians(90.0 - r[tc.VAR_ANGLE])
            path = self._fronts.get(aid)
            if path:
                d = np.hypot(x - path[-1][0], y - path[-1][1])
                if d > 2.0 + 1.5 * dt * abs(r.get(tc.VAR_SPEED, 0.0)):  # a teleport: a new path
                    path.clear()
                elif d < 0.05:  # standing: the path keeps a distance, not a time window
                    continue
            if path is None:
                path = self._fronts[aid] = deque(maxlen=FRONT_PATH_POINTS)
            path.append((x, y, h))

    def observe(self, centre: np.ndarray) -> Observation:
        """Reactive mode: every SUMO agent (except the ego) within ``agent_radius_m`` of ``centre``
        (2,), or a scenario agent anywhere, as box-centre states (vehicles: spanning rear to front
        along the driven path, :func:`box_from_front_path`)."""
        from libsumo import constants as tc

        ls = self._ls
        raw: list[tuple[str, bool, tuple[float, float], float, float, float]] = []
        for aid, r in ls.vehicle.getAllSubscriptionResults().items():
            if aid != self.ego_id and tc.VAR_POSITION in r:
                raw.append(
                    (aid, False, r[tc.VAR_POSITION], r[tc.VAR_ANGLE], r[tc.VAR_SPEED], r[tc.VAR_SPEED_LAT])
                )
        for aid in ls.person.getIDList():
            raw.append(
                (aid, True, ls.person.getPosition(aid), ls.person.getAngle(aid), ls.person.getSpeed(aid), 0.0)
            )
        ids, types, lengths, widths, rows = [], [], [], [], []
        for aid, person, pos, angle, v, vl in raw:
            t, length, width = self._info(aid, person)
            h = np.radians(90.0 - angle)
            path = None if person else self._fronts.get(aid)
            if path:  # vehicles: the box along the driven path (up to the front now), as in the dataset
                pts = np.asarray(path, float)
                if np.hypot(pos[0] - pts[-1, 0], pos[1] - pts[-1, 1]) > 1e-6:
                    pts = np.vstack([pts, [pos[0], pos[1], h]])
                xy, h = box_from_front_path(pts, length)
            else:  # persons (and a vehicle not seen stepping yet): half a length behind the front
                xy = np.asarray(pos[:2], float) - 0.5 * length * np.array([np.cos(h), np.sin(h)])
            c, s = np.cos(h), np.sin(h)
            if aid not in self.known and np.hypot(*(xy - centre)) > self.agent_radius_m:
                continue
            ids.append(aid)
            types.append(t)
            lengths.append(length)
            widths.append(width)
            rows.append([xy[0], xy[1], float(wrap_angle(h)), v * c - vl * s, v * s + vl * c])
        return Observation(
            ids=ids,
            types=np.array(types, np.int8),
            length=np.array(lengths, np.float32),
            width=np.array(widths, np.float32),
            states=np.array(rows, float).reshape(-1, len(AgentState)),
        )
