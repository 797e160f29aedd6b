"""One SUMO run through libsumo (in-process), recorded at 10 Hz into flat arrays.

libsumo allows one simulation per process; parallel runs use processes (see ``generate``).
Subscriptions return every agent's variables in one call per step, which is ~25x faster than
TraCI's per-vehicle getters over a socket.
"""

from __future__ import annotations

import gzip
import re
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from int2planner.geometry import wrap_angle
from int2planner.scenario.types import AgentState, AgentType, TrafficLightState
from int2planner.sources.sumo import tools
from int2planner.sources.sumo.network import NetworkInfo

DT = 0.1
PROGRESS_EVERY = 100  # simulation steps between progress reports of record_run
STOP_CHECK_EVERY = 10  # recorded steps between questions to record_run's ``stop``
VCLASS_TO_TYPE = {
    "passenger": AgentType.CAR,
    "taxi": AgentType.CAR,
    "private": AgentType.CAR,
    "evehicle": AgentType.CAR,
    "emergency": AgentType.CAR,
    "bus": AgentType.BUS,
    "coach": AgentType.BUS,
    "truck": AgentType.TRUCK,
    "trailer": AgentType.TRUCK,
    "delivery": AgentType.TRUCK,
    "bicycle": AgentType.CYCLIST,
    "moped": AgentType.TRICYCLE,
    "motorcycle": AgentType.TRICYCLE,
    "pedestrian": AgentType.PEDESTRIAN,
}
TL_CODES = {
    "G": TrafficLightState.GREEN,
    "g": TrafficLightState.GREEN,
    "y": TrafficLightState.YELLOW,
    "Y": TrafficLightState.YELLOW,
    "u": TrafficLightState.YELLOW,
    "r": TrafficLightState.RED,
    "R": TrafficLightState.RED,
    "s": TrafficLightState.RED,
}
_GENERATED_COMMENT = re.compile(rb"<!-- generated on .*?-->", re.DOTALL)


SUMO_OPTIONS: dict[str, str | None] = {
    "--step-length": f"{DT}",
    "--lateral-resolution": "0.8",  # sublane model: continuous lane changes
    "--no-step-log": "true",
    "--no-warnings": "true",
    "--time-to-teleport": "300",
    "--ignore-route-errors": "true",
    "--max-depart-delay": "30",
    "--device.rerouting.probability": "0",
    "--collision.action": "warn",
    "--pedestrian.model": "striping",
    "--save-state.transportables": None,  # pedestrians in saved states (flags take no value)
    "--save-state.rng": None,  # random-number states, so that a restart replays exactly
    "--save-state.precision": "4",
}


def sumo_options(seed: int | None) -> list[str]:
    """SUMO options shared by recording and closed-loop restarts (they must agree)."""
    out = [] if seed is None else ["--seed", str(seed)]
    for key, value in SUMO_OPTIONS.items():
        out += [key] if value is None else [key, value]
    return out


def compress_state(xml: bytes) -> bytes:
    """gzip a saved SUMO state deterministically (no timestamps)."""
    return gzip.compress(_GENERATED_COMMENT.sub(b"", xml), compresslevel=6, mtime=0)


@dataclass
class Recording:
    """All agents of one run over ``T`` recorded steps.

    ``states`` (A, T, S) float64 box centres/heading/velocity, ``valid`` (A, T), ``lane`` (A, T)
    int32 map lane index (-1 off-lane or pedestrian), per-agent ids/types/sizes/routes (edge ids),
    traffic lights ``tl_lanes`` (M,) lane indices with ``tl_states`` (M, T), and gzip'd SUMO
    states at the steps asked for.
    """

    ids: list[str]
    types: np.ndarray
    length: np.ndarray
    width: np.ndarray
    routes: list[tuple[str, ...]]
    states: np.ndarray
    valid: np.ndarray
    lane: np.ndarray
    tl_lanes: np.ndarray
    tl_states: np.ndarray
    saved_states: dict[int, bytes] = field(default_factory=dict)
    begin_s: float = 0.0
    timings: dict[str, float] = field(default_factory=dict)  # wall time [s] of the phases


