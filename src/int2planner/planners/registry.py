"""Planners by name (the ``--planner`` flag): one constructor per name, lazy imports.

Besides the built-in names, ``--planner package.module:Class`` loads a user's planner, as nuPlan's
configs do with ``_target_``: ``Class`` (or any callable) is called with no argument, or with the
checkpoint path when ``--checkpoint`` is given, and must return a :class:`Planner`. The module is
imported from ``sys.path``, and from the current directory when it is not found there (console
scripts do not put the current directory on ``sys.path``).
"""

from __future__ import annotations

import dataclasses
import importlib
import os
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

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


def _pdm_closed(checkpoint: Path | None, config: Any = None) -> Planner:
    from int2planner.planners.pdm_closed import PDMClosedPlanner

    return PDMClosedPlanner(config)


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


def _int2planner_hybrid(
    checkpoint: Path | None, runtime: str = "torch", onnx: Path | None = None, config: Any = None
) -> Planner:
    from int2planner.planners.int2planner_hybrid import Int2PlannerHybrid

    model = _int2planner(checkpoint, runtime, onnx)
    return Int2PlannerHybrid(model, config)  # type: ignore[arg-type]


PLANNERS: dict[str, Callable[..., Planner]] = {  # (checkpoint) or, for CONFIGURABLE, (checkpoint, config=)
    "log_replay": _log_replay,
    "constant_velocity": _constant_velocity,
    "idm": _idm,
    "pdm_closed": _pdm_closed,
    "int2planner": _int2planner,
    "int2planner_hybrid": _int2planner_hybrid,
}

LEARNED = {"int2planner", "int2planner_hybrid"}

# planners whose settings ``--planner-option KEY=VALUE`` sets: (module, config dataclass)
CONFIGURABLE = {
    "int2planner_hybrid": ("int2planner.planners.int2planner_hybrid", "HybridConfig"),
    "pdm_closed": ("int2planner.planners.pdm_closed", "PDMConfig"),
}
_SCALARS: dict[str, Callable[[str], Any]] = {"int": int, "float": float, "str": str}


def _as_bool(text: str) -> bool:
    if text.lower() in ("1", "true", "yes", "on"):
        return True
    if text.lower() in ("0", "false", "no", "off"):
        return False
    raise ValueError(f"{text!r} is not a boolean (true/false)")


def _type_name(annotation: Any) -> str:
    """``"int"`` for ``int`` or the string ``"int"`` (modules with postponed annotations)."""
    return annotation if isinstance(annotation, str) else getattr(annotation, "__name__", "")


def planner_config(name: str, options: Mapping[str, str]) -> Any:
    """The config dataclass of planner ``name`` with ``options`` (field name -> text) set, each
    converted to its field's type (int, float, str or bool). Raises :class:`InputError` for a
    planner without settings, an unknown field (listing the valid ones) or a bad value."""
    if name not in CONFIGURABLE:
        raise InputError(
            f"--planner-option: planner {name} has no settings; only {', '.join(CONFIGURABLE)} do"
        )
    module, cls_name = CONFIGURABLE[name]
    cls = getattr(importlib.import_module(module), cls_name)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    values: dict[str, Any] = {}
    for key, text in options.items():
        f = fields.get(key)
        kind = _type_name(f.type) if f is not None else ""
        parse = _as_bool if kind == "bool" else _SCALARS.get(kind)
        if parse is None:
            settable = sorted(k for k, v in fields.items() if _type_name(v.type) in (*_SCALARS, "bool"))
            raise InputError(f"--planner-option {key}: not a setting of {name}; valid: {', '.join(settable)}")
        try:
            values[key] = parse(text)
        except ValueError as e:
            raise InputError(f"--planner-option {key}={text}: {e}") from None
    try:
        return cls(**values)
    except ValueError as e:
        raise InputError(f"--planner-option: {e}") from None


def parse_options(pairs: tuple[str, ...] | list[str]) -> dict[str, str]:
    """``KEY=VALUE`` texts (the CLI's repeated ``--planner-option``) as a dict, in order."""
    out: dict[str, str] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise InputError(f"--planner-option {pair}: expected KEY=VALUE")
        out[key.strip()] = value.strip()
    return out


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
    name: str,
    checkpoint: Path | str | None = None,
    runtime: str = "torch",
    onnx: Path | str | None = None,
    options: Mapping[str, str] | None = None,
) -> Planner:
    """A fresh planner called ``name`` (a built-in name or ``package.module:Class``);
    ``checkpoint`` only for learned planners (passed to a user's class when given). ``runtime``
    (``torch`` or ``onnx``) and ``onnx`` (an exported file): how ``int2planner`` runs its network.
    ``options``: settings of its config dataclass by field name (:func:`planner_config`).

    Raises :class:`InputError` for unknown names (listing the valid ones), for a checkpoint
    given to a rule-based planner and for a missing checkpoint.
    """
    if runtime != "torch" or onnx is not None:
        if name not in LEARNED:
            flag = f"--runtime {runtime}" if runtime != "torch" else "--onnx"
            raise InputError(
                f"{flag}: only planners {' and '.join(sorted(LEARNED))} run a network, not {name}"
            )
        ck, ox = None if checkpoint is None else Path(checkpoint), None if onnx is None else Path(onnx)
        if name == "int2planner_hybrid":
            return _int2planner_hybrid(ck, runtime, ox, planner_config(name, options) if options else None)
        if options:
            planner_config(name, options)  # raises: the pure network has no settings
        return _int2planner(ck, runtime, ox)
    if ":" in name:
        if options:
            planner_config(name, options)  # raises: a user's planner takes no --planner-option
        return load_user_planner(name, checkpoint)
    if name not in PLANNERS:
        raise InputError(
            f"--planner {name}: unknown planner; valid names: {', '.join(PLANNERS)} or package.module:Class"
        )
    if checkpoint is not None and name not in LEARNED:
        raise InputError(f"--checkpoint: planner {name} takes no checkpoint")
    ck = None if checkpoint is None else Path(checkpoint)
    if options:
        return PLANNERS[name](ck, config=planner_config(name, options))
    return PLANNERS[name](ck)
