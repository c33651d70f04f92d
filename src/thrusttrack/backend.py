"""Where a compiled call runs: XLA (JAX) or C generated from the same JAX function.

One option object for every public call that has two back ends (``ctrl.evaluate``,
``simulate``, ``RotorPyController``, Basilisk's ``TrackingModule``):

- ``Backend.AUTO`` (the default): the generated C (float64) when a C compiler is found
  (``$CC``, else ``cc``) and the function translates; otherwise JAX, with one
  :class:`BackendWarning` per reason saying why and how to choose explicitly. Never silent.
- ``Backend.JAX``: XLA, as compiled by ``jax.jit``.
- ``Backend.C``: the generated C in float64; an error if it cannot be built.
- ``Backend.C_FLOAT32``: the generated C in float32 (flight-computer arithmetic).

The C back end computes the same JAX function (the codegen walker prints its jaxpr),
agreeing with XLA to rounding (≤ 4e-16 of each quantity's size, tests/test_codegen*.py).
Strings ``"auto"``, ``"jax"``, ``"c"``, ``"c-float32"`` are accepted as the enum's values.
"""

from __future__ import annotations

import enum
import os
import shutil
import warnings

from .errors import ParameterError

__all__ = ["Backend", "BackendWarning", "coerce_backend", "c_compiler_available"]


class Backend(enum.Enum):
    AUTO = "auto"
    JAX = "jax"
    C = "c"
    C_FLOAT32 = "c-float32"

    @property
    def precision(self) -> str:
        """The C precision of a C back end ("float64" for AUTO's C)."""
        return "float32" if self is Backend.C_FLOAT32 else "float64"


class BackendWarning(UserWarning):
    """Backend.AUTO ran JAX instead of the generated C; the message says why."""


def coerce_backend(value, field: str = "backend") -> Backend:
    if isinstance(value, Backend):
        return value
    try:
        return Backend(value)
    except ValueError:
        allowed = ", ".join(f"Backend.{b.name} ({b.value!r})" for b in Backend)
        raise ParameterError(field, f"must be one of {allowed}", value) from None


def c_compiler_available() -> bool:
    return shutil.which(os.environ.get("CC") or "cc") is not None


_WARNED: set = set()


def warn_fallback(who: str, reason: str) -> None:
    """One BackendWarning per (who, reason) in a process: AUTO chose JAX because of ``reason``."""
    key = (who, reason)
    if key in _WARNED:
        return
    _WARNED.add(key)
    warnings.warn(f"{who}: Backend.AUTO runs JAX (XLA), not the generated C, because {reason}. Pass "
                  "backend=Backend.JAX to choose JAX (and silence this), or Backend.C to make it an error.",
                  BackendWarning, stacklevel=3)
