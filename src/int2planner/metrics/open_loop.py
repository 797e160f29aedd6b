"""Open-loop metrics: plan ADE/FDE, miss rate, prediction minADE6/minFDE6 and nuPlan's open-loop score.

All functions are vectorised over scenarios ``S``. Plans and expert futures are (S, T, 3) poses
x, y [m], heading [rad] at 0.1 s, 0.2 s, ... after the present, with a validity mask (S, T)
(the expert's valid future; a scenario whose future is shorter than 8 s is compared over what it
has).

nuPlan's open-loop score (nuplan-devkit v1.2, ``planner_expert_*`` and ``planner_miss_rate``
metrics), for one planning step per scenario (the scenario's present):

- planner and expert are compared at 1 Hz (t = 1, 2, ..., 8 s); for each horizon h in (3, 5, 8) s
  the average / maximum / final displacement error and the average / final absolute heading
  error are taken over the samples t <= h;
- ADE, FDE, average and final heading error are each averaged over the horizons and scored
  ``max(0, 1 - e / thr)`` with thr = 8 m (ADE, FDE) or 0.8 rad (heading errors);
- the miss-rate multiplier is 1 unless, at some horizon, more than 30% of the planning samples
  miss (maximum displacement above 6 / 8 / 16 m for 3 / 5 / 8 s); with one sample per scenario
  a miss at any horizon sets it to 0;
- score = multiplier x (1 ADE + 1 FDE + 2 AHE + 2 FHE) / 6.

Horizons beyond a scenario's valid future are left out of its averages; a scenario with less
than 3 s of future has no score (NaN, left out of means).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from int2planner.geometry import wrap_angle
from int2planner.planners.base import PoseIndex

MISS_THRESHOLD_M = 2.0  # top-1 plan FDE above this is a miss (the standard definition)
NMS_THRESHOLD_M = 2.5  # endpoint non-maximum suppression distance for minADE6 / minFDE6
NUM_MODES = 6


@dataclass(frozen=True)
class OpenLoopScoreConfig:
    """nuPlan's open-loop score settings (1 Hz comparison, horizons in s, thresholds in m / rad)."""

    horizons_s: tuple[int, ...] = (3, 5, 8)
    comparison_hz: int = 1
    miss_thresholds_m: tuple[float, ...] = (6.0, 8.0, 16.0)
    max_miss_rate: float = 0.3
    max_l2_error_m: float = 8.0
    max_heading_error_rad: float = 0.8
    weights: tuple[float, float, float, float] = (1.0, 1.0, 2.0, 2.0)  # ADE, FDE, AHE, FHE
    dt_s: float = 0.1

    def __post_init__(self) -> None:
        if len(self.horizons_s) != len(self.miss_thresholds_m):
            raise ValueError(
                f"OpenLoopScoreConfig: {len(self.horizons_s)} horizons but "
                f"{len(self.miss_thresholds_m)} miss thresholds; give one threshold per horizon"
            )


