"""Restricted unpickling for third-party victim files.

A pickle can run arbitrary code, so downloaded victims are never given to a plain
unpickler. :class:`RestrictedUnpickler` resolves only the globals of an explicit allow
list: numpy/torch array reconstructors (real functions) and the classes of dead code
bases (``policy_gradients.*``, old ``gym.*``, SB3's ``VecNormalize``) mapped to
:class:`Inert`, a stand-in that only records its pickled state. Any other global is
refused with an error that names it.
"""

from __future__ import annotations

import codecs
import collections
import io
import pickle
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np
import numpy._core as _np_core  # numpy>=2 (numpy.core is its deprecated alias)

from ...errors import ImapError


class Inert:
    """Stand-in for a pickled object of a class we will not import; keeps its state only."""

    _qualname = "?"

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.args = args

    def __setstate__(self, state: Any) -> None:
        self.state = state

    def __repr__(self) -> str:
        return f"<inert {self._qualname}>"

    def get(self, key: str) -> Any:
        """Attribute ``key`` of the pickled object (``state`` dict entry)."""
        state = getattr(self, "state", None)
        if isinstance(state, tuple) and len(state) == 2 and isinstance(state[1], dict):  # (dict, slots)
            state = {**(state[0] or {}), **state[1]}
        if not isinstance(state, dict) or key not in state:
            raise KeyError(f"{self._qualname} has no field {key!r}")
        return state[key]


def inert(qualname: str) -> type[Inert]:
    return type(qualname.rsplit(".", 1)[-1], (Inert,), {"_qualname": qualname})


def _numpy_core(name: str) -> Callable[..., Any]:
    return getattr(_np_core.multiarray, name)  # numpy>=2 moved numpy.core to numpy._core


def _rebuild_tensor_v2(*args: Any) -> Any:
    import torch._utils

    return torch._utils._rebuild_tensor_v2(*args)


def _rebuild_parameter(*args: Any) -> Any:
    import torch._utils

    return torch._utils._rebuild_parameter(*args)


#: Array and container reconstructors that are safe to call with pickled arguments.
SAFE_FUNCTIONS: dict[tuple[str, str], Any] = {
    ("collections", "OrderedDict"): collections.OrderedDict,
    ("_codecs", "encode"): codecs.encode,
    ("builtins", "slice"): slice,
    ("numpy", "dtype"): np.dtype,
    ("numpy", "ndarray"): np.ndarray,
    ("numpy.core.multiarray", "_reconstruct"): _numpy_core("_reconstruct"),
    ("numpy._core.multiarray", "_reconstruct"): _numpy_core("_reconstruct"),
    ("numpy.core.multiarray", "scalar"): _numpy_core("scalar"),
    ("numpy._core.multiarray", "scalar"): _numpy_core("scalar"),
    ("numpy.core.numeric", "_frombuffer"): _np_core.numeric._frombuffer,  # type: ignore[attr-defined]
    ("numpy._core.numeric", "_frombuffer"): _np_core.numeric._frombuffer,  # type: ignore[attr-defined]
    ("torch._utils", "_rebuild_tensor_v2"): _rebuild_tensor_v2,
    ("torch._utils", "_rebuild_parameter"): _rebuild_parameter,
}


#: numpy random generators pickled inside gym spaces and envs: recorded as inert, never rebuilt.
RNG_MODULES = "numpy.random"


class ForbiddenGlobal(pickle.UnpicklingError):
    """A pickle named a global that is not on the allow list."""


class RestrictedUnpickler(pickle.Unpickler):
    """Unpickler with an allow list; ``inert_prefixes`` name modules mapped to :class:`Inert`."""

    def __init__(
        self,
        file: Any,
        *,
        inert_prefixes: Iterable[str] = (),
        inert_names: Iterable[str] = (),
        allowed: dict[tuple[str, str], Any] | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(file, **kwargs)
        self._prefixes = tuple(inert_prefixes)
        self._names = frozenset(inert_names)
        self._allowed = SAFE_FUNCTIONS if allowed is None else allowed

    def find_class(self, module: str, name: str) -> Any:
        qualname = f"{module}.{name}"
        if (module, name) in self._allowed:
            return self._allowed[(module, name)]
        if qualname in self._names or any(module == p or module.startswith(p + ".") for p in self._prefixes):
            return inert(qualname)
        raise ForbiddenGlobal(f"forbidden global '{qualname}' in pickle (not on imap-rl's allow list)")


def pickle_module(**options: Any) -> Any:
    """A stand-in ``pickle`` module for ``torch.load(pickle_module=...)`` using our unpickler."""

    class _Unpickler(RestrictedUnpickler):
        def __init__(self, file: Any, **kwargs: Any) -> None:
            super().__init__(file, **options, **kwargs)

    class _Module:
        Unpickler = _Unpickler
        UnpicklingError = pickle.UnpicklingError

        @staticmethod
        def load(file: Any, **kwargs: Any) -> Any:
            return _Unpickler(file, **kwargs).load()

    return _Module


def restricted_loads(data: bytes, **options: Any) -> Any:
    try:
        return RestrictedUnpickler(io.BytesIO(data), **options).load()
    except ForbiddenGlobal as exc:
        raise ImapError(f"refused to unpickle: {exc}") from exc
    except Exception as exc:  # truncated or corrupt pickles raise many types
        raise ImapError(f"cannot unpickle ({type(exc).__name__}: {exc})") from exc
