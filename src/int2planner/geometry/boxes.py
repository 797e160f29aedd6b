"""Oriented boxes: corners and overlap tests (separating axes), vectorised with numpy."""

from __future__ import annotations

from enum import IntEnum

import numpy as np


class Corner(IntEnum):
    """Order of the corners returned by :func:`box_corners` (nuPlan's order)."""

    FRONT_LEFT = 0
    REAR_LEFT = 1
    REAR_RIGHT = 2
    FRONT_RIGHT = 3


def box_corners(xy: np.ndarray, heading: np.ndarray, length, width) -> np.ndarray:
    """(..., 4, 2) corners [m] of boxes centred at ``xy`` (..., 2) with ``heading`` (...) [rad] and
    sizes ``length``, ``width`` [m] (broadcast to ``heading``), in :class:`Corner` order."""
    c, s = np.cos(heading), np.sin(heading)
    hl = np.broadcast_to(np.asarray(length, float) / 2, c.shape)
    hw = np.broadcast_to(np.asarray(width, float) / 2, c.shape)
    fwd = np.stack([c, s], -1)
    left = np.stack([-s, c], -1)
    sign_l = np.array([1.0, -1.0, -1.0, 1.0])  # along the heading
    sign_w = np.array([1.0, 1.0, -1.0, -1.0])  # to the left
    return (
        xy[..., None, :]
        + (sign_l * hl[..., None])[..., None] * fwd[..., None, :]
        + (sign_w * hw[..., None])[..., None] * left[..., None, :]
    )


def boxes_overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(...,) bool: whether convex quadrilaterals ``a`` and ``b`` (..., 4, 2) (broadcast) overlap
    (touching counts), by the separating axis theorem over the edge normals of both."""
    a, b = np.broadcast_arrays(a, b)
    overlap = np.ones(a.shape[:-2], bool)
    for poly in (a, b):
        for k in range(2):  # rectangles: two distinct edge directions each
            edge = poly[..., k + 1, :] - poly[..., k, :]
            axis = np.stack([-edge[..., 1], edge[..., 0]], -1)[..., None, :]  # (..., 1, 2)
            pa = np.sum(a * axis, -1)
            pb = np.sum(b * axis, -1)
            overlap &= (pa.max(-1) >= pb.min(-1)) & (pb.max(-1) >= pa.min(-1))
    return overlap


def relative_angle(ego_xy: np.ndarray, ego_heading: np.ndarray, other_xy: np.ndarray) -> np.ndarray:
    """(...,) angle [rad, 0..pi] between the ego's heading and the direction to ``other_xy``."""
    d = other_xy - ego_xy
    n = np.linalg.norm(d, axis=-1)
    fwd = np.stack([np.cos(ego_heading), np.sin(ego_heading)], -1)
    cos = np.sum(d * fwd, -1) / np.maximum(n, 1e-9)
    return np.where(n < 1e-9, 0.0, np.arccos(np.clip(cos, -1.0, 1.0)))
