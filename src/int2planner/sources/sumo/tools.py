"""Locating and calling the SUMO binaries and tools shipped by the ``eclipse-sumo`` wheel."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from collections.abc import Callable
from functools import lru_cache
from pathlib import Path
from typing import Any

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


# randomTrips in this process: one import, one sumolib parse of each network for all of its calls
_RANDOM_TRIPS: Any = None
_TRIPS_NET: dict[str, Any] = {}  # sha256 of a network file -> its sumolib net (the latest one only)


def _net_for_trips(path: str, read_net: Callable[..., Any]) -> Any:
    """The sumolib net of ``path`` as randomTrips reads it, parsed once per file content."""
    key = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    net = _TRIPS_NET.get(key)
    if net is None:
        net = read_net(path)
        _TRIPS_NET.clear()
        _TRIPS_NET[key] = net
    return net


def _captured_call(args: list[str], stdout: Any = None) -> int:
    """randomTrips' ``subprocess.call`` (its duarouter runs): output captured, ends with us."""
    proc = subprocess.run(
        args, capture_output=True, text=True, env=sumo_env(), preexec_fn=preexec_die_with_parent()
    )
    _CALL_OUTPUT.append(proc.stderr + proc.stdout)
    return proc.returncode


_CALL_OUTPUT: list[str] = []


def random_trips(args: list[str], what: str) -> None:
    """SUMO's ``randomTrips.py`` with ``args``, in this process; raise RuntimeError with its
    last error line on failure (as :func:`run_python_tool` does).

    The same trips as the script run on its own (same options, seed and duarouter validation),
    without its start-up (a Python process, sumolib, the network parsed again for each call) and
    without the route file that ``-r`` asks for (duarouter computing routes nobody loads: SUMO
    routes the trips itself)."""
    global _RANDOM_TRIPS
    import contextlib
    import io
    import random
    import types

    import sumolib

    if _RANDOM_TRIPS is None:
        folder = str(sumo_home() / "tools")
        if folder not in sys.path:
            sys.path.append(folder)
        import randomTrips

        # its duarouter runs: output captured instead of written to our terminal
        randomTrips.subprocess = types.SimpleNamespace(call=_captured_call, DEVNULL=subprocess.DEVNULL)
        _RANDOM_TRIPS = randomTrips
    rt = _RANDOM_TRIPS
    out = io.StringIO()
    state = random.getstate()  # randomTrips seeds the global generator: leave ours as it was
    read_net = sumolib.net.readNet
    _CALL_OUTPUT.clear()
    ok = False
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
            sumolib.net.readNet = lambda path, **kw: (
                read_net(path, **kw) if kw else _net_for_trips(path, read_net)
            )
            try:
                options = rt.get_options(args)
            finally:
                sumolib.net.readNet = read_net
            options.routefile = None  # validation needs none; the routes were never loaded
            ok = bool(rt.main(options))
    except (Exception, SystemExit) as e:  # argparse and randomTrips exit on bad input
        print(f"Error: {e}", file=out)
    finally:
        sumolib.net.readNet = read_net
        random.setstate(state)
    if not ok:
        lines = [ln for ln in (out.getvalue() + "".join(_CALL_OUTPUT)).splitlines() if ln.strip()]
        errors = [ln for ln in lines if "error" in ln.lower()] or lines or ["(no output)"]
        raise RuntimeError(f"{what} failed: {errors[-1].strip()}")
