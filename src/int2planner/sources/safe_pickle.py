"""A restricted unpickler for untrusted pickles of plain data (numpy arrays in builtin containers).

ScenarioNet's unified scenario files are pickled dicts of numpy arrays. Plain ``pickle.load`` on
such a file runs whatever callable the file names, so a downloaded file could execute code.
:class:`SafeUnpickler` resolves only the few globals that rebuild numpy arrays, dtypes and
scalars, builtin containers (including ``collections.OrderedDict`` and ``collections.defaultdict``
whose factory is a builtin type: ScenarioNet's Waymo files hold ``defaultdict(int, ...)``), and
the latin1 ``_codecs.encode`` that old protocols use for bytes. Every other global raises
:class:`UnsafePickleError` *before* anything is called, so nothing named by the file is
executed. Builtin containers (dict, list, tuple, str, bytes, numbers, bool, None) come from
pickle opcodes and need no globals at all.

**Allocation budget.** A few bytes of pickle can ask an admitted constructor for gigabytes
(``bytearray(8 << 30)``, ``list(range(10**9))``, an object array of shape ``(10**9,)``). Every
constructor that takes a length or a shape is charged, *before* it runs, the bytes it would
allocate, against a budget of :data:`ALLOC_FACTOR` x the pickle's size + :data:`ALLOC_SLACK`;
a call over the budget raises :class:`UnsafePickleError`. Arrays rebuilt from their pickled bytes
are charged too (their size is also checked against the state they come with). Types that are
only ever defaultdict factories (``int``, ``float``, ``str``, ...) resolve to markers that refuse
to be called. Containers nested deeper than :data:`MAX_DEPTH` are refused.
"""

from __future__ import annotations

import _compat_pickle
import builtins
import collections
import io
import math
import os
import pickle
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

try:  # numpy >= 2: the implementation lives in numpy._core; numpy.core is a deprecated alias
    from numpy._core import multiarray as _multiarray
    from numpy._core import numeric as _numeric
except ImportError:  # pragma: no cover - numpy 1.x
    from numpy.core import multiarray as _multiarray  # type: ignore[no-redef]
    from numpy.core import numeric as _numeric  # type: ignore[no-redef]

ALLOC_FACTOR = 16
ALLOC_SLACK = 1 << 20  # 1 MiB
ITEM_BYTES = 64  # charged per element a container constructor creates (pointer + small object)
MAX_DEPTH = 100


class UnsafePickleError(pickle.UnpicklingError):
    """The pickle referenced a global outside the allow-list, or asked for too much memory."""


class _Marker:
    """A global admitted as a value only (an argument, a defaultdict factory), never as a call."""

    def __init__(self, name: str, obj: Any):
        self.name = name
        self.obj = obj

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        raise UnsafePickleError(f"{self.name} may not be called by a pickle")

    def __repr__(self) -> str:
        return f"<{self.name}>"


_NDARRAY = _Marker("numpy.ndarray", np.ndarray)
_FACTORY_ONLY = {
    name: _Marker(f"builtins.{name}", getattr(builtins, name)) for name in ("int", "float", "str", "bool")
}
_FACTORIES: set[Any] = {list, dict, set, frozenset, tuple, bytes, bytearray, collections.OrderedDict}
_FACTORIES |= {m.obj for m in _FACTORY_ONLY.values()}


class _Sized:
    """A builtin container type, called with its size charged first (``per_item`` bytes each)."""

    def __init__(self, obj: type, per_item: int, charge: Callable[[int, str], None]):
        self.obj = obj
        self.per_item = per_item
        self.charge = charge

    def __call__(self, *args: Any) -> Any:
        if args:
            x = args[0]
            n = x if isinstance(x, int) and self.obj in (bytes, bytearray) else _items(x)
            self.charge(n * self.per_item, f"{self.obj.__name__}()")
        return self.obj(*args)


class _PickledArray(np.ndarray):
    """The ndarray subtype :func:`numpy.core.multiarray._reconstruct` builds during loading, so that
    the state it is given (shape, dtype) is charged before numpy allocates it; turned back into
    plain ndarrays once the pickle is loaded."""

    _charge: Callable[[int, str], None]

    def __setstate__(self, state: Any) -> None:
        if not isinstance(state, tuple) or len(state) not in (4, 5):
            raise UnsafePickleError("malformed ndarray state")
        shape, dtype, data = state[-4], state[-3], state[-1]
        nbytes = _shape_bytes(shape, dtype, "ndarray state")
        if dtype.hasobject:
            if not isinstance(data, list) or len(data) != nbytes // max(dtype.itemsize, 1):
                raise UnsafePickleError("ndarray state: object array data does not match its shape")
        elif not isinstance(data, bytes | bytearray) or len(data) != nbytes:
            raise UnsafePickleError("ndarray state: data size does not match its shape and dtype")
        type(self)._charge(nbytes, "ndarray state")
        super().__setstate__(state)