class _Growable:
    def __init__(self, steps: int, cap: int = 512):
        self.steps = steps
        self.states = np.zeros((cap, steps, len(AgentState)), np.float64)
        self.valid = np.zeros((cap, steps), bool)
        self.lane = np.full((cap, steps), -1, np.int32)

    def ensure(self, rows: int) -> None:
        cap = len(self.valid)
        if rows <= cap:
            return
        new = max(rows, cap * 2)
        pad = new - cap
        self.states = np.concatenate([self.states, np.zeros((pad, *self.states.shape[1:]))])
        self.valid = np.concatenate([self.valid, np.zeros((pad, self.steps), bool)])
        self.lane = np.concatenate([self.lane, np.full((pad, self.steps), -1, np.int32)])


def record_run(
    net_path: Path,
    route_files: list[Path],
    net: NetworkInfo,
    seed: int,
    warmup_s: float,
    record_s: float,
    save_state_steps: set[int] | None = None,
    on_steps: Callable[[int], None] | None = None,
    stop: Callable[[Any], bool] | None = None,
) -> Recording:
    """Run SUMO for ``warmup_s`` + ``record_s`` seconds; record the last ``record_s`` at 10 Hz.
    ``on_steps(n)`` is told every :data:`PROGRESS_EVERY` simulation steps how many were done.
    ``stop(partial)``, if given, is asked every :data:`STOP_CHECK_EVERY` recorded steps with the
    recording so far (``types``, ``routes``, ``valid``, ``lane``); recording ends early when it
    answers True (the steps not simulated still count as done for ``on_steps``)."""
    import libsumo as ls
    from libsumo import constants as tc

    additional = [str(f) for f in route_files if f.name.endswith(".add.xml")]
    routes = [str(f) for f in route_files if not f.name.endswith(".add.xml")]
    end_s = warmup_s + record_s + 1.0
    cmd = [tools.binary("sumo"), "-n", str(net_path), "--begin", "0", "--end", f"{end_s:.1f}"]
    if additional:
        cmd += ["--additional-files", ",".join(additional)]
    if routes:
        cmd += ["-r", ",".join(routes)]
    t = time.perf_counter()
    ls.start([*cmd, *sumo_options(seed)])
    load_s = time.perf_counter() - t
    try:
        rec = _record(ls, tc, net, warmup_s, record_s, save_state_steps or set(), on_steps, stop)
    finally:
        ls.close()
    rec.timings["sim_load_s"] = load_s
    return rec


