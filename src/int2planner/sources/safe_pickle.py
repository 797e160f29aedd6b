"""A restricted unpickler for untrusted pickles of plain data (numpy arrays in builtin containers).

ScenarioNet's unified scenario files are pickled dicts of numpy arrays. Plain ``pickle.load`` on
such a file runs whatever callable the file names, so a downloaded file could execute code.
:class:`SafeUnpickler` resolves only the few globals that rebuild numpy arrays, dtypes and
scalars (and builtin containers, and the latin1 ``_codecs.encode`` that old protocols use for
bytes); every other global raises :class:`UnsafePickleError` *before*
anything is called, so nothing named by the file is executed. Builtin containers (dict, list,
tuple, str, bytes, numbers, bool, None) come from pickle opcodes and need no globals at all.
"""

from __future__ import annotations

import builtins
import collections
import io
import pickle
from pathlib import Path
from typing import Any

import numpy as np

try:  # numpy >= 2: the implementation lives in numpy._core; numpy.core is a deprecated alias
    from numpy._core import multiarray as _multiarray
    from numpy._core import numeric as _numeric
except ImportError:  # pragma: no cover - numpy 1.x
    from numpy.core import multiarray as _multiarray  # type: ignore[no-redef]
    from numpy.core import numeric as _numeric  # type: ignore[no-redef]


class UnsafePickleError(pickle.UnpicklingError):
    """The pickle referenced a global outside the allow-list."""


# (module, name) as written in a pickle -> the object it stands for. Resolved here, never by
# importing the module the file names.
_ALLOWED: dict[tuple[str, str], Any] = {}
for _mod in ("numpy.core.multiarray", "numpy._core.multiarray"):
    _ALLOWED[(_mod, "_reconstruct")] = _multiarray._reconstruct
    _ALLOWED[(_mod, "scalar")] = _multiarray.scalar
for _mod in ("numpy", "numpy.core.numeric", "numpy._core.numeric"):
    _ALLOWED[(_mod, "ndarray")] = np.ndarray
    _ALLOWED[(_mod, "dtype")] = np.dtype
for _mod in ("numpy.core.numeric", "numpy._core.numeric"):
    _ALLOWED[(_mod, "_frombuffer")] = _numeric._frombuffer  # protocol 5 arrays
for _name in ("set", "frozenset", "list", "dict", "tuple", "complex", "bytearray", "slice", "range"):
    _ALLOWED[("builtins", _name)] = getattr(builtins, _name)
    _ALLOWED[("__builtin__", _name)] = getattr(builtins, _name)
_ALLOWED[("collections", "OrderedDict")] = collections.OrderedDict


def _latin1_encode(text: Any, encoding: str = "utf-8", errors: str = "strict") -> bytes:
    """Protocols 0-2 spell bytes as ``_codecs.encode(str, 'latin1')``: that and nothing else."""
    if not isinstance(text, str) or encoding not in ("latin1", "latin-1") or errors != "strict":
        raise UnsafePickleError(f"_codecs.encode is allowed only for latin1 text, got {encoding!r}")
    return text.encode("latin1")


_ALLOWED[("_codecs", "encode")] = _latin1_encode


class SafeUnpickler(pickle.Unpickler):
    """``pickle.Unpickler`` whose ``find_class`` admits only numpy-array and container globals."""

    def find_class(self, module: str, name: str) -> Any:
        obj = _ALLOWED.get((module, name))
        if obj is None:
            raise UnsafePickleError(f"disallowed global {module}.{name}")
        return obj

    def persistent_load(self, pid: Any) -> Any:
        raise UnsafePickleError("persistent ids are not allowed")


def safe_loads(data: bytes) -> Any:
    """Unpickle ``data`` with :class:`SafeUnpickler`."""
    return SafeUnpickler(io.BytesIO(data)).load()


def safe_load(path: Path | str) -> Any:
    """Unpickle the file at ``path`` with :class:`SafeUnpickler`."""
    with open(path, "rb") as f:
        return SafeUnpickler(f).load()
