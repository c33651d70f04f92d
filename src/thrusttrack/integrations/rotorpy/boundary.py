"""The boundary with RotorPy's dicts: its state and flat-output dicts as thrusttrack
arrays, and a thrusttrack State as its initial-state dict.

RotorPy's quaternions are ``[i, j, k, w]`` (scalar last) and are converted with
``so3.from_quaternion(q, order="xyzw")`` / ``so3.to_quaternion(R, order="xyzw")`` in
this package and nowhere else; RotorPy's ``w`` is the body rate and R maps body to
world, as in thrusttrack.
"""

from __future__ import annotations

import math

import numpy as np

from ... import so3
from ...body import State
from ...errors import ParameterError
from .vehicle import hover_rotor_speed

__all__ = ["FLAT_KEYS", "field_array", "state_from_rotorpy", "flat_arrays", "initial_state", "quaternion_xyzw"]

FLAT_KEYS = ("x", "x_dot", "x_ddot", "x_dddot", "x_ddddot")


def field_array(d, key, field, shape=(3,)):
    """``d[key]`` as a finite float array of ``shape``; ParameterError naming ``field['key']``."""
    try:
        a = np.asarray(d[key], dtype=float)
    except KeyError:
        raise ParameterError(f"{field}['{key}']", "is missing") from None
    except (TypeError, ValueError):
        raise ParameterError(f"{field}['{key}']", f"must be numbers of shape {shape}", d[key]) from None
    if a.shape != shape or not np.all(np.isfinite(a)):
        raise ParameterError(f"{field}['{key}']", f"must be finite, shape {shape}", d[key])
    return a


def state_from_rotorpy(state) -> State:
    """A RotorPy state dict (x, v, q = [i, j, k, w], w body rate) as a thrusttrack State."""
    q = field_array(state, "q", "state", (4,))
    R = np.asarray(so3.from_quaternion(q, order="xyzw"))
    return State(field_array(state, "x", "state"), field_array(state, "v", "state"), R, field_array(state, "w", "state"))


def flat_arrays(flat, hold: bool):
    """RotorPy's flat outputs as (P (5, 3): x … x_ddddot, Y (3,): ψ, ψ̇, ψ̈); with
    ``hold`` every derivative is 0."""
    try:   # one conversion and one check; any defect is then named field by field below
        P = np.array([flat[k] for k in FLAT_KEYS], dtype=float)
        ok = P.shape == (len(FLAT_KEYS), 3) and np.isfinite(P).all()
    except (KeyError, TypeError, ValueError):
        ok = False
    if not ok:
        P = np.stack([field_array(flat, k, "flat_output") for k in FLAT_KEYS])
    try:
        yaw = float(flat["yaw"])
        yaw_dot = float(flat["yaw_dot"])
    except KeyError as exc:
        raise ParameterError(f"flat_output['{exc.args[0]}']", "is missing") from None
    yaw_ddot = float(flat.get("yaw_ddot", 0.0))   # RotorPy's template documents yaw and yaw_dot only
    Y = np.array([yaw, yaw_dot, yaw_ddot])
    if not np.all(np.isfinite(Y)):
        raise ParameterError("flat_output['yaw']", "yaw, yaw_dot and yaw_ddot must be finite", Y.tolist())
    if hold:
        P[1:] = 0.0
        Y[1:] = 0.0
    return P, Y


def initial_state(state: State, quad_params) -> dict:
    """A thrusttrack State as RotorPy's initial-state dict (rotors at the hover speed, no wind)."""
    R = np.asarray(state.R, dtype=float)
    return {"x": np.asarray(state.p, dtype=float).copy(), "v": np.asarray(state.v, dtype=float).copy(),
            "q": so3.to_quaternion(R, order="xyzw"), "w": np.asarray(state.w, dtype=float).copy(),
            "wind": np.zeros(3), "rotor_speeds": np.full(int(quad_params["num_rotors"]), hover_rotor_speed(quad_params))}


def quaternion_xyzw(R9) -> np.ndarray:
    """``so3.to_quaternion(R, order="xyzw")`` of R given as its 9 entries row-major (a list of
    floats), in Python floats: the same branches and formulas (scalar part ≥ 0, normalised),
    equal to rounding (the per-call path of the C back end, where NumPy's small-array calls
    would cost more than the law)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R9
    tr = r00 + r11 + r22
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x, y, z = 0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s
    elif r00 > r11 and r00 > r22:
        s = math.sqrt(1.0 + r00 - r11 - r22) * 2
        w, x, y, z = (r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s
    elif r11 > r22:
        s = math.sqrt(1.0 + r11 - r00 - r22) * 2
        w, x, y, z = (r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s
    else:
        s = math.sqrt(1.0 + r22 - r00 - r11) * 2
        w, x, y, z = (r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return np.array((x / n, y / n, z / n, w / n))
