"""Ego dynamics, below both planners and simulation: the kinematic bicycle, the fitted reference
and the LQR tracker that follows it."""

from int2planner.dynamics.reference import ReferenceFitConfig, ReferenceProfile, fit_reference
from int2planner.dynamics.tracker import LQRTracker, track
from int2planner.dynamics.vehicle import (
    DT_S,
    NUM_EGO_STATE,
    EgoStateIndex,
    KinematicBicycle,
    VehicleParams,
    state_from_kinematics,
)

__all__ = [
    "DT_S",
    "NUM_EGO_STATE",
    "EgoStateIndex",
    "KinematicBicycle",
    "LQRTracker",
    "ReferenceFitConfig",
    "ReferenceProfile",
    "VehicleParams",
    "fit_reference",
    "state_from_kinematics",
    "track",
]
