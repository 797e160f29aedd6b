"""Model configuration (frozen dataclasses) and the registry of named presets.

A preset is one :class:`Int2PlannerConfig`: feature settings + model settings + loss weights. The
paper's ablations are config values (``features.ego_intention``, ``model.route_embedding``,
``model.integrated_prediction``, ``model.iterations``), never copies of the model.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from typing import Any

from int2planner.features.config import EgoIntention, FeatureConfig


@dataclass(frozen=True)
class ModelConfig:
    """Sizes and switches of the network (the paper: d = 128 everywhere, K = 6)."""

    d_model: int = 128
    num_heads: int = 4  # head width 32 (as MTR); faster SDPA kernels than 8 x 16
    ffn_dim: int = 256
    context_layers: int = 3  # self-attention layers of the Context Encoder
    route_layers: int = 1  # self-attention layers of the Route Encoder
    iterations: int = 6  # K, decoder iterations (one decoder layer each)
    point_layers: int = 3  # per-point MLP depth of the PointNet-like encoders
    dropout: float = 0.0
    route_embedding: bool = True  # the Route Encoder and the planning cross-attention into R
    integrated_prediction: bool = True  # predict the other agents (else only the ego is decoded)
    # trajectories as clamped cubic B-splines with this many control points per axis (smooth by
    # construction, headings from their analytic velocity); 0: every point regressed on its own
    # (the bundled checkpoint). The presets use 16 (0.6 s resolution over 8 s).
    trajectory_basis: int = 0

    def __post_init__(self) -> None:
        if self.d_model % self.num_heads:
            raise ValueError(f"d_model {self.d_model} must be a multiple of num_heads {self.num_heads}")
        for name in ("d_model", "num_heads", "ffn_dim", "iterations", "point_layers"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: {getattr(self, name)}, expected >= 1")
        if self.context_layers < 0 or self.route_layers < 0:
            raise ValueError("context_layers and route_layers must be >= 0")
        if self.trajectory_basis != 0 and self.trajectory_basis < 5:
            raise ValueError(f"trajectory_basis: {self.trajectory_basis}, expected 0 or >= 5")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout: {self.dropout}, expected in [0, 1)")


@dataclass(frozen=True)
class LossConfig:
    """Weights of the loss terms (the paper weighs them equally)."""

    plan_regression: float = 1.0
    plan_classification: float = 1.0
    pred_regression: float = 1.0
    pred_classification: float = 1.0


@dataclass(frozen=True)
class Int2PlannerConfig:
    """Everything that defines a trained model; stored as JSON beside its weights."""

    name: str = "paper"
    features: FeatureConfig = field(default_factory=FeatureConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)

    def to_dict(self) -> dict[str, Any]:
        return json.loads(json.dumps(asdict(self)))

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1)

    @staticmethod
    def from_dict(d: dict[str, Any]) -> Int2PlannerConfig:
        """Raises ``ValueError`` naming an unknown key."""
        known = {"name", "features", "model", "loss"}
        extra = set(d) - known
        if extra:
            raise ValueError(f"config: unknown keys {sorted(extra)}")
        try:
            return Int2PlannerConfig(
                name=str(d.get("name", "custom")),
                features=FeatureConfig(**d.get("features", {})),
                model=ModelConfig(**d.get("model", {})),
                loss=LossConfig(**d.get("loss", {})),
            )
        except TypeError as e:
            raise ValueError(f"config: {e}") from None

    def with_ablation(
        self,
        ego_intention: EgoIntention | str | None = None,
        route_embedding: bool | None = None,
        integrated_prediction: bool | None = None,
        iterations: int | None = None,
    ) -> Int2PlannerConfig:
        """A copy with the paper's ablation switches changed (``None`` keeps a value)."""
        feats = (
            self.features if ego_intention is None else replace(self.features, ego_intention=ego_intention)
        )
        changes: dict[str, Any] = {}
        if route_embedding is not None:
            changes["route_embedding"] = route_embedding
        if integrated_prediction is not None:
            changes["integrated_prediction"] = integrated_prediction
        if iterations is not None:
            changes["iterations"] = iterations
        return replace(self, features=feats, model=replace(self.model, **changes))


_PRESETS: dict[str, Callable[[], Int2PlannerConfig]] = {}
PRESET_BASIS = 16  # B-spline control points per axis of every preset


def register_preset(
    name: str,
) -> Callable[[Callable[[], Int2PlannerConfig]], Callable[[], Int2PlannerConfig]]:
    """Register a preset factory under ``name`` (duplicates are refused)."""

    def deco(fn: Callable[[], Int2PlannerConfig]) -> Callable[[], Int2PlannerConfig]:
        if name in _PRESETS:
            raise ValueError(f"preset {name!r} is already registered")
        _PRESETS[name] = fn
        return fn

    return deco


def preset_names() -> list[str]:
    return sorted(_PRESETS)


def get_preset(name: str) -> Int2PlannerConfig:
    """The preset called ``name``; ``KeyError`` lists the valid names."""
    if name not in _PRESETS:
        raise KeyError(f"unknown preset {name!r}; valid: {', '.join(preset_names())}")
    return _PRESETS[name]()


@register_preset("paper")
def _paper() -> Int2PlannerConfig:
    """The paper's nuPlan setting: d = 128, K = 6, N_q = 64, d_r = 4 m, map range ~200 m."""
    return Int2PlannerConfig(name="paper", model=ModelConfig(trajectory_basis=PRESET_BASIS))


@register_preset("cpu")
def _cpu() -> Int2PlannerConfig:
    """Smaller, for training on a 2-core CPU: fewer tokens, d = 64, K = 3."""
    return Int2PlannerConfig(
        name="cpu",
        features=FeatureConfig(
            max_agents=32,
            agent_range_m=60.0,
            map_range_m=60.0,
            max_map_polylines=96,
            polyline_points=8,
            max_route_polylines=16,
            route_ahead_m=150.0,
            num_ego_intentions=48,
            intention_range_m=100.0,
        ),
        model=ModelConfig(
            d_model=64,
            num_heads=4,
            ffn_dim=128,
            context_layers=2,
            iterations=3,
            point_layers=2,
            trajectory_basis=PRESET_BASIS,
        ),
    )


@register_preset("tiny")
def _tiny() -> Int2PlannerConfig:
    """For tests: forward and backward in milliseconds."""
    return Int2PlannerConfig(
        name="tiny",
        features=FeatureConfig(
            max_agents=8,
            agent_range_m=60.0,
            map_range_m=60.0,
            max_map_polylines=24,
            polyline_points=6,
            max_route_polylines=8,
            route_ahead_m=100.0,
            num_ego_intentions=16,
            intention_range_m=60.0,
            num_agent_modes=3,
        ),
        model=ModelConfig(
            d_model=32,
            num_heads=2,
            ffn_dim=64,
            context_layers=1,
            iterations=2,
            point_layers=2,
            trajectory_basis=PRESET_BASIS,
        ),
    )
