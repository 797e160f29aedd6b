"""Training with PyTorch Lightning: streaming data, the LightningModule, resumable runs."""

from int2planner.training.train import TrainConfig, TrainResult, fit_intentions, train

__all__ = ["TrainConfig", "TrainResult", "fit_intentions", "train"]