def plan_errors(plan: np.ndarray, expert: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Plan ADE (S,) and FDE (S,) [m] over each scenario's valid steps (NaN where none).

    ``plan``, ``expert``: (S, T, >= 2) positions first; ``valid``: (S, T) bool. FDE is taken at
    the last valid step.
    """
    d = np.linalg.norm(plan[..., :2] - expert[..., :2], axis=-1)  # (S, T)
    n = valid.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        ade = np.where(n > 0, np.where(valid, d, 0.0).sum(axis=1) / n, np.nan)
    last = valid.shape[1] - 1 - np.argmax(valid[:, ::-1], axis=1)
    fde = np.where(n > 0, d[np.arange(len(d)), last], np.nan)
    return ade, fde


def open_loop_score(
    plan: np.ndarray,
    expert: np.ndarray,
    valid: np.ndarray,
    config: OpenLoopScoreConfig = OpenLoopScoreConfig(),
) -> dict[str, np.ndarray]:
    """nuPlan's open-loop score per scenario (see the module docstring).

    ``plan``, ``expert``: (S, T, 3) poses at 0.1 s steps after the present; ``valid``: (S, T).
    Returns (S,) arrays: ``ols``, ``miss_multiplier``, ``ade``, ``fde``, ``ahe``, ``fhe`` (the
    horizon-averaged errors) and the four sub-scores ``*_score``.
    """
    c = config
    step = round(1.0 / (c.comparison_hz * c.dt_s))  # 10 rows per sample at 1 Hz
    max_h = max(c.horizons_s) * c.comparison_hz
    idx = np.arange(1, max_h + 1) * step - 1  # rows of t = 1, 2, ..., 8 s
    s = plan.shape[0]
    t = plan.shape[1]
    in_range = idx < min(t, expert.shape[1])
    idx_c = np.minimum(idx, min(t, expert.shape[1]) - 1)
    p = plan[:, idx_c]
    e = expert[:, idx_c]
    ok = valid[:, idx_c] & in_range[None]  # (S, H)
    disp = np.linalg.norm(p[..., :2] - e[..., :2], axis=-1)  # (S, H)
    head = np.abs(wrap_angle(p[..., PoseIndex.HEADING] - e[..., PoseIndex.HEADING]))
    n_h = len(c.horizons_s)
    ade = np.full((s, n_h), np.nan)
    mde = np.full((s, n_h), np.nan)
    fde = np.full((s, n_h), np.nan)
    ahe = np.full((s, n_h), np.nan)
    fhe = np.full((s, n_h), np.nan)
    for k, h in enumerate(c.horizons_s):
        n = h * c.comparison_hz
        usable = ok[:, :n].all(axis=1)  # the horizon is inside the valid future
        ade[usable, k] = disp[usable, :n].mean(axis=1)
        mde[usable, k] = disp[usable, :n].max(axis=1)
        fde[usable, k] = disp[usable, n - 1]
        ahe[usable, k] = head[usable, :n].mean(axis=1)
        fhe[usable, k] = head[usable, n - 1]
    has = np.isfinite(ade).any(axis=1)
    with np.errstate(invalid="ignore"):
        miss = mde > np.asarray(c.miss_thresholds_m)[None]  # (S, H), NaN compares False
    # one planning sample per scenario: the miss ratio at a horizon is 0 or 1
    miss_multiplier = np.where(has, (miss.astype(float) <= c.max_miss_rate).all(axis=1).astype(float), np.nan)

    def _mean(x: np.ndarray) -> np.ndarray:
        out = np.full(s, np.nan)
        out[has] = np.nanmean(x[has], axis=1)
        return out

    m_ade, m_fde, m_ahe, m_fhe = _mean(ade), _mean(fde), _mean(ahe), _mean(fhe)
    scores = [
        np.maximum(0.0, 1.0 - m_ade / c.max_l2_error_m),
        np.maximum(0.0, 1.0 - m_fde / c.max_l2_error_m),
        np.maximum(0.0, 1.0 - m_ahe / c.max_heading_error_rad),
        np.maximum(0.0, 1.0 - m_fhe / c.max_heading_error_rad),
    ]
    w = np.asarray(c.weights)
    weighted = sum(wi * si for wi, si in zip(w, scores)) / w.sum()
    return {
        "ols": miss_multiplier * weighted,
        "miss_multiplier": miss_multiplier,
        "ade": m_ade,
        "fde": m_fde,
        "ahe": m_ahe,
        "fhe": m_fhe,
        "ade_score": scores[0],
        "fde_score": scores[1],
        "ahe_score": scores[2],
        "fhe_score": scores[3],
    }


def nms_select(
    trajectories: np.ndarray, scores: np.ndarray, k: int = NUM_MODES, threshold_m: float = NMS_THRESHOLD_M
) -> np.ndarray:
    """(N, k) mode indices: greedy non-maximum suppression of endpoints (by descending score, a
    mode is kept if its endpoint is farther than ``threshold_m`` from all kept ones), topped up
    with the best suppressed modes when fewer than ``k`` survive (as in MTR).

    ``trajectories``: (N, M, T, 2); ``scores``: (N, M).
    """
    n, m = scores.shape
    k_eff = min(k, m)
    order = np.argsort(-scores, axis=1)  # (N, M)
    ends = np.take_along_axis(trajectories[:, :, -1, :], order[..., None], axis=1)  # (N, M, 2)
    dist = np.linalg.norm(ends[:, :, None] - ends[:, None], axis=-1)  # (N, M, M)
    kept = np.zeros((n, m), bool)
    for j in range(m):  # M is small (6..64): a loop over modes, vectorised over agents
        close = (dist[:, j, :] <= threshold_m) & kept
        kept[:, j] = ~close.any(axis=1)
    rank = np.where(kept, 0, 1) * m + np.arange(m)[None]  # kept first, then by score
    pick = np.argsort(rank, axis=1)[:, :k_eff]
    return np.take_along_axis(order, pick, axis=1)


def prediction_errors(
    trajectories: np.ndarray, scores: np.ndarray, gt: np.ndarray, gt_valid: np.ndarray, k: int = NUM_MODES
) -> tuple[np.ndarray, np.ndarray]:
    """minADE_k (N,) and minFDE_k (N,) [m] over the ``k`` modes kept by :func:`nms_select`.

    ``trajectories``: (N, M, T, 2); ``scores``: (N, M); ``gt``: (N, T, 2); ``gt_valid``: (N, T).
    Errors use each agent's valid steps (FDE at the last valid one); NaN for agents without any.
    The time axes are cut to the shorter of the two.
    """
    t = min(trajectories.shape[2], gt.shape[1])
    traj, gt, gt_valid = trajectories[:, :, :t], gt[:, :t], gt_valid[:, :t]
    sel = nms_select(traj, scores, k)
    modes = np.take_along_axis(traj, sel[:, :, None, None], axis=1)  # (N, k, T, 2)
    d = np.linalg.norm(modes - gt[:, None], axis=-1)  # (N, k, T)
    n_valid = gt_valid.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        ade = np.where(gt_valid[:, None], d, 0.0).sum(axis=2) / n_valid[:, None]
    last = t - 1 - np.argmax(gt_valid[:, ::-1], axis=1)
    fde = d[np.arange(len(d)), :, last]
    has = n_valid > 0
    return np.where(has, ade.min(axis=1), np.nan), np.where(has, fde.min(axis=1), np.nan)
