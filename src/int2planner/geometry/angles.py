"""Angles: the one wrapping convention of the package."""

from __future__ import annotations

import numpy as np


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Angles [rad] wrapped to (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=np.float64), 2 * np.pi)


def angle_diff(a: np.ndarray | float, b: np.ndarray | float) -> np.ndarray:
    """``a - b`` [rad] wrapped to (-pi, pi]."""
    return wrap_angle(np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64))
