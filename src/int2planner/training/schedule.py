"""Learning-rate schedules (plain functions, so configs can be checked without importing Lightning)."""

from __future__ import annotations

import math

LR_SCHEDULES = ("constant", "cosine")


def lr_factor(step: int, schedule: str, total_steps: int, warmup_steps: int, final: float = 0.01) -> float:
    """Multiplier of the base learning rate at optimizer step ``step`` (0-based).

    ``constant``: 1 (the paper's AdamW at a fixed lr). ``cosine``: linear warm-up over
    ``warmup_steps``, then a half cosine from 1 down to ``final`` at ``total_steps``.
    """
    if schedule == "constant":
        return 1.0
    if step < warmup_steps:
        return (step + 1) / warmup_steps
    span = max(1, total_steps - warmup_steps)
    progress = min(1.0, (step - warmup_steps) / span)
    return final + (1.0 - final) * 0.5 * (1.0 + math.cos(math.pi * progress))
