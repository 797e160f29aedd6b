"""The Int2Planner network, its loss and its configuration presets."""

from int2planner.model.config import (
    Int2PlannerConfig,
    LossConfig,
    ModelConfig,
    get_preset,
    preset_names,
    register_preset,
)
from int2planner.model.loss import int2planner_loss
from int2planner.model.network import Int2PlannerModel, Int2PlannerOutput, count_parameters

__all__ = [
    "Int2PlannerConfig",
    "Int2PlannerModel",
    "Int2PlannerOutput",
    "LossConfig",
    "ModelConfig",
    "count_parameters",
    "get_preset",
    "int2planner_loss",
    "preset_names",
    "register_preset",
]
