"""The one feature path: planner inputs (recorded or simulated) -> padded, named model inputs."""

from int2planner.features.batch import FeatureBatch, collate
from int2planner.features.builder import EGO_ROW, FeatureBuilder, PlannerFeatures, PlannerTargets
from int2planner.features.columns import AgentFeature, MapFeature, RouteFeature
from int2planner.features.config import EgoIntention, FeatureConfig
from int2planner.features.intentions import IntentionPoints, fit_intention_points, route_intention_points

__all__ = [
    "EGO_ROW",
    "AgentFeature",
    "EgoIntention",
    "FeatureBatch",
    "FeatureBuilder",
    "FeatureConfig",
    "IntentionPoints",
    "MapFeature",
    "PlannerFeatures",
    "PlannerTargets",
    "RouteFeature",
    "collate",
    "fit_intention_points",
    "route_intention_points",
]
