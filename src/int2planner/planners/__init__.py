"""Planners behind one interface (:class:`Planner`): learned and rule-based."""

from int2planner.planners.base import (
    HISTORY_STEPS,
    OracleInitialization,
    Planner,
    PlannerInitialization,
    PlannerInput,
    PoseIndex,
    Predictions,
    Trajectory,
    initialization_for,
    planner_initialization_from_scenario,
    planner_input_from_scenario,
)

__all__ = [
    "HISTORY_STEPS",
    "OracleInitialization",
    "Planner",
    "PlannerInitialization",
    "PlannerInput",
    "PoseIndex",
    "Predictions",
    "Trajectory",
    "initialization_for",
    "planner_initialization_from_scenario",
    "planner_input_from_scenario",
]
