"""Planners by name (the ``--planner`` flag): one constructor per name, lazy imports.

Besides the built-in names, ``--planner package.module:Class`` loads a user's planner, as nuPlan's
configs do with ``_target_``: ``Class`` (or any callable) is called with no argument, or with the
checkpoint path when ``--checkpoint`` is given, and must return a :class:`Planner`. The module is
imported from ``sys.path``, and from the current directory when it is not found there (console
scripts do not put the current directory on ``sys.path``).
"""

from __future__ import annotations

import importlib
import os
import sys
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


def _int2planner(checkpoint: Path | None, runtime: str = "torch", onnx: Path | None = None) -> Planner:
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
        return module.Int2Planner(checkpoint, runtime=runtime, onnx=onnx)
    except (FileNotFoundError, IsADirectoryError, KeyError, ValueError) as e:
        raise InputError(f"--checkpoint {checkpoint}: cannot be loaded ({e})") from None


def _int2planner_hybrid(checkpoint: Path | None, runtime: str = "torch", onnx: Path | None = None) -> Planner:
    from int2planner.planners.int2planner_hybrid import Int2PlannerHybrid

    model = _int2planner(checkpoint, runtime, onnx)
    return Int2PlannerHybrid(model)  # type: ignore[arg-type]


PLANNERS: dict[str, Callable[[Path | None], Planner]] = {
    "log_replay": _log_replay,
    "constant_velocity": _constant_velocity,
    "idm": _idm,
    "pdm_closed": _pdm_closed,
    "int2planner": _int2planner,
    "int2planner_hybrid": _int2planner_hybrid,
}

LEARNED = {"int2planner", "int2planner_hybrid"}


def _import_module(module: str, flag: str):
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as e:
        top = module.split(".")[0]
        if e.name != top or os.getcwd() in sys.path:
            raise InputError(f"{flag}: cannot import {module} ({e})") from None
    sys.path.append(os.getcwd())  # the user's own module, next to where the command runs
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as e:
        raise InputError(f"{flag}: cannot import {module} ({e}); is it on PYTHONPATH?") from None


def load_user_planner(target: str, checkpoint: Path | str | None = None) -> Planner:
    """The planner ``package.module:Class`` (see the module docstring).

    Raises :class:`InputError` when the module cannot be imported, has no such attribute, or the
    attribute does not make a :class:`Planner`. Errors raised while the user's module is imported
    or the planner is built are the user's code's and are reported with their type and message.
    """
    flag = f"--planner {target}"
    module, _, attr = target.partition(":")
    if not module or not attr:
        raise InputError(f"{flag}: expected package.module:Class")
    try:
        mod = _import_module(module, flag)
    except InputError:
        raise
    except Exception as e:  # the user's module failed while being imported
        raise InputError(f"{flag}: importing {module} failed ({type(e).__name__}: {e})") from None
    factory = mod
    for part in attr.split("."):
        if not hasattr(factory, part):
            raise InputError(f"{flag}: {module} has no attribute {attr}")
        factory = getattr(factory, part)
    if not callable(factory):
        raise InputError(f"{flag}: {attr} is not a class or callable")
    try:
        planner = factory() if checkpoint is None else factory(str(checkpoint))
    except InputError:
        raise
    except Exception as e:
        raise InputError(f"{flag}: building the planner failed ({type(e).__name__}: {e})") from None
    if not isinstance(planner, Planner):
        raise InputError(
            f"{flag}: {attr} made a {type(planner).__name__}, not an int2planner.planners.base.Planner"
        )
    return planner


def make_planner(
    name: str, checkpoint: Path | str | None = None, runtime: str = "torch", onnx: Path | str | None = None
) -> Planner:
    """A fresh planner called ``name`` (a built-in name or ``package.module:Class``);
    ``checkpoint`` only for learned planners (passed to a user's class when given). ``runtime``
    (``torch`` or ``onnx``) and ``onnx`` (an exported file): how ``int2planner`` runs its network.

    Raises :class:`InputError` for unknown names (listing the valid ones), for a checkpoint
    given to a rule-based planner and for a missing checkpoint.
    """
    if runtime != "torch" or onnx is not None:
        if name not in LEARNED:
            flag = f"--runtime {runtime}" if runtime != "torch" else "--onnx"
            raise InputError(
                f"{flag}: only planners {' and '.join(sorted(LEARNED))} run a network, not {name}"
            )
        build = _int2planner_hybrid if name == "int2planner_hybrid" else _int2planner
        return build(
            None if checkpoint is None else Path(checkpoint), runtime, None if onnx is None else Path(onnx)
        )
    if ":" in name:
        return load_user_planner(name, checkpoint)
    if name not in PLANNERS:
        raise InputError(
            f"--planner {name}: unknown planner; valid names: {', '.join(PLANNERS)} or package.module:Class"
        )
    if checkpoint is not None and name not in LEARNED:
        raise InputError(f"--checkpoint: planner {name} takes no checkpoint")
    return PLANNERS[name](None if checkpoint is None else Path(checkpoint))
