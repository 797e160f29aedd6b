"""The LightningModule: loss, AdamW, validation metrics; the network itself stays a plain nn.Module."""

from __future__ import annotations

from typing import Any

import lightning.pytorch as pl
import torch
from torchmetrics import MeanMetric

from int2planner.features.augment import ego_state_dropout
from int2planner.features.batch import FeatureBatch
from int2planner.model.config import Int2PlannerConfig
from int2planner.model.loss import int2planner_loss
from int2planner.model.metrics import open_loop_metrics
from int2planner.model.network import Int2PlannerModel
from int2planner.training.schedule import LR_SCHEDULES, lr_factor

METRIC_NAMES = ("plan_ade", "plan_fde", "cv_ade", "pred_minade6", "pred_minfde6")


class Int2PlannerModule(pl.LightningModule):
    """Trains :class:`Int2PlannerModel` with the paper's loss and AdamW (lr 1e-4, wd 0.01)."""

    def __init__(
        self,
        config: dict[str, Any],
        lr: float = 1e-4,
        weight_decay: float = 0.01,
        lr_schedule: str = "constant",
        total_steps: int = 1,
        warmup_steps: int = 0,
        ego_dropout: float = 0.0,
        state_perturbation: float = 0.0,
    ):
        super().__init__()
        if lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"lr_schedule {lr_schedule!r}: expected one of {', '.join(LR_SCHEDULES)}")
        # Plain JSON types only, so checkpoints load with torch.load(weights_only=True).
        self.save_hyperparameters(
            {
                "config": config,
                "lr": float(lr),
                "weight_decay": float(weight_decay),
                "lr_schedule": lr_schedule,
                "total_steps": int(total_steps),
                "warmup_steps": int(warmup_steps),
                "ego_dropout": float(ego_dropout),
                # applied by the data stream; kept here so that a resume checks it did not change
                "state_perturbation": float(state_perturbation),
            }
        )
        self.config = Int2PlannerConfig.from_dict(config)
        self.model = Int2PlannerModel(self.config)
        self.val_metrics = torch.nn.ModuleDict({name: MeanMetric() for name in METRIC_NAMES})

    def forward(self, batch: FeatureBatch):  # type: ignore[override]
        return self.model(batch)

    def transfer_batch_to_device(self, batch: Any, device: torch.device, dataloader_idx: int) -> Any:
        return (
            batch.to(device)
            if isinstance(batch, FeatureBatch)
            else super().transfer_batch_to_device(batch, device, dataloader_idx)
        )

    def training_step(self, batch: FeatureBatch, batch_idx: int) -> torch.Tensor:
        p = float(self.hparams.get("ego_dropout", 0.0))
        if p > 0:  # the same draw for the same step, so a resumed run repeats it exactly
            gen = torch.Generator().manual_seed(1_000_003 * int(self.global_step) + 17)
            batch = ego_state_dropout(batch, p, gen)
        terms = int2planner_loss(self.model(batch, all_iterations=True), batch, self.config.loss)
        b = batch.batch_size
        self.log("train/loss", terms["loss"], prog_bar=True, batch_size=b)
        self.log_dict({f"train/{k}": v for k, v in terms.items() if k != "loss"}, batch_size=b)
        return terms["loss"]

    def validation_step(self, batch: FeatureBatch, batch_idx: int) -> None:
        out = self.model(batch, all_iterations=True)
        terms = int2planner_loss(out, batch, self.config.loss)
        self.log("val/loss", terms["loss"], batch_size=batch.batch_size, sync_dist=True)
        for name, values in open_loop_metrics(out, batch).items():
            if values.numel():
                self.val_metrics[name].update(values)

    def on_validation_epoch_end(self) -> None:
        for name, metric in self.val_metrics.items():
            # every rank takes the same branch (compute() is a collective under DDP): decide on the
            # update count summed over ranks, not on this rank's, which may be 0
            count = torch.tensor(float(metric.update_count), device=self.device)
            if self.trainer.world_size > 1:
                count = self.all_gather(count).sum()
            if count > 0:
                self.log(f"val/{name}", metric.compute(), prog_bar=name == "plan_ade")
            metric.reset()

    def configure_optimizers(self) -> Any:
        opt = torch.optim.AdamW(
            self.model.parameters(), lr=self.hparams["lr"], weight_decay=self.hparams["weight_decay"]
        )
        if self.hparams["lr_schedule"] == "constant":
            return opt
        hp = self.hparams
        sched = torch.optim.lr_scheduler.LambdaLR(
            opt, lambda step: lr_factor(step, hp["lr_schedule"], hp["total_steps"], hp["warmup_steps"])
        )
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}