def _shape_bytes(shape: Any, dtype: Any, what: str) -> int:
    if not isinstance(shape, tuple) or not all(isinstance(d, int) and d >= 0 for d in shape):
        raise UnsafePickleError(f"{what}: shape {shape!r} is not a tuple of sizes")
    if not isinstance(dtype, np.dtype):
        raise UnsafePickleError(f"{what}: dtype {dtype!r} is not a numpy dtype")
    return math.prod(shape) * dtype.itemsize


def _items(x: Any) -> int:
    """How many elements a container constructor would make from ``x``."""
    if isinstance(x, range):
        return len(x)  # lazily huge: the reason for the budget
    if isinstance(x, np.ndarray):
        return int(x.size)
    try:
        return len(x)
    except TypeError:
        raise UnsafePickleError(f"cannot size an argument of type {type(x).__name__}") from None


class SafeUnpickler(pickle.Unpickler):
    """``pickle.Unpickler`` whose ``find_class`` admits only numpy-array and container globals,
    with every sized constructor charged against ``budget`` bytes."""

    def __init__(self, file: Any, budget: int):
        super().__init__(file)
        self.budget = budget
        self.used = 0
        self._allowed = self._allow_list()

    def _charge(self, nbytes: int, what: str) -> None:
        if nbytes < 0 or self.used + nbytes > self.budget:
            raise UnsafePickleError(
                f"{what} would allocate {nbytes} bytes, over this pickle's budget of {self.budget} "
                f"({ALLOC_FACTOR} x its size + {ALLOC_SLACK})"
            )
        self.used += nbytes

    def _allow_list(self) -> dict[tuple[str, str], Any]:
        charge = self._charge

        class Array(_PickledArray):
            _charge = staticmethod(charge)

        def make_range(*args: Any) -> range:
            if not all(isinstance(a, int) for a in args):
                raise UnsafePickleError("range() arguments must be integers")
            r = range(*args)
            try:
                n = len(r)
            except OverflowError:
                raise UnsafePickleError("range() is too long") from None
            charge(n * 8, "range()")
            return r

        def reconstruct(subtype: Any, shape: Any, dtype: Any) -> np.ndarray:
            if subtype is not _NDARRAY:
                raise UnsafePickleError("_reconstruct: only numpy.ndarray may be rebuilt")
            if not isinstance(shape, tuple) or not all(isinstance(d, int) and d >= 0 for d in shape):
                raise UnsafePickleError(f"_reconstruct: shape {shape!r} is not a tuple of sizes")
            charge(math.prod(shape) * np.dtype(dtype).itemsize, "_reconstruct()")
            return _multiarray._reconstruct(Array, shape, dtype)

        def frombuffer(buf: Any, dtype: Any, shape: Any, order: Any) -> np.ndarray:
            if not isinstance(buf, bytes | bytearray | pickle.PickleBuffer):
                raise UnsafePickleError("_frombuffer: the buffer must be bytes")
            nbytes = _shape_bytes(tuple(shape) if isinstance(shape, list) else shape, dtype, "_frombuffer()")
            if dtype.hasobject or nbytes != memoryview(buf).nbytes:
                raise UnsafePickleError("_frombuffer: buffer size does not match shape and dtype")
            return _numeric._frombuffer(buf, dtype, shape, order)

        def scalar(dtype: Any, *data: Any) -> Any:
            if not isinstance(dtype, np.dtype) or dtype.hasobject:
                raise UnsafePickleError("scalar: only non-object numpy dtypes are allowed")
            if len(data) != 1 or not isinstance(data[0], bytes) or len(data[0]) != dtype.itemsize:
                raise UnsafePickleError("scalar: data size does not match its dtype")
            return _multiarray.scalar(dtype, *data)

        def defaultdict(factory: Any = None, *args: Any) -> collections.defaultdict:
            if isinstance(factory, _Marker | _Sized):
                factory = factory.obj
            if factory is not None and factory not in _FACTORIES:
                raise UnsafePickleError(f"defaultdict factory {factory!r} is not a builtin type")
            if args:
                charge(_items(args[0]) * ITEM_BYTES, "defaultdict()")
            return collections.defaultdict(factory, *args)

        def latin1_encode(text: Any, encoding: str = "utf-8", errors: str = "strict") -> bytes:
            """Protocols 0-2 spell bytes as ``_codecs.encode(str, 'latin1')``: that and nothing else."""
            if not isinstance(text, str) or encoding not in ("latin1", "latin-1") or errors != "strict":
                raise UnsafePickleError(f"_codecs.encode is allowed only for latin1 text, got {encoding!r}")
            return text.encode("latin1")

        allowed: dict[tuple[str, str], Any] = {}
        for mod in ("numpy.core.multiarray", "numpy._core.multiarray"):
            allowed[(mod, "_reconstruct")] = reconstruct
            allowed[(mod, "scalar")] = scalar
        for mod in ("numpy", "numpy.core.numeric", "numpy._core.numeric"):
            allowed[(mod, "ndarray")] = _NDARRAY
            allowed[(mod, "dtype")] = np.dtype
        for mod in ("numpy.core.numeric", "numpy._core.numeric"):
            allowed[(mod, "_frombuffer")] = frombuffer  # protocol 5 arrays
        for kind in (list, tuple, set, frozenset, dict):
            allowed[("builtins", kind.__name__)] = _Sized(kind, ITEM_BYTES, charge)
        for kind in (bytes, bytearray):
            allowed[("builtins", kind.__name__)] = _Sized(kind, 1, charge)
        allowed[("builtins", "range")] = make_range
        allowed[("builtins", "complex")] = complex
        allowed[("builtins", "slice")] = slice
        for name, marker in _FACTORY_ONLY.items():
            allowed[("builtins", name)] = marker
        allowed[("collections", "OrderedDict")] = _Sized(collections.OrderedDict, ITEM_BYTES, charge)
        allowed[("collections", "defaultdict")] = defaultdict
        allowed[("_codecs", "encode")] = latin1_encode
        return allowed

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in _compat_pickle.NAME_MAPPING:  # Python 2 names (protocols 0-2)
            module, name = _compat_pickle.NAME_MAPPING[(module, name)]
        elif module in _compat_pickle.IMPORT_MAPPING:
            module = _compat_pickle.IMPORT_MAPPING[module]
        obj = self._allowed.get((module, name))
        if obj is None:
            raise UnsafePickleError(f"disallowed global {module}.{name}")
        return obj

    def persistent_load(self, pid: Any) -> Any:
        raise UnsafePickleError("persistent ids are not allowed")