def _record(
    ls,
    tc,
    net: NetworkInfo,
    warmup_s: float,
    record_s: float,
    save_steps: set[int],
    on_steps: Callable[[int], None] | None = None,
    stop: Callable[[Any], bool] | None = None,
) -> Recording:
    veh_vars = [tc.VAR_POSITION, tc.VAR_ANGLE, tc.VAR_SPEED, tc.VAR_SPEED_LAT, tc.VAR_LANE_ID]
    var_pos, var_angle, var_speed, var_speed_lat, var_lane = veh_vars
    per_vars = [tc.VAR_POSITION, tc.VAR_ANGLE, tc.VAR_SPEED]
    steps = round(record_s / DT)
    buf = _Growable(steps)
    row_of: dict[str, int] = {}
    ids: list[str] = []
    types: list[int] = []
    lengths: list[float] = []
    widths: list[float] = []
    routes: list[tuple[str, ...]] = []
    lane_index = net.lane_index

    # traffic lights: per controlled link, the map lane whose state it gives (the connector, or the
    # crossing for pedestrian links)
    tl_plan: list[tuple[str, np.ndarray, np.ndarray]] = []
    tl_rows: dict[int, int] = {}
    for tls in ls.trafficlight.getIDList():
        link_idx, rows = [], []
        for k, links in enumerate(ls.trafficlight.getControlledLinks(tls)):
            for _in_lane, out_lane, via in links:
                lane = lane_index.get(via) if via else lane_index.get(out_lane)
                if lane is None:
                    continue
                row = tl_rows.setdefault(lane, len(tl_rows))
                link_idx.append(k)
                rows.append(row)
        if rows:
            tl_plan.append((tls, np.array(link_idx), np.array(rows)))
    tl_states = np.zeros((len(tl_rows), steps), np.int8)
    tl_lanes = np.array(list(tl_rows), np.int32)
    code_table = np.zeros(256, np.int8)
    for ch, code in TL_CODES.items():
        code_table[ord(ch)] = code

    def subscribe_new() -> None:
        for v in ls.simulation.getDepartedIDList():
            ls.vehicle.subscribe(v, veh_vars)
        for p in ls.simulation.getDepartedPersonIDList():
            ls.person.subscribe(p, per_vars)

    # during the warm-up, the agents that would be subscribed are only noted (SUMO would gather
    # their variables every step for nobody); they are subscribed when recording starts, in
    # departure order, which gives the same subscriptions as subscribing each on departure
    warm_vehicles: dict[str, None] = {}
    warm_persons: dict[str, None] = {}

    def note_new() -> None:
        for v in ls.simulation.getDepartedIDList():
            warm_vehicles[v] = None
        for v in ls.simulation.getArrivedIDList():
            warm_vehicles.pop(v, None)
        for p in ls.simulation.getDepartedPersonIDList():
            warm_persons[p] = None
        for p in ls.simulation.getArrivedPersonIDList():
            warm_persons.pop(p, None)

    def register(aid: str, person: bool) -> int:
        row = len(ids)
        row_of[aid] = row
        ids.append(aid)
        if person:
            types.append(AgentType.PEDESTRIAN)
            lengths.append(ls.person.getLength(aid))
            widths.append(ls.person.getWidth(aid))
            routes.append(())
        else:
            types.append(VCLASS_TO_TYPE.get(ls.vehicle.getVehicleClass(aid), AgentType.CAR))
            lengths.append(ls.vehicle.getLength(aid))
            widths.append(ls.vehicle.getWidth(aid))
            routes.append(tuple(ls.vehicle.getRoute(aid)))
        buf.ensure(len(ids))
        return row

    reported = 0

    def tick(k: int) -> None:
        nonlocal reported
        if on_steps is not None and k % PROGRESS_EVERY == PROGRESS_EVERY - 1:
            on_steps(PROGRESS_EVERY)
            reported += PROGRESS_EVERY

    t_warm = time.perf_counter()
    warm_steps = round(warmup_s / DT)
    for k in range(warm_steps):
        ls.simulationStep()
        note_new()
        tick(k)
    for v in warm_vehicles:
        ls.vehicle.subscribe(v, veh_vars)
    for p in warm_persons:
        ls.person.subscribe(p, per_vars)
    begin_s = ls.simulation.getTime()
    planned = warm_steps + steps
    t_rec = time.perf_counter()
    saved: dict[int, bytes] = {}
    with tempfile.TemporaryDirectory() as tmp:
        state_path = str(Path(tmp) / "state.xml")
        for k in range(steps):
            if k in save_steps:
                # the state before this step's move: restarting from it and stepping once
                # reproduces step k
                ls.simulation.saveState(state_path)
                saved[k] = compress_state(Path(state_path).read_bytes())
            ls.simulationStep()
            subscribe_new()
            tick(warm_steps + k)
            for person, results in (
                (False, ls.vehicle.getAllSubscriptionResults()),
                (True, ls.person.getAllSubscriptionResults()),
            ):
                if not results:
                    continue
                n = len(results)
                for aid in results:
                    if aid not in row_of:
                        register(aid, person)
                rows = np.fromiter((row_of[aid] for aid in results), np.int64, n)
                res = list(results.values())
                vals = np.empty((n, 5))
                vals[:, 0:2] = [r[var_pos] for r in res]
                vals[:, 2] = np.fromiter((r[var_angle] for r in res), np.float64, n)
                vals[:, 3] = np.fromiter((r[var_speed] for r in res), np.float64, n)
                if not person:
                    vals[:, 4] = np.fromiter((r[var_speed_lat] for r in res), np.float64, n)
                    lanes = np.fromiter((lane_index.get(r[var_lane], -1) for r in res), np.int32, n)
                else:
                    vals[:, 4] = 0.0
                    lanes = np.full(n, -1, np.int32)
                # raw for now: front bumper, SUMO's heading and speed; boxes are placed after
                # the run, when each agent's whole path is known (see boxes_from_fronts)
                st = buf.states[rows, k]
                st[:, AgentState.X] = vals[:, 0]
                st[:, AgentState.Y] = vals[:, 1]
                st[:, AgentState.HEADING] = wrap_angle(np.radians(90.0 - vals[:, 2]))
                # the sublane lateral speed is folded into the magnitude (SUMO's angle already
                # turns with the lateral motion)
                st[:, AgentState.VX] = np.hypot(vals[:, 3], vals[:, 4])
                st[:, AgentState.VY] = 0.0
                buf.states[rows, k] = st
                buf.valid[rows, k] = True
                buf.lane[rows, k] = lanes
            for tls, link_idx, rows in tl_plan:
                code = np.frombuffer(ls.trafficlight.getRedYellowGreenState(tls).encode(), np.uint8)
                ok = link_idx < len(code)
                tl_states[rows[ok], k] = code_table[code[link_idx[ok]]]
            if stop is not None and (k + 1) % STOP_CHECK_EVERY == 0 and k + 1 < steps:
                a = len(ids)
                partial = SimpleNamespace(
                    types=np.array(types, np.int8),
                    routes=routes,
                    valid=buf.valid[:a, : k + 1],
                    lane=buf.lane[:a, : k + 1],
                )
                if stop(partial):
                    steps = k + 1
                    break
    t_post = time.perf_counter()
    if on_steps is not None and planned > reported:
        on_steps(planned - reported)
    a = len(ids)
    states, valid, lane = buf.states[:a, :steps], buf.valid[:a, :steps], buf.lane[:a, :steps]
    tl_states = tl_states[:, :steps]
    _invalidate_jumps(states, valid)
    boxes_from_fronts(states, valid, np.asarray(lengths, np.float64))
    return Recording(
        ids=ids,
        types=np.array(types, np.int8),
        length=np.array(lengths, np.float32),
        width=np.array(widths, np.float32),
        routes=routes,
        states=states,
        valid=valid,
        lane=lane,
        tl_lanes=tl_lanes,
        tl_states=tl_states,
        saved_states=saved,
        begin_s=begin_s,
        timings={
            "sim_warmup_s": t_rec - t_warm,
            "sim_record_s": t_post - t_rec,
            "sim_boxes_s": time.perf_counter() - t_post,
        },
    )


