"""Planners by name (the ``--planner`` flag): one constructor per name, lazy imports."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from int2planner.errors import InputError
from int2planner.planners.base import Planner


def _log_replay(checkpoint: Path | None) -> Planner:
    from int2planner.planners.simple import LogReplayPlanner

    return LogReplayPlanner()


def _constant_velocity(checkpoint: Path | None) -> Planner:
    from int2planner.planners.simple import ConstantVelocityPlanner

    return ConstantVelocityPlanner()


def _idm(checkpoint: Path | None) -> Planner:
    from int2planner.planners.idm import IDMPlanner

    return IDMPlanner()


def _pdm_closed(checkpoint: Path | None) -> Planner:
    from int2planner.planners.pdm_closed import PDMClosedPlanner

    return PDMClosedPlanner()


def _int2planner(checkpoint: Path | None) -> Planner:
    try:
        from int2planner.planners import int2planner as module
    except ImportError as e:
        raise InputError(f"--planner int2planner: the learned planner is not available ({e})") from None
    if checkpoint is None:
        default = getattr(module, "DEFAULT_CHECKPOINT", None)
        if default is None or not Path(default).exists():
            raise InputError(
                "--planner int2planner: no bundled checkpoint is installed yet; pass --checkpoint PATH"
            )
        checkpoint = Path(default)
    if not Path(checkpoint).exists():
        raise InputError(f"--checkpoint {checkpoint}: no such file")
    try:
        return module.Int2Planner(checkpoint)
    except (FileNotFoundError, IsADirectoryError, KeyError, ValueError) as e:
        raise InputError(f"--checkpoint {checkpoint}: cannot be loaded ({e})") from None


PLANNERS: dict[str, Callable[[Path | None], Planner]] = {
    "log_replay": _log_replay,
    "constant_velocity": _constant_velocity,
    "idm": _idm,
    "pdm_closed": _pdm_closed,
    "int2planner": _int2planner,
}

LEARNED = {"int2planner"}


def make_planner(name: str, checkpoint: Path | str | None = None) -> Planner:
    """A fresh planner called ``name``; ``checkpoint`` only for learned planners.

    Raises :class:`InputError` for unknown names (listing the valid ones), for a checkpoint
    given to a rule-based planner and for a missing checkpoint.
    """
    if name not in PLANNERS:
        raise InputError(f"--planner {name}: unknown planner; valid names: {', '.join(PLANNERS)}")
    if checkpoint is not None and name not in LEARNED:
        raise InputError(f"--checkpoint: planner {name} takes no checkpoint")
    return PLANNERS[name](None if checkpoint is None else Path(checkpoint))