def _plain(obj: Any, depth: int = 0, seen: dict[int, Any] | None = None) -> Any:
    """``obj`` with every loading-time array subtype replaced by a plain ndarray (in place for
    mutable containers); refuses nesting deeper than :data:`MAX_DEPTH`."""
    if depth > MAX_DEPTH:
        raise UnsafePickleError(f"containers nested deeper than {MAX_DEPTH} levels")
    if isinstance(obj, str | bytes | int | float | bool | complex | range | slice) or obj is None:
        return obj
    seen = {} if seen is None else seen
    key = id(obj)
    if key in seen:
        return seen[key]
    if isinstance(obj, np.ndarray):
        out = obj.view(np.ndarray) if type(obj) is not np.ndarray else obj
        seen[key] = out
        if out.dtype.hasobject and out.dtype.names is None:
            for idx in np.ndindex(out.shape):
                v = out[idx]
                new = _plain(v, depth + 1, seen)
                if new is not v:
                    out[idx] = new
        return out
    seen[key] = obj
    if isinstance(obj, dict):
        for k in list(obj):
            obj[k] = _plain(obj[k], depth + 1, seen)
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            obj[i] = _plain(v, depth + 1, seen)
    elif isinstance(obj, tuple):
        items = tuple(_plain(v, depth + 1, seen) for v in obj)
        if any(a is not b for a, b in zip(items, obj)):
            seen[key] = items
            return items
    elif isinstance(obj, set | frozenset):
        for v in obj:
            _plain(v, depth + 1, seen)  # hashable members hold no arrays; checked for depth only
    return obj


def budget_for(size: int) -> int:
    """The allocation budget [bytes] of a pickle of ``size`` bytes."""
    return ALLOC_FACTOR * size + ALLOC_SLACK


def safe_loads(data: bytes) -> Any:
    """Unpickle ``data`` with :class:`SafeUnpickler`."""
    return _plain(SafeUnpickler(io.BytesIO(data), budget_for(len(data))).load())


def safe_load(path: Path | str) -> Any:
    """Unpickle the file at ``path`` with :class:`SafeUnpickler`."""
    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        return _plain(SafeUnpickler(io.BytesIO(f.read()), budget_for(size)).load())
