"""Frame changes and polylines (arc length, resampling, tangents, projection), vectorised."""

from __future__ import annotations

import numpy as np


def to_frame(xy: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """(..., 2) global points -> the frame of ``pose`` (3,) x, y, heading."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    d = xy - pose[:2]
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


def rotate_to_frame(v: np.ndarray, heading: float) -> np.ndarray:
    """(..., 2) global vectors (velocities, directions) -> a frame of ``heading``."""
    c, s = np.cos(heading), np.sin(heading)
    return np.stack([c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1]], axis=-1)


def rotate_from_frame(v: np.ndarray, heading: float) -> np.ndarray:
    """(..., 2) vectors in a frame of ``heading`` -> global (the inverse of :func:`rotate_to_frame`)."""
    c, s = np.cos(heading), np.sin(heading)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], axis=-1)


def from_frame(xy: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """(..., 2) points in the frame of ``pose`` (3,) -> global."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    x, y = xy[..., 0], xy[..., 1]
    return np.stack([c * x - s * y + pose[0], s * x + c * y + pose[1]], axis=-1)


def arc_length(points: np.ndarray) -> np.ndarray:
    """(P,) cumulative distance along a polyline (P, 2) [m], starting at 0."""
    s = np.zeros(len(points))
    if len(points) > 1:
        np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1), out=s[1:])
    return s


def interp_polyline(points: np.ndarray, s: np.ndarray, at: np.ndarray) -> np.ndarray:
    """(..., 2) points of polyline ``points`` (P, 2) at arc lengths ``at`` (...,), clamped to the ends.

    ``s`` is ``arc_length(points)`` (must be non-decreasing).
    """
    flat = at.reshape(-1)
    x = np.interp(flat, s, points[:, 0])
    y = np.interp(flat, s, points[:, 1])
    return np.stack([x, y], axis=-1).reshape((*at.shape, 2))


def tangent_at(points: np.ndarray, s: np.ndarray, at: np.ndarray) -> np.ndarray:
    """(..., 2) unit tangents of polyline ``points`` at arc lengths ``at`` (the segment's direction)."""
    seg = np.diff(points, axis=0)
    norm = np.linalg.norm(seg, axis=1, keepdims=True)
    unit = seg / np.maximum(norm, 1e-9)
    k = np.clip(np.searchsorted(s, at.reshape(-1), side="right") - 1, 0, len(seg) - 1)
    return unit[k].reshape((*at.shape, 2))


def project_to_polyline(points: np.ndarray, s: np.ndarray, xy: np.ndarray) -> tuple[float, float]:
    """Arc length [m] and distance [m] of the nearest point of polyline ``points`` to ``xy`` (2,)."""
    a, b = points[:-1], points[1:]
    d = b - a
    dd = np.maximum(np.einsum("ij,ij->i", d, d), 1e-12)
    t = np.clip(np.einsum("ij,ij->i", xy - a, d) / dd, 0.0, 1.0)
    proj = a + t[:, None] * d
    dist = np.linalg.norm(proj - xy, axis=1)
    k = int(np.argmin(dist))
    return float(s[k] + t[k] * np.sqrt(dd[k])), float(dist[k])
