"""time_to_collision_within_bound (nuPlan): 1 if at every frame the time to collision exceeds
0.95 s, else 0.

At each frame with the ego moving (> 5e-3 m/s) the ego and the relevant tracks are projected
at constant speed along their headings in 0.1 s steps (0.1 .. 2.9 s); the TTC is the first step
at which the boxes overlap (inf if none). Tracks considered: not yet collided with, and either
ahead (relative angle < 30 deg) or, while the ego is between lanes or in a junction, not behind
(relative angle <= 150 deg); among them only those whose boxes swept over 3 s overlap the ego's
swept box. Relative angles are measured as nuPlan does: between the ego's heading and the
direction from its rear axle to the track's centre. A frame with an at-fault collision has TTC 0.
"""

from __future__ import annotations

import numpy as np

from int2planner.geometry import box_corners, boxes_overlap, relative_angle
from int2planner.metrics.closed_loop.collisions import Collision
from int2planner.metrics.closed_loop.context import EpisodeContext
from int2planner.scenario.types import AgentState

LEAST_MIN_TTC_S = 0.95
STEP_S = 0.1
HORIZON_S = 3.0
EGO_STOPPED_MPS = 5e-3
AHEAD_ANGLE_RAD = np.deg2rad(30.0)
BEHIND_ANGLE_RAD = np.deg2rad(150.0)


def time_to_collision(ctx: EpisodeContext, collisions: list[Collision]) -> np.ndarray:
    """(F,) TTC [s] per frame, inf where none is found within the horizon."""
    log = ctx.log
    a = log.agents
    f_count = log.num_frames
    ttc = np.full(f_count, np.inf)
    fault_frames = {c.frame for c in collisions if c.at_fault}
    first_hit = np.full(a.num_agents, f_count)
    for c in collisions:
        first_hit[c.agent] = min(first_hit[c.agent], c.frame)
    steps = np.arange(STEP_S, HORIZON_S - 1e-9, STEP_S)  # (K,)
    ego_speed = log.ego_speed
    junction = ctx.geom.in_junction(log.ego[:, : AgentState.Y + 1])
    for f in range(f_count):
        if f in fault_frames:
            ttc[f] = 0.0
            continue
        if ego_speed[f] <= EGO_STOPPED_MPS or a.num_agents == 0:
            continue
        e = log.ego[f]
        exy, eh = e[: AgentState.Y + 1], e[AgentState.HEADING]
        cand = a.valid[:, f] & (first_hit > f)
        ang = relative_angle(ctx.ego_rear_axle[f], eh, a.xy[:, f])
        lateral_ok = (not ctx.in_one_lane[f]) or bool(junction[f])
        cand &= (ang < AHEAD_ANGLE_RAD) | (lateral_ok & (ang <= BEHIND_ANGLE_RAD))
        idx = np.flatnonzero(cand)
        if idx.size == 0:
            continue
        e_dir = np.array([np.cos(eh), np.sin(eh)])
        t_h = a.heading[idx, f]
        t_dir = np.stack([np.cos(t_h), np.sin(t_h)], -1)  # (R, 2)
        t_speed = a.speed[idx, f]
        # relevance: boxes elongated over the horizon overlap
        ego_long = box_corners(
            exy + e_dir * ego_speed[f] * HORIZON_S / 2,
            eh,
            log.ego_length + ego_speed[f] * HORIZON_S,
            log.ego_width,
        )
        t_long = box_corners(
            a.xy[idx, f] + t_dir * (t_speed * HORIZON_S / 2)[:, None],
            t_h,
            a.length[idx] + t_speed * HORIZON_S,
            a.width[idx],
        )
        rel = boxes_overlap(ego_long[None], t_long)
        idx, t_dir, t_speed, t_h = idx[rel], t_dir[rel], t_speed[rel], t_h[rel]
        if idx.size == 0:
            continue
        ego_xy = exy + steps[:, None] * ego_speed[f] * e_dir  # (K, 2)
        ego_box = box_corners(ego_xy, np.full(len(steps), eh), log.ego_length, log.ego_width)  # (K, 4, 2)
        t_xy = a.xy[idx, f][None] + steps[:, None, None] * (t_speed[:, None] * t_dir)[None]  # (K, R, 2)
        t_box = box_corners(t_xy, np.broadcast_to(t_h, t_xy.shape[:-1]), a.length[idx], a.width[idx])
        hit = boxes_overlap(ego_box[:, None], t_box).any(axis=1)  # (K,)
        if hit.any():
            ttc[f] = float(steps[int(np.argmax(hit))])
    return ttc


def time_to_collision_within_bound(ctx: EpisodeContext, collisions: list[Collision]) -> float:
    return 1.0 if bool(np.all(time_to_collision(ctx, collisions) > LEAST_MIN_TTC_S)) else 0.0
