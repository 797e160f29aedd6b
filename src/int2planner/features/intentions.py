"""Intention points: route intention points for the ego, K-means cluster centres for other agents.

- Route intention points (the paper's Fig. 2): points every ``d_r`` metres along the primary and the
  secondary route polylines, from the ego's projection forwards, at most ``N_q``.
- Cluster intention points (MTR): K-means centres of ground-truth endpoints in the agent's own frame
  at t0, one set per :class:`AgentType` (and one for the ego, for the "cluster" ablation), fitted
  on the training split by ``int2planner fit-intentions`` and stored beside the model weights.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.cluster.vq import kmeans2

from int2planner.errors import InputError
from int2planner.geometry import interp_polyline
from int2planner.scenario.containers import Scenario
from int2planner.scenario.types import AgentState, AgentType

INTENTIONS_FORMAT = 1


@dataclass(frozen=True)
class RoutePath:
    """One route polyline for intention sampling: ``points`` (P, 2) [m], their arc lengths ``s``
    (P,) [m] and ``s0``, the arc length of the ego's projection."""

    points: np.ndarray
    s: np.ndarray
    s0: float


def route_intention_points(
    paths: list[RoutePath], spacing_m: float, range_m: float, max_points: int
) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``spacing_m`` along each path from its ``s0`` up to ``s0 + range_m``.

    Paths are taken in order (primary first); a point closer than half a spacing to one already
    taken (a secondary route sharing the primary's first lanes) is dropped. Returns
    (points (max_points, 2) [m], valid (max_points,) bool); at most ``max_points`` are valid.
    """
    out = np.zeros((max_points, 2))
    valid = np.zeros(max_points, dtype=bool)
    cands = []
    for path in paths:
        end = min(path.s0 + range_m, float(path.s[-1]))
        if end < path.s0:
            continue
        at = path.s0 + spacing_m * np.arange(int(np.floor((end - path.s0) / spacing_m + 1e-9)) + 1)
        cands.append(interp_polyline(path.points, path.s, at))
    if not cands:
        return out, valid
    pts = np.concatenate(cands)
    taken = _greedy_separated(pts, (0.5 * spacing_m) ** 2)[:max_points]
    out[: len(taken)] = pts[taken]
    valid[: len(taken)] = True
    return out, valid


def _greedy_separated(pts: np.ndarray, min_sep2: float) -> np.ndarray:
    """Indices of the points (N, 2) kept by taking them in order and dropping each one closer than
    ``sqrt(min_sep2)`` to one already taken (squared distances compared, as a loop would).

    Vectorised: a point close to no earlier point is taken; one close to an earlier point that is
    taken for sure is dropped; only the rest (close only to points that were themselves in doubt)
    is decided in order.
    """
    dx = pts[:, None, 0] - pts[None, :, 0]
    dy = pts[:, None, 1] - pts[None, :, 1]
    d2 = dx * dx + dy * dy  # = np.sum((p - q) ** 2) of the two coordinates, bit for bit
    close = np.tril(d2 < min_sep2, k=-1)  # close[i, j]: j < i and too close
    doubt = close.any(axis=1)
    taken = ~doubt
    dropped = doubt & (close & taken[None, :]).any(axis=1)
    for i in np.flatnonzero(doubt & ~dropped):
        taken[i] = not (close[i, :i] & taken[:i]).any()
    return np.flatnonzero(taken)


@dataclass(frozen=True)
class IntentionPoints:
    """Cluster intention points, each set in the agent's own frame at t0 [m].

    - ``agent``: (len(AgentType), M, 2) K-means centres of endpoints per :class:`AgentType`;
    - ``ego``: (N_q, 2) centres of the ego's endpoints (used when ``ego_intention = cluster``);
    - ``horizon_steps``: the future step the endpoints were taken at.
    """

    agent: np.ndarray
    ego: np.ndarray
    horizon_steps: int

    def __post_init__(self) -> None:
        if self.agent.ndim != 3 or self.agent.shape[0] != len(AgentType) or self.agent.shape[2] != 2:
            raise ValueError(f"intentions.agent: shape {self.agent.shape}, expected ({len(AgentType)}, M, 2)")
        if self.ego.ndim != 2 or self.ego.shape[1] != 2:
            raise ValueError(f"intentions.ego: shape {self.ego.shape}, expected (N_q, 2)")

    @property
    def num_agent_modes(self) -> int:
        return int(self.agent.shape[1])

    @property
    def num_ego_modes(self) -> int:
        return int(self.ego.shape[0])

    @staticmethod
    def default(num_agent_modes: int, num_ego_modes: int, horizon_steps: int = 80) -> IntentionPoints:
        """A fixed fan of points (speeds x turn angles), for models used before any fit (tests)."""

        def fan(k: int, max_dist: float) -> np.ndarray:
            angles = np.linspace(-0.6, 0.6, max(1, int(np.ceil(np.sqrt(k)))))
            dists = np.linspace(0.0, max_dist, int(np.ceil(k / len(angles))))
            grid = np.array([(d * np.cos(a), d * np.sin(a)) for d in dists for a in angles])
            return grid[:k]

        ranges = {t: 60.0 if t.is_vehicle else 10.0 for t in AgentType}
        ranges[AgentType.STATIC] = 1.0
        agent = np.stack([fan(num_agent_modes, ranges[t]) for t in AgentType])
        return IntentionPoints(agent, fan(num_ego_modes, 100.0), horizon_steps)

    def save(self, path: Path | str) -> None:
        meta = {"format": INTENTIONS_FORMAT, "types": [t.name for t in AgentType]}
        with open(path, "wb") as f:  # a file object: numpy would append ".npz" to a bare name
            np.savez(
                f,
                agent=self.agent.astype(np.float32),
                ego=self.ego.astype(np.float32),
                horizon_steps=np.array(self.horizon_steps),
                meta=np.array(json.dumps(meta)),
            )

    @staticmethod
    def load(path: Path | str) -> IntentionPoints:
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                agent, ego, horizon = z["agent"], z["ego"], int(z["horizon_steps"])
        except (OSError, ValueError, KeyError) as e:
            raise InputError(f"{path}: not an intention-points file ({e})") from None
        if meta.get("format") != INTENTIONS_FORMAT or meta.get("types") != [t.name for t in AgentType]:
            raise InputError(f"{path}: intention points of another format or agent-type list ({meta})")
        return IntentionPoints(agent.astype(np.float64), ego.astype(np.float64), horizon)


def endpoints_in_own_frame(scenario: Scenario, horizon_steps: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Endpoints of agents valid at t0 and at t0 + horizon, in each agent's own frame at t0.

    Returns (endpoints (n, 2) [m], agent types (n,), row of the ego among them or -1).
    """
    a = scenario.agents
    t0, t1 = scenario.current_index, scenario.current_index + horizon_steps
    if t1 >= a.num_steps:
        return np.zeros((0, 2)), np.zeros(0, np.int64), -1
    rows = np.flatnonzero(a.valid[:, t0] & a.valid[:, t1])
    s0 = a.states[rows, t0]
    d = a.states[rows, t1, AgentState.X : AgentState.Y + 1] - s0[:, AgentState.X : AgentState.Y + 1]
    h = s0[:, AgentState.HEADING]
    local = np.stack(
        [np.cos(h) * d[:, 0] + np.sin(h) * d[:, 1], -np.sin(h) * d[:, 0] + np.cos(h) * d[:, 1]], 1
    )
    ego_pos = np.flatnonzero(rows == scenario.ego_index)
    return local, a.types[rows].astype(np.int64), int(ego_pos[0]) if len(ego_pos) else -1


def fit_intention_points(
    scenarios: Iterable[Scenario],
    num_agent_modes: int,
    num_ego_modes: int,
    horizon_steps: int = 80,
    max_per_type: int = 100_000,
    seed: int = 0,
) -> tuple[IntentionPoints, dict[str, int]]:
    """K-means over ground-truth endpoints per agent type (and for the ego).

    A type with fewer endpoints than ``num_agent_modes`` uses the pooled endpoints of all types.
    Returns the points and the number of endpoints seen per type (``"EGO"`` for the ego).
    Raises ``InputError`` when fewer endpoints than modes exist at all.
    """
    rng = np.random.default_rng(seed)
    per_type: dict[int, list[np.ndarray]] = {int(t): [] for t in AgentType}
    counts = {int(t): 0 for t in AgentType}
    ego: list[np.ndarray] = []
    for sc in scenarios:
        pts, types, ego_row = endpoints_in_own_frame(sc, horizon_steps)
        if ego_row >= 0:
            ego.append(pts[ego_row : ego_row + 1])
        others = np.ones(len(pts), bool)
        if ego_row >= 0:
            others[ego_row] = False
        for t in np.unique(types[others]):
            sel = pts[others & (types == t)]
            if counts[int(t)] < max_per_type:
                per_type[int(t)].append(sel)
            counts[int(t)] += len(sel)
    seen = {AgentType(t).name: c for t, c in counts.items()}
    seen["EGO"] = len(ego)
    pooled = [p for v in per_type.values() for p in v]
    all_pts = np.concatenate(pooled) if pooled else np.zeros((0, 2))
    ego_pts = np.concatenate(ego) if ego else np.zeros((0, 2))
    if len(all_pts) < num_agent_modes:
        raise InputError(
            f"only {len(all_pts)} agent endpoints {horizon_steps} steps ahead in the training split; "
            f"need at least {num_agent_modes} to fit intention points"
        )
    if len(ego_pts) < num_ego_modes:
        ego_pts = np.concatenate([ego_pts, all_pts])  # small data: let the ego borrow vehicles' ends
        if len(ego_pts) < num_ego_modes:
            raise InputError(f"only {len(ego_pts)} endpoints; need {num_ego_modes} for the ego's clusters")

    def kmeans(x: np.ndarray, k: int) -> np.ndarray:
        x = x[rng.permutation(len(x))[:max_per_type]]
        # Millimetre jitter keeps k-means++ defined when many endpoints coincide (parked agents).
        x = x + rng.normal(scale=1e-3, size=x.shape)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # an empty cluster keeps its seed point: fine here
            centres, _ = kmeans2(x, k, minit="++", seed=rng)
        return centres

    agent = np.stack(
        [
            kmeans(
                np.concatenate(per_type[int(t)]) if counts[int(t)] >= num_agent_modes else all_pts,
                num_agent_modes,
            )
            for t in AgentType
        ]
    )
    return IntentionPoints(agent, kmeans(ego_pts, num_ego_modes), horizon_steps), seen


def agent_intentions_in_ego_frame(
    intentions: IntentionPoints, types: np.ndarray, poses: np.ndarray
) -> np.ndarray:
    """(A, M, 2) each agent's cluster points moved from its own frame to the ego frame.

    ``types`` (A,) :class:`AgentType`; ``poses`` (A, 3) x, y, heading in the ego frame.
    """
    local = intentions.agent[types]  # (A, M, 2)
    c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
    x, y = local[..., 0], local[..., 1]
    return np.stack([c * x - s * y + poses[:, 0:1], s * x + c * y + poses[:, 1:2]], axis=-1)


__all__ = [
    "IntentionPoints",
    "RoutePath",
    "agent_intentions_in_ego_frame",
    "fit_intention_points",
    "route_intention_points",
]
