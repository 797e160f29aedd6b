"""Locating and calling the SUMO binaries and tools shipped by the ``eclipse-sumo`` wheel."""

from __future__ import annotations

import os
import subprocess
import sys
from functools import lru_cache
from pathlib import Path

from int2planner.errors import InputError
from int2planner.procs import preexec_die_with_parent


@lru_cache(maxsize=1)
def sumo_home() -> Path:
    """SUMO_HOME of the installed ``eclipse-sumo`` package (the environment variable wins)."""
    env = os.environ.get("SUMO_HOME")
    if env and (Path(env) / "bin").is_dir():
        return Path(env)
    import sumo  # the eclipse-sumo wheel

    return Path(sumo.SUMO_HOME)


def sumo_env() -> dict[str, str]:
    env = dict(os.environ)
    env["SUMO_HOME"] = str(sumo_home())
    return env


def binary(name: str) -> str:
    path = sumo_home() / "bin" / name
    if not path.exists():
        raise RuntimeError(f"SUMO binary {name} not found under {sumo_home()}")
    return str(path)


def tool(name: str) -> str:
    path = sumo_home() / "tools" / name
    if not path.exists():
        raise RuntimeError(f"SUMO tool {name} not found under {sumo_home()}")
    return str(path)


def run(cmd: list[str], what: str, input_error: bool = False, cwd: Path | None = None) -> str:
    """Run a SUMO program; raise (InputError if ``input_error``) with its last error line.
    The program ends with this process (:func:`~int2planner.procs.preexec_die_with_parent`)."""
    proc = subprocess.run(
        cmd, capture_output=True, text=True, env=sumo_env(), cwd=cwd, preexec_fn=preexec_die_with_parent()
    )
    if proc.returncode != 0:
        lines = [ln for ln in (proc.stderr + proc.stdout).splitlines() if ln.strip()]
        errors = [ln for ln in lines if "error" in ln.lower()] or lines or ["(no output)"]
        msg = f"{what} failed: {errors[-1].strip()}"
        raise InputError(msg) if input_error else RuntimeError(msg)
    return proc.stdout


def run_python_tool(script: str, args: list[str], what: str) -> str:
    return run([sys.executable, tool(script), *args], what)