def boxes_from_fronts(states: np.ndarray, valid: np.ndarray, length: np.ndarray) -> None:
    """Turn recorded front-bumper tracks into boxes, in place.

    ``states`` (A, T, S) hold the front bumper in X/Y, SUMO's heading and the speed in VX on
    entry. SUMO moves the front bumper along the lanes and the rest of the vehicle follows the same
    path, so the rear bumper is where the front was ``length`` metres of driving earlier (before
    the first recorded step: straight back along the first heading). The box spans rear to
    front: centre at their midpoint, heading along rear -> front, velocity along that heading.
    Placing the box by the front alone (centre half a length back along the front's heading) would
    swing the rear corners off the road in every tight turn.
    """
    for i in range(states.shape[0]):
        idx = np.flatnonzero(valid[i])
        if idx.size == 0:
            continue
        # contiguous stretches of validity (a gap or a teleport starts a new path)
        cuts = np.flatnonzero(np.diff(idx) > 1) + 1
        for seg in np.split(idx, cuts):
            front = states[i, seg, 0:2].copy()
            h0 = states[i, seg[0], AgentState.HEADING]
            s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(front, axis=0), axis=1))])
            rear_s = s - length[i]
            rear = np.stack([np.interp(rear_s, s, front[:, 0]), np.interp(rear_s, s, front[:, 1])], 1)
            before = rear_s < 0.0
            rear[before] = front[0] + rear_s[before, None] * np.array([np.cos(h0), np.sin(h0)])
            d = front - rear
            norm = np.linalg.norm(d, axis=1)
            heading = np.where(norm > 1e-3, np.arctan2(d[:, 1], d[:, 0]), states[i, seg, AgentState.HEADING])
            speed = states[i, seg, AgentState.VX]
            states[i, seg, AgentState.X] = 0.5 * (front[:, 0] + rear[:, 0])
            states[i, seg, AgentState.Y] = 0.5 * (front[:, 1] + rear[:, 1])
            states[i, seg, AgentState.HEADING] = heading
            states[i, seg, AgentState.VX] = speed * np.cos(heading)
            states[i, seg, AgentState.VY] = speed * np.sin(heading)


def _invalidate_jumps(states: np.ndarray, valid: np.ndarray) -> None:
    """Mark teleports (a step further than the speed allows) invalid, in place."""
    d = np.linalg.norm(np.diff(states[..., :2], axis=1), axis=-1)
    speed = np.linalg.norm(states[..., 3:5], axis=-1)
    both = valid[:, 1:] & valid[:, :-1]
    jump = both & (d > DT * np.maximum(speed[:, 1:], speed[:, :-1]) * 1.5 + 2.0)
    valid[:, 1:][jump] = False
