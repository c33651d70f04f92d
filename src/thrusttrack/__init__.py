"""thrusttrack: trajectory tracking of underactuated rigid bodies.

A rigid body with full attitude control and one thrust force along a body axis
(quadrotors, thrust-vectored nanosatellites, underwater vehicles), tracked by the
backstepping law with dynamic extension and Lyapunov redesign.

thrusttrack computes in float64: turn JAX's 64-bit mode on before building anything,
``jax.config.update("jax_enable_x64", True)`` (or ``JAX_ENABLE_X64=1``). Importing
thrusttrack does not change JAX's configuration; building a vehicle, a law or a
trajectory with 64-bit mode off raises :class:`Float64Required`. (The command line
turns the mode on for its own process.)

The public names are imported on first use (PEP 562), so that ``import thrusttrack``
and the light commands of the CLI (``--help``, ``scenarios``, ``show``) do not import
JAX; ``tt.simulate`` and the rest import it when first touched.
"""

import importlib as _importlib
import sys as _sys
import types as _types

__version__ = "0.1.0"

# public name -> (module, attribute or None for the module itself)
_PUBLIC = {
    "so3": (".so3", None), "trajectories": (".trajectories", None), "disturbances": (".disturbances", None),
    "scenarios": (".scenarios", None),
    "RigidBody": (".body", "RigidBody"), "State": (".body", "State"), "validate_state": (".body", "validate_state"),
    "ParameterError": (".errors", "ParameterError"), "Status": (".errors", "Status"),
    "Float64Required": (".errors", "Float64Required"),
    "Backend": (".backend", "Backend"), "BackendWarning": (".backend", "BackendWarning"),
    "ConstantForce": (".forces", "ConstantForce"), "ForceFunction": (".forces", "ForceFunction"),
    "Gravity": (".forces", "Gravity"), "LinearDrag": (".forces", "LinearDrag"),
    "QuadraticDrag": (".forces", "QuadraticDrag"), "TorqueFunction": (".forces", "TorqueFunction"),
    "Backstepping": (".laws", "Backstepping"), "Ext": (".laws", "Ext"), "Heading": (".laws", "Heading"),
    "Observer": (".laws", "Observer"), "Redesign": (".laws", "Redesign"), "law": (".laws", "law"),
    "Limits": (".plant", "Limits"), "Plant": (".plant", "Plant"), "SimResult": (".result", "SimResult"),
    "simulate": (".simulate", "simulate"), "clear_caches": (".simulate", "clear_caches"),
    "simulate_batch": (".batch", "simulate_batch"),
}

__all__ = [
    "so3", "trajectories", "disturbances", "RigidBody", "State", "validate_state", "ParameterError", "Float64Required",
    "Status", "Backend", "BackendWarning",
    "Gravity", "ConstantForce", "LinearDrag", "QuadraticDrag", "ForceFunction", "TorqueFunction",
    "Backstepping", "Ext", "Heading", "Observer", "Redesign", "law", "Limits", "Plant", "SimResult", "simulate",
    "simulate_batch", "clear_caches",
]


class _Package(_types.ModuleType):
    """The import system binds a submodule as an attribute of its package; a public
    function of the same name (``simulate``, in the module ``simulate``) keeps the name,
    as the eager ``from .simulate import simulate`` did."""

    def __setattr__(self, name, value):
        if isinstance(value, _types.ModuleType) and _PUBLIC.get(name, (None, None))[1] is not None:
            return
        super().__setattr__(name, value)


_sys.modules[__name__].__class__ = _Package


def __getattr__(name):
    try:
        module, attr = _PUBLIC[name]
    except KeyError:
        raise AttributeError(f"module 'thrusttrack' has no attribute {name!r}") from None
    mod = _importlib.import_module(module, __name__)
    value = mod if attr is None else getattr(mod, attr)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_PUBLIC))
