"""Saving and loading a trained model: ``model.safetensors`` + ``config.json`` + ``intentions.npz``.

safetensors holds tensors only (nothing in it can execute code); the config is plain JSON.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from int2planner.errors import InputError
from int2planner.features.intentions import IntentionPoints
from int2planner.model.config import Int2PlannerConfig
from int2planner.model.network import Int2PlannerModel

WEIGHTS = "model.safetensors"
CONFIG = "config.json"
INTENTIONS = "intentions.npz"


@dataclass(frozen=True)
class LoadedModel:
    model: Int2PlannerModel
    config: Int2PlannerConfig
    intentions: IntentionPoints


def save_model(
    out_dir: Path | str, model: Int2PlannerModel, config: Int2PlannerConfig, intentions: IntentionPoints
) -> Path:
    """Write the three files into ``out_dir``; returns the weights' path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    save_file(state, str(out / WEIGHTS), metadata={"format": "int2planner", "preset": config.name})
    (out / CONFIG).write_text(config.to_json())
    intentions.save(out / INTENTIONS)
    return out / WEIGHTS


def load_model(path: Path | str, map_location: str | torch.device = "cpu") -> LoadedModel:
    """Load from a folder holding the three files, or from the ``.safetensors`` file inside it."""
    path = Path(path)
    folder = path.parent if path.suffix == ".safetensors" else path
    weights = path if path.suffix == ".safetensors" else folder / WEIGHTS
    for f in (weights, folder / CONFIG, folder / INTENTIONS):
        if not f.is_file():
            raise InputError(
                f"--checkpoint {path}: missing {f.name} (expected {WEIGHTS}, {CONFIG}, {INTENTIONS})"
            )
    try:
        config = Int2PlannerConfig.from_dict(json.loads((folder / CONFIG).read_text()))
    except (json.JSONDecodeError, ValueError) as e:
        raise InputError(f"{folder / CONFIG}: bad model config ({e})") from None
    model = Int2PlannerModel(config)
    try:
        state = load_file(str(weights), device=str(map_location))
        model.load_state_dict(state, strict=True)
    except (RuntimeError, OSError) as e:
        raise InputError(f"{weights}: weights do not fit the config ({str(e).splitlines()[0]})") from None
    model.eval()
    return LoadedModel(model=model, config=config, intentions=IntentionPoints.load(folder / INTENTIONS))
