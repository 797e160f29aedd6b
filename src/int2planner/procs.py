"""Child processes that end when their parent does.

After ``kill -9`` of ``generate``, ``simulate`` or ``train``, nobody reads what their workers
produce, yet a worker blocked in a SUMO run or on its task queue would live on (holding hundreds
of MB, and keeping multiprocessing's resource tracker alive, which waits for every process that
shares its pipe). Every worker therefore calls :func:`die_with_parent` first:

- Linux: ``prctl(PR_SET_PDEATHSIG, SIGKILL)``: the kernel kills the worker when the thread that
  started it ends (pools and loaders start workers from the main thread), then a check that the
  parent is still the expected process (it may have died before the ``prctl``);
- other POSIX systems: a daemon thread that polls ``os.getppid()`` (an orphan is re-parented).

:func:`preexec_die_with_parent` does the same for the SUMO tools a worker runs (netgenerate,
randomTrips): their own children (randomTrips' duarouter) are not covered and end by themselves.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from functools import lru_cache
from pathlib import Path

PR_SET_PDEATHSIG = 1
POLL_S = 0.5


@lru_cache(maxsize=1)
def _prctl() -> Callable[..., int] | None:
    """libc's ``prctl`` (resolved once, so that a forked child calls it without loading)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        fn = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong]
    fn.restype = ctypes.c_int
    return fn


def _alive(pid: int) -> bool:
    """Whether ``pid`` is a live process (a zombie is not)."""
    stat = Path(f"/proc/{pid}/stat")
    if sys.platform.startswith("linux"):
        try:
            return stat.read_text().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
        except (OSError, IndexError):
            return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _die() -> None:
    os._exit(1)


def _watch(ppid: int) -> None:
    while os.getppid() == ppid:
        time.sleep(POLL_S)
    _die()


def die_with_parent(parent_pid: int) -> None:
    """End this process (SIGKILL) when its parent ends; ``parent_pid``: the pid of the process
    that started it, as that process saw itself (``os.getpid()`` there).

    If the parent is not ``parent_pid`` but ``parent_pid`` is alive, this process was started by
    another one (e.g. a DataLoader handed to another process) and is watched all the same; if
    ``parent_pid`` is gone, it died before this call and this process ends at once."""
    prctl = _prctl()
    kernel = prctl is not None and prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0
    if not kernel and os.name == "posix":
        threading.Thread(target=_watch, args=(os.getppid(),), name="parent-watch", daemon=True).start()
    if os.getppid() != parent_pid and not _alive(parent_pid):
        _die()


def loader_worker_init(parent_pid: int, worker_id: int) -> None:
    """A DataLoader ``worker_init_fn`` (bind ``parent_pid`` with functools.partial)."""
    die_with_parent(parent_pid)


def preexec_die_with_parent() -> Callable[[], None] | None:
    """A ``subprocess`` ``preexec_fn`` that gives the child PR_SET_PDEATHSIG (Linux; else None)."""
    prctl = _prctl()
    if prctl is None:
        return None
    parent = os.getpid()

    def preexec() -> None:
        prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        if os.getppid() != parent:  # the parent died between fork and prctl
            os._exit(1)

    return preexec


__all__ = ["die_with_parent", "loader_worker_init", "preexec_die_with_parent"]
