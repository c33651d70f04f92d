"""The scenario schema: every key, its units and what is allowed, and the validator.

One concept: the scenario schema (the table of keys, units and ranges, and its validator).

A scenario is a TOML document (a nested dict once parsed). :func:`validate` checks
it against :data:`SCHEMA` and returns the *resolved* scenario: the same nested dict
with every default filled in and every number a ``float`` (or ``int`` where an
integer is required), in schema order. Any problem raises :class:`ScenarioError`
naming the dotted key (``vehicle.mass``) and what is allowed.

The schema is declarative (small field classes below), so the validator, the
resolved output and the documentation table (:func:`schema_rows`) come from one
place.
"""

from __future__ import annotations

import difflib
import json
import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from ..errors import ROTATION_TOL, ParameterError

__all__ = ["ScenarioError", "SCHEMA", "validate", "schema_rows", "alternatives", "bare_message", "variant_of"]


class ScenarioError(ParameterError):
    """A bad scenario: names the file (or ``--set``), the dotted key and what is allowed.

    ``str(err)`` is one line: ``"<source>: <key>: <message> (got <value>)"``.
    ``field`` is the dotted key, ``source`` the file.
    """

    def __init__(self, key: str, message: str, value=None, source: str = "<scenario>", related=()):
        super().__init__(f"{source}: {key}" if key else source, message, value)
        self.field = key
        self.source = source
        self.message = message
        self.related = tuple(related)   # other keys whose values cause this error (a --set of one is named)

    def with_source(self, source: str) -> "ScenarioError":
        return ScenarioError(self.field, self.message, self.value, source, self.related)


def bare_message(err: ParameterError) -> str:
    """The message of a ParameterError without its field prefix and its \"(got …)\" tail."""
    s = str(err)
    prefix = f"{err.field}: "
    s = s[len(prefix):] if s.startswith(prefix) else s
    if err.value is not None:
        tail = s.rfind(" (got ")
        s = s[:tail] if tail >= 0 else s
    return s


class _Bad(Exception):
    """Raised by a field check; the validator adds the key."""

    def __init__(self, message: str, value=None):
        super().__init__(message)
        self.message = message
        self.value = value


REQUIRED = "required"
OPTIONAL = "optional"   # may be absent; absent means "not used" (no default value)


# ----------------------------------------------------------------------------
# field kinds
# ----------------------------------------------------------------------------

def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _range_text(lo, hi, lo_open, hi_open) -> str:
    parts = []
    if lo is not None:
        parts.append(f"{'>' if lo_open else '≥'} {lo:g}")
    if hi is not None:
        parts.append(f"{'<' if hi_open else '≤'} {hi:g}")
    return " and ".join(parts)


@dataclass(frozen=True)
class Field:
    units: str = ""
    doc: str = ""
    default: Any = REQUIRED

    def allowed(self) -> str:  # pragma: no cover - abstract
        raise NotImplementedError

    def check(self, value):  # pragma: no cover - abstract
        raise NotImplementedError

    def _u(self) -> str:
        return f" ({self.units})" if self.units else ""


@dataclass(frozen=True)
class Number(Field):
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False

    def allowed(self) -> str:
        r = _range_text(self.lo, self.hi, self.lo_open, self.hi_open)
        return f"a finite number{' ' + r if r else ''}{self._u()}"

    def check(self, value):
        if not _is_number(value):
            raise _Bad(f"must be {self.allowed()}", value)
        return _check_range(float(value), self, value)


def _check_range(x: float, f, shown) -> float:
    if not math.isfinite(x):
        raise _Bad(f"must be {f.allowed()}", shown)
    bad = ((f.lo is not None and (x <= f.lo if f.lo_open else x < f.lo))
           or (f.hi is not None and (x >= f.hi if f.hi_open else x > f.hi)))
    if bad:
        raise _Bad(f"must be {f.allowed()}", shown)
    return x


@dataclass(frozen=True)
class Integer(Field):
    lo: int | None = None

    def allowed(self) -> str:
        return f"an integer{' ≥ %d' % self.lo if self.lo is not None else ''}{self._u()}"

    def check(self, value):
        if not isinstance(value, int) or isinstance(value, bool) or (self.lo is not None and value < self.lo):
            raise _Bad(f"must be {self.allowed()}", value)
        return int(value)


@dataclass(frozen=True)
class Vector(Field):
    """``n`` numbers (or, with ``scalar_ok``, one number meaning all ``n``)."""

    n: int = 3
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    scalar_ok: bool = False
    nonzero: bool = False

    def allowed(self) -> str:
        r = _range_text(self.lo, self.hi, self.lo_open, self.hi_open)
        each = f", each {r}" if r else ""
        what = f"a number or a list of {self.n} numbers" if self.scalar_ok else f"a list of {self.n} numbers"
        nz = ", not all zero" if self.nonzero else ""
        return f"{what}{each}{nz}{self._u()}"

    def check(self, value):
        if self.scalar_ok and _is_number(value):
            return _check_range(float(value), self, value)
        if not (isinstance(value, list) and len(value) == self.n and all(_is_number(x) for x in value)):
            raise _Bad(f"must be {self.allowed()}", value)
        out = []
        for x in value:
            try:
                out.append(_check_range(float(x), self, value))
            except _Bad:
                raise _Bad(f"must be {self.allowed()}", value) from None
        if self.nonzero and not any(out):
            raise _Bad(f"must be {self.allowed()}", value)
        return out


@dataclass(frozen=True)
class SPDMatrix(Field):
    """``n`` positive diagonal entries, or a symmetric positive-definite n×n matrix."""

    n: int = 3

    def allowed(self) -> str:
        return (f"a list of {self.n} numbers > 0 (the diagonal) or a symmetric positive-definite "
                f"{self.n}×{self.n} matrix (a list of {self.n} rows){self._u()}")

    def check(self, value):
        n = self.n
        if isinstance(value, list) and len(value) == n and all(_is_number(x) for x in value):
            diag = [float(x) for x in value]
            if all(math.isfinite(x) and x > 0 for x in diag):
                return diag
            raise _Bad(f"must be {self.allowed()}", value)
        if (isinstance(value, list) and len(value) == n
                and all(isinstance(r, list) and len(r) == n and all(_is_number(x) for x in r) for r in value)):
            M = np.asarray(value, dtype=float)
            scale = max(float(np.max(np.abs(M))), 1e-300)
            if (np.all(np.isfinite(M)) and np.max(np.abs(M - M.T)) <= 1e-12 * scale
                    and np.linalg.eigvalsh(0.5 * (M + M.T))[0] > 0):
                return [[float(x) for x in r] for r in value]
        raise _Bad(f"must be {self.allowed()}", value)


@dataclass(frozen=True)
class Rotation(Field):
    """A 3×3 rotation matrix (a list of 3 rows): ‖RᵀR − I‖ ≤ ROTATION_TOL (the library's), det R > 0."""

    def allowed(self) -> str:
        return (f"a rotation matrix, a list of 3 rows [[…], […], […]] with ‖RᵀR − I‖ ≤ {ROTATION_TOL:g} "
                "and det R > 0")

    def check(self, value):
        ok = (isinstance(value, list) and len(value) == 3
              and all(isinstance(r, list) and len(r) == 3 and all(_is_number(x) for x in r) for r in value))
        if ok:
            R = np.asarray(value, dtype=float)
            ok = (bool(np.all(np.isfinite(R))) and float(np.linalg.norm(R.T @ R - np.eye(3))) <= ROTATION_TOL
                  and np.linalg.det(R) > 0)
        if not ok:
            raise _Bad(f"must be {self.allowed()}", value)
        return [[float(x) for x in r] for r in value]


@dataclass(frozen=True)
class Choice(Field):
    options: tuple = ()

    def allowed(self) -> str:
        return "one of " + ", ".join(f'"{o}"' for o in self.options)

    def check(self, value):
        if not isinstance(value, str) or value not in self.options:
            raise _Bad(f"must be {self.allowed()}", value)
        return value


@dataclass(frozen=True)
class Flag(Field):
    """true or false."""

    def allowed(self) -> str:
        return "true or false"

    def check(self, value):
        if not isinstance(value, bool):
            raise _Bad("must be true or false", value)
        return value


@dataclass(frozen=True)
class Text(Field):
    def allowed(self) -> str:
        return "a string"

    def check(self, value):
        if not isinstance(value, str):
            raise _Bad("must be a string", value)
        return value


@dataclass(frozen=True)
class Points(Field):
    """K ≥ 2 points of 3 coordinates."""

    def allowed(self) -> str:
        return f"a list of K ≥ 2 points [x, y, z]{self._u()}"

    def check(self, value):
        ok = (isinstance(value, list) and len(value) >= 2
              and all(isinstance(r, list) and len(r) == 3 and all(_is_number(x) and math.isfinite(x) for x in r)
                      for r in value))
        if not ok:
            raise _Bad(f"must be {self.allowed()}", value)
        return [[float(x) for x in r] for r in value]


@dataclass(frozen=True)
class Increasing(Field):
    """A strictly increasing list of ≥ ``at_least`` (2) numbers."""

    at_least: int = 2

    def allowed(self) -> str:
        return f"a strictly increasing list of ≥ {self.at_least} number{'s' if self.at_least > 1 else ''}{self._u()}"

    def check(self, value):
        ok = (isinstance(value, list) and len(value) >= self.at_least
              and all(_is_number(x) and math.isfinite(x) for x in value)
              and all(b > a for a, b in zip(value, value[1:])))
        if not ok:
            raise _Bad(f"must be {self.allowed()}", value)
        return [float(x) for x in value]


@dataclass(frozen=True)
class Eta(Field):
    """Redesign gains: 4 numbers ≥ 0, or "bound" (the disturbance's own bounds)."""

    def allowed(self) -> str:
        return ('a list of 4 numbers ≥ 0 [η0, η1, η2 in N, η3 in N·m], or "bound" '
                "(η0..η2 = the disturbance force bound ρ, η3 = its torque bound ρ_ω)")

    def check(self, value):
        if value == "bound":
            return value
        if isinstance(value, list) and len(value) == 4 and all(_is_number(x) and math.isfinite(x) and x >= 0 for x in value):
            return [float(x) for x in value]
        raise _Bad(f"must be {self.allowed()}", value)


@dataclass(frozen=True)
class Table:
    """A TOML table. ``fields`` in order; ``variant`` names a Choice field whose value
    selects extra fields from ``variants``; ``exclusive`` lists groups of keys of
    which at most one may be given; ``post`` checks relations between keys."""

    fields: dict
    doc: str = ""
    default: Any = REQUIRED       # REQUIRED, or OPTIONAL (absent: not used), or {} (absent: defaults)
    variant: str | None = None
    variants: dict = field(default_factory=dict)
    exclusive: tuple = ()
    companions: dict = field(default_factory=dict)   # key -> keys that belong to the same alternative
    post: Callable | None = None

    def fields_for(self, raw: dict) -> dict:
        if self.variant is None:
            return dict(self.fields)
        out = dict(self.fields)
        out.update(self.variants.get(raw.get(self.variant), {}))
        return out


# ----------------------------------------------------------------------------
# the schema
# ----------------------------------------------------------------------------

def _vec3(units, doc, default=REQUIRED, **kw):
    return Vector(units=units, doc=doc, default=default, n=3, **kw)


_MASS = dict(units="kg", lo=0.0, lo_open=True)
_INERTIA_DOC = "principal moments of inertia, or the full matrix, body frame"


def _post_limits(t: dict):
    lo, hi = t.get("thrust_min"), t.get("thrust_max")
    if lo is not None and hi is not None and not lo < hi:
        raise ScenarioError("limits.thrust_max", f"must be > limits.thrust_min = {lo:g} N", hi)


def _post_governor(t: dict):
    if "erg" in t:   # the feedback form: the plan's keys (given: refused as exclusive; defaulted) are not part of it
        for key in ("sigma_max", "sigma_min", "sigma_step"):
            t.pop(key, None)
        return
    r = t.get("replan")
    if r is not None and not all(b > a for a, b in zip(r, r[1:])):
        raise ScenarioError("governor.replan", "must be strictly increasing times > 0 (s after t0)", r)
    if not t["sigma_min"] <= t["sigma_max"]:
        raise ScenarioError("governor.sigma_min", f"must be ≤ governor.sigma_max = {t['sigma_max']:g} 1/s", t["sigma_min"])


def _post_uncertainty(t: dict):
    for key in ("mass", "inertia"):
        lo, hi = t[key]
        if not lo <= 1.0 <= hi:
            raise ScenarioError(f"governor.uncertainty.{key}", "must be [lo, hi] with 0 < lo ≤ 1 ≤ hi (ratios of the "
                                "plant's to the model's)", t[key])


def _post_simulation(t: dict):
    if t["dt"] > t["t_final"]:
        raise ScenarioError("simulation.dt", f"must be ≤ simulation.t_final = {t['t_final']:g} s", t["dt"])
    if "control_rate" in t:
        ratio = 1.0 / (t["control_rate"] * t["dt"])
        if round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-6 * ratio:
            raise ScenarioError("simulation.control_rate",
                                f"the control period must be a whole number ≥ 1 of steps dt = {t['dt']:g} s "
                                f"(1/(control_rate·dt) = {ratio:.6g})", t["control_rate"])


def _post_reference(t: dict):
    if t["shape"] == "waypoints" and len(t["times"]) != len(t["waypoints"]):
        raise ScenarioError("reference.times", f"must have one time per waypoint ({len(t['waypoints'])} numbers)", t["times"])
    if t["shape"] == "steps" and len(t["times"]) != len(t["points"]) - 1:
        raise ScenarioError("reference.times", f"must have one time per jump, one fewer than the points "
                            f"({len(t['points']) - 1} numbers)", t["times"])


def _post_initial(t: dict):
    if ("axis" in t) != ("angle_deg" in t):
        missing = "initial.angle_deg" if "axis" in t else "initial.axis"
        raise ScenarioError(missing, "initial.axis and initial.angle_deg go together (axis-angle attitude)")


def _post_band(t: dict, key: str, band_key: str):
    lo, hi = t[band_key]
    if not lo < hi:
        raise ScenarioError(f"{key}.{band_key}", "must be [f_low, f_high] with 0 ≤ f_low < f_high (Hz)", t[band_key])


def _post_sinusoids(t: dict):
    K = len(t["amplitudes"])
    for k in ("frequencies", "phases"):
        if k in t and len(t[k]) != K:
            raise ScenarioError(f"disturbance.sinusoids.{k}", f"must have one entry per row of amplitudes ({K})", t[k])
    if "torque_amplitudes" in t and len(t["torque_amplitudes"]) != K:
        raise ScenarioError("disturbance.sinusoids.torque_amplitudes", f"must have {K} rows [x, y, z], like amplitudes", t["torque_amplitudes"])


@dataclass(frozen=True)
class NumberList(Field):
    """A list of ≥ 1 numbers (length checked against another key in ``post``)."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False

    def allowed(self) -> str:
        r = _range_text(self.lo, self.hi, self.lo_open, self.hi_open)
        return f"a list of numbers{', each ' + r if r else ''}{self._u()}"

    def check(self, value):
        if not (isinstance(value, list) and value and all(_is_number(x) for x in value)):
            raise _Bad(f"must be {self.allowed()}", value)
        try:
            return [_check_range(float(x), self, value) for x in value]
        except _Bad:
            raise _Bad(f"must be {self.allowed()}", value) from None


@dataclass(frozen=True)
class Rows(Field):
    """A list of ≥ 1 rows [x, y, z]."""

    def allowed(self) -> str:
        return f"a list of rows [x, y, z]{self._u()}"

    def check(self, value):
        ok = (isinstance(value, list) and value
              and all(isinstance(r, list) and len(r) == 3 and all(_is_number(x) and math.isfinite(x) for x in r) for r in value))
        if not ok:
            raise _Bad(f"must be {self.allowed()}", value)
        return [[float(x) for x in r] for r in value]


_BAND = dict(n=2, lo=0.0, units="Hz")

DISTURBANCE = Table(doc="the plant's unknown force δ (world) and torque δ_ω (body); the parts present are summed",
                    default=OPTIONAL, fields={
    "constant": Table(default=OPTIONAL, doc="a constant force and torque", fields={
        "force": _vec3("N", "world-frame force", default=[0.0, 0.0, 0.0]),
        "torque": _vec3("N·m", "body-frame torque", default=[0.0, 0.0, 0.0]),
    }),
    "sinusoids": Table(default=OPTIONAL, post=_post_sinusoids,
                       doc="δ(t) = Σ_k A_k sin(2π f_k t + φ_k), δ_ω likewise", fields={
        "amplitudes": Rows(units="N", doc="K rows A_k (world)"),
        "frequencies": NumberList(units="Hz", lo=0.0, doc="K frequencies f_k"),
        "phases": NumberList(units="rad", default=OPTIONAL, doc="K phases φ_k (absent: 0)"),
        "torque_amplitudes": Rows(units="N·m", default=OPTIONAL, doc="K rows (body; absent: no torque)"),
    }),
    "band_limited": Table(default=OPTIONAL, post=lambda t: _post_band(t, "disturbance.band_limited", "band"),
                          doc="seeded band-limited random force (and torque), strictly bounded", fields={
        "bound": Number(units="N", lo=0.0, doc="‖δ‖ < bound"),
        "band": Vector(doc="[f_low, f_high]", default=[0.05, 1.0], **_BAND),
        "seed": Integer(lo=0, default=0, doc="random seed (same seed, same signal)"),
        "n_modes": Integer(lo=1, default=16, doc="number of sinusoidal modes"),
        "rms": Number(lo=0.0, lo_open=True, default=0.5, doc="RMS before saturation, as a fraction of the bound"),
        "torque_bound": Number(units="N·m", lo=0.0, default=0.0, doc="‖δ_ω‖ < torque_bound"),
    }),
    "wind": Table(default=OPTIONAL, post=lambda t: _post_band(t, "disturbance.wind", "gust_band"),
                  doc="wind through the plant's quadratic drag (needs a plant quadratic drag > 0)", fields={
        "steady": _vec3("m/s", "steady wind (world)", default=[0.0, 0.0, 0.0]),
        "gust_rms": Number(units="m/s", lo=0.0, default=0.0, doc="gust RMS"),
        "gust_band": Vector(doc="gust band [f_low, f_high]", default=[0.05, 0.5], **_BAND),
        "seed": Integer(lo=0, default=0, doc="random seed of the gusts"),
    }),
})

_POS = dict(units="m")
SHAPES = {
    "setpoint": {
        "point": _vec3("m", "the held position (world)", default=[0.0, 0.0, 0.0]),
    },
    "circle": {
        "radius": Number(units="m", lo=0.0, lo_open=True, doc="radius"),
        "period": Number(units="s", lo=0.0, lo_open=True, doc="time per revolution"),
        "center": _vec3("m", "centre (world); the circle is horizontal", default=[0.0, 0.0, 0.0]),
    },
    "helix": {
        "radius": Number(units="m", lo=0.0, lo_open=True, doc="radius"),
        "period": Number(units="s", lo=0.0, lo_open=True, doc="time per revolution"),
        "climb": Number(units="m/s", doc="climb rate along world z"),
        "center": _vec3("m", "centre at t = 0 (world)", default=[0.0, 0.0, 0.0]),
    },
    "figure_eight": {
        "a": Number(units="m", doc="x amplitude: x = cx + a sin(Ωt), Ω = 2π/period"),
        "b": Number(units="m", doc="y amplitude: y = cy + b sin(2Ωt)"),
        "c": Number(units="m", default=0.0, doc="z amplitude: z = cz + c sin(Ωt)"),
        "period": Number(units="s", lo=0.0, lo_open=True, doc="time per figure eight"),
        "center": _vec3("m", "centre (world)", default=[0.0, 0.0, 0.0]),
    },
    "lissajous": {
        "amplitude": _vec3("m", "per-axis amplitude: p = center + velocity·t + amplitude·sin(omega·t + phase)"),
        "omega": _vec3("rad/s", "per-axis angular frequency"),
        "phase": _vec3("rad", "per-axis phase", default=[0.0, 0.0, 0.0]),
        "center": _vec3("m", "centre (world)", default=[0.0, 0.0, 0.0]),
        "velocity": _vec3("m/s", "constant drift velocity", default=[0.0, 0.0, 0.0]),
    },
    "waypoints": {
        "waypoints": Points(units="m", doc="minimum-snap waypoints (world), at rest at the first and last"),
        "times": Increasing(units="s", doc="one time per waypoint"),
    },
    "steps": {
        "points": Points(units="m", doc="piecewise-constant setpoints (world): a path that jumps (the hop of "
                         "docs/bounded.md §10; absorbed by [governor.erg])"),
        "times": Increasing(units="s", at_least=1, doc="the jump times, one fewer than the points"),
    },
}

REFERENCE = Table(doc="the reference path p_d(t) and heading", variant="shape", variants=SHAPES,
                  exclusive=(("yaw_deg", "heading"),), post=_post_reference, fields={
    "shape": Choice(options=tuple(SHAPES), doc="the built-in shape; its keys are listed below"),
    "yaw_deg": Number(units="deg", default=OPTIONAL, doc="constant desired yaw ψ: h_d = (cos ψ, sin ψ, 0)"),
    "heading": _vec3("", "constant desired heading direction h_d (world)", default=OPTIONAL, nonzero=True),
})

def _post_observer(t: dict):
    """The observer's gains against the step it is integrated (or sampled) with, and the
    guaranteed mode, whose certificate does not cover an observer."""
    obs = t["controller"].get("observer")
    if obs is None or not obs["enabled"]:
        return
    if "governor" in t and "uncertainty" not in t["governor"]:
        raise ScenarioError("controller.observer", "the guaranteed mode ([governor]) does not cover the observer "
                            "without a declared uncertainty ([governor.uncertainty], docs/bounded.md §12): declare it, or set "
                            "controller.observer.enabled = false")
    sim = t["simulation"]
    rotors = t.get("plant", {}).get("rotors")
    if rotors is not None:
        rate = rotors["sample_rate"]
        h, what = 1.0 / rate, f"the control period 1/plant.rotors.sample_rate = {1.0 / rate:g} s"
    elif "control_rate" in sim:
        h, what = 1.0 / sim["control_rate"], f"the control period 1/simulation.control_rate = {1.0 / sim['control_rate']:g} s"
    else:
        h, what = sim["dt"], f"simulation.dt = {sim['dt']:g} s"
    for key in ("gain", "torque_gain"):
        if key in obs and max(np.atleast_1d(obs[key])) * h >= 1.0:
            raise ScenarioError(f"controller.observer.{key}", f"must be < 1/h = {1.0 / h:g} 1/s for the step h = "
                                f"{what} (the discrete observer pole 1 − L·h must stay in (0, 1))", obs[key])


ROTOR_VEHICLES = ("crazyflie", "crazyfliebrushless", "hummingbird")   # = thrusttrack.rotors.params.VEHICLES (no JAX here)
# the [plant.rotors] keys that must be given when plant.rotors.params is absent
ROTOR_REQUIRED = ("mass", "inertia", "rotor_pos", "rotor_dir", "k_eta", "k_m", "tau_m", "speed_max")
ROTOR_GRAVITY = 9.81   # RotorPy's Multirotor.g (thrusttrack.rotors.params.GRAVITY), m/s²


def _post_rotor_table(t: dict):
    if "params" not in t:
        for key in ROTOR_REQUIRED:
            if key not in t:
                raise ScenarioError(f"plant.rotors.{key}", "is required without plant.rotors.params (one of "
                                    + ", ".join(f'"{v}"' for v in ROTOR_VEHICLES) + "): give the vehicle's "
                                    + ", ".join(ROTOR_REQUIRED))
    if "rotor_dir" in t:
        if not all(d in (-1.0, 1.0) for d in t["rotor_dir"]):
            raise ScenarioError("plant.rotors.rotor_dir", "must hold +1 or -1 per rotor (the spin direction)", t["rotor_dir"])
        if "rotor_pos" in t and len(t["rotor_dir"]) != len(t["rotor_pos"]):
            raise ScenarioError("plant.rotors.rotor_dir", f"must have one entry per row of plant.rotors.rotor_pos "
                                f"({len(t['rotor_pos'])})", t["rotor_dir"])
    if "speed_min" in t and "speed_max" in t and not t["speed_min"] < t["speed_max"]:
        raise ScenarioError("plant.rotors.speed_min", f"must be < plant.rotors.speed_max = {t['speed_max']:g} rad/s",
                            t["speed_min"])


def _post_mocap(t: dict):
    if not t["seed"] < 2**32:
        raise ScenarioError("plant.mocap_noise.seed", "must be an integer in [0, 2**32)", t["seed"])


_NOT_ROTORS = {   # keys the rotor plant cannot honour, and why
    "governor": "the guaranteed mode certifies the rigid-body plant's [limits]; the rotor plant is limited by its "
                "rotor speeds (plant.rotors.speed_min, speed_max) through the mixer, which it does not certify: "
                "remove [governor] or [plant.rotors]",
    "limits": "the rotor plant's limits are its rotor speed range (plant.rotors.speed_min, speed_max), applied by "
              "the mixer: remove [limits]",
    "disturbance": "the rotor plant takes a constant wind (plant.rotors.wind) and no other unknown force or "
                   "torque: remove [disturbance]",
}


def _post_rotors(t: dict):
    """[plant.rotors] against the other keys: what the rotor plant cannot honour is refused
    with the reason; the controller's model ([vehicle], [forces]) must not contradict it."""
    plant = t.get("plant", {})
    if "rotors" not in plant:
        if "mocap_noise" in plant:
            raise ScenarioError("plant.mocap_noise", "needs [plant.rotors]: the motion-capture noise is the rotor "
                                "plant's (the rigid-body plant feeds the controller the exact state)")
        return
    for key, why in _NOT_ROTORS.items():
        if key in t:
            raise ScenarioError(key, f"cannot be used with [plant.rotors]: {why}")
    for key in ("mass", "inertia", "gravity", "linear_drag", "quadratic_drag"):
        if key in plant:
            raise ScenarioError(f"plant.{key}", "cannot be given with [plant.rotors]: the rotor parameters are the "
                                "plant (plant.rotors.mass, inertia, k_d, k_z, c_d, …)")
    r, veh, sim = plant["rotors"], t["vehicle"], t["simulation"]
    e = veh["thrust_axis"]
    if not (e[0] == 0.0 and e[1] == 0.0 and e[2] > 0.0):
        raise ScenarioError("vehicle.thrust_axis", "must be [0, 0, 1] with [plant.rotors] (the rotors thrust along "
                            "body z)", e)
    for key in ("mass", "inertia"):
        if key in r and not np.array_equal(_as_matrix(veh[key]), _as_matrix(r[key])):
            raise ScenarioError(f"vehicle.{key}", f"must equal plant.rotors.{key} = {r[key]} (the controller's "
                                "model of the rotor vehicle; a model error is not a rotor-plant option)", veh[key],
                                related=(f"plant.rotors.{key}",))
    if t["forces"]["gravity"] != ROTOR_GRAVITY:
        raise ScenarioError("forces.gravity", f"must be {ROTOR_GRAVITY:g} m/s² with [plant.rotors] (RotorPy's g, the "
                            "rotor plant's)", t["forces"]["gravity"])
    rate = r["sample_rate"]
    if "control_rate" in sim and sim["control_rate"] != rate:
        raise ScenarioError("simulation.control_rate", f"must be absent or equal plant.rotors.sample_rate = {rate:g} Hz "
                            "(the rotor plant's controller runs at plant.rotors.sample_rate)", sim["control_rate"],
                            related=("plant.rotors.sample_rate",))
    ratio = 1.0 / (rate * sim["dt"])
    if round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-6 * ratio:
        raise ScenarioError("simulation.dt", f"the control period 1/plant.rotors.sample_rate = {1.0 / rate:g} s must be "
                            f"a whole number ≥ 1 of steps dt (1/(sample_rate·dt) = {ratio:.6g})", sim["dt"],
                            related=("plant.rotors.sample_rate",))


def _as_matrix(x) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    return np.diag(a) if a.ndim == 1 else a


def _post_top(t: dict):
    _post_rotors(t)
    _post_observer(t)


ROTORS = Table(default=OPTIONAL, post=_post_rotor_table,
               doc="the rotor-level plant (docs/rotors.md): RotorPy's Multirotor equations, flown by the "
                   "RotorPy adapter's controller step (lag compensation, mixer) at sample_rate; "
                   "the vehicle is RotorPy's (params) or given key by key (keys given with params replace its values)",
               fields={
    "params": Choice(options=ROTOR_VEHICLES, default=OPTIONAL,
                     doc="RotorPy's parameter dict rotorpy.vehicles.<name>_params (needs the rotorpy extra)"),
    "mass": Number(default=OPTIONAL, doc="mass", **_MASS),
    "inertia": SPDMatrix(units="kg·m²", default=OPTIONAL, doc="inertia (body frame)"),
    "rotor_pos": Rows(units="m", default=OPTIONAL, doc="one row per rotor: its hub from the centre of mass (body)"),
    "rotor_dir": NumberList(default=OPTIONAL, doc="+1 or -1 per rotor: the yaw moment +k_m Ω² or −k_m Ω²"),
    "k_eta": Number(units="N/(rad/s)²", lo=0.0, lo_open=True, default=OPTIONAL, doc="rotor thrust k_η Ω²"),
    "k_m": Number(units="N·m/(rad/s)²", lo=0.0, default=OPTIONAL, doc="rotor yaw moment k_m Ω²"),
    "k_d": Number(units="N/(m/s)/(rad/s)", lo=0.0, default=OPTIONAL, doc="rotor drag in the rotor plane (absent: 0)"),
    "k_z": Number(units="N/(m/s)/(rad/s)", lo=0.0, default=OPTIONAL, doc="rotor drag along the rotor axis (absent: 0)"),
    "k_h": Number(units="N/(m/s)²", lo=0.0, default=OPTIONAL, doc="translational lift (absent: 0)"),
    "k_flap": Number(units="N·m/(m/s)/(rad/s)", lo=0.0, default=OPTIONAL, doc="flapping moment (absent: 0)"),
    "c_d": Vector(units="N/(m/s)²", lo=0.0, scalar_ok=True, default=OPTIONAL,
                  doc="parasitic drag per body axis (absent: 0)"),
    "tau_m": Number(units="s", lo=0.0, lo_open=True, default=OPTIONAL, doc="the motor's first-order lag"),
    "speed_min": Number(units="rad/s", lo=0.0, default=OPTIONAL, doc="lowest rotor speed (absent: 0)"),
    "speed_max": Number(units="rad/s", lo=0.0, lo_open=True, default=OPTIONAL, doc="highest rotor speed"),
    "wind": _vec3("m/s", "constant wind (world), through the airspeed of the drag terms", default=[0.0, 0.0, 0.0]),
    "sample_rate": Number(units="Hz", lo=0.0, lo_open=True, default=100.0,
                          doc="the controller's rate (RotorPy's sim_rate); 1/(sample_rate·dt) must be whole"),
    "lag_compensation": Flag(default=True, doc="command T + τ_m Ṫ and τ + τ_m τ̇ (the adapter's motor-lag compensation)"),
})

MOCAP_NOISE = Table(default=OPTIONAL, post=_post_mocap,
                    doc="RotorPy's motion-capture noise on what the rotor plant's controller measures (needs "
                        "[plant.rotors]); densities per axis, defaults RotorPy's MotionCapture's", fields={
    "enabled": Flag(default=True, doc="false: the controller measures the exact state"),
    "pos": Vector(units="m/√Hz", lo=0.0, scalar_ok=True, default=0.0005, doc="position noise density"),
    "vel": Vector(units="m/s/√Hz", lo=0.0, scalar_ok=True, default=0.005, doc="velocity noise density"),
    "att": Vector(units="rad/√Hz", lo=0.0, scalar_ok=True, default=0.0005, doc="attitude noise density"),
    "rate": Vector(units="rad/s/√Hz", lo=0.0, scalar_ok=True, default=0.0005, doc="body-rate noise density"),
    "seed": Integer(lo=0, default=0, doc="the draws' seed, < 2**32 (a sweep gives each case its own)"),
})


SCHEMA = Table(doc="a thrusttrack scenario", post=_post_top, fields={
    "description": Text(default="", doc="one line shown by `thrusttrack scenarios`"),
    "vehicle": Table(doc="the controller's model of the vehicle (and the plant's, unless [plant] overrides)", fields={
        "mass": Number(doc="mass m", **_MASS),
        "inertia": SPDMatrix(units="kg·m²", doc=_INERTIA_DOC),
        "thrust_axis": _vec3("", "body-fixed thrust direction e (normalised)", nonzero=True),
    }),
    "forces": Table(default={}, doc="known forces, in the controller's model and the plant", fields={
        "gravity": Number(units="m/s²", lo=0.0, default=0.0, doc="f = m·(0, 0, −g); 0: none"),
        "linear_drag": Vector(units="N·s/m", lo=0.0, scalar_ok=True, default=0.0, doc="f = −c v, per world axis; 0: none"),
        "quadratic_drag": Number(units="N·s²/m²", lo=0.0, default=0.0, doc="f = −c‖v‖v; 0: none"),
    }),
    "plant": Table(default=OPTIONAL, doc="the truth where it differs from the model (absent keys: same as the model)", fields={
        "mass": Number(default=OPTIONAL, doc="true mass", **_MASS),
        "inertia": SPDMatrix(units="kg·m²", default=OPTIONAL, doc="true inertia"),
        "gravity": Number(units="m/s²", lo=0.0, default=OPTIONAL, doc="true gravity"),
        "linear_drag": Vector(units="N·s/m", lo=0.0, scalar_ok=True, default=OPTIONAL, doc="true linear drag"),
        "quadratic_drag": Number(units="N·s²/m²", lo=0.0, default=OPTIONAL, doc="true quadratic drag"),
        "rotors": ROTORS,
        "mocap_noise": MOCAP_NOISE,
    }),
    "disturbance": DISTURBANCE,
    "reference": REFERENCE,
    "controller": Table(doc="the tracking law and its gains", fields={
        "law": Choice(options=("backstepping",), default="backstepping", doc="the law (§III; §IV with [controller.redesign])"),
        "kp": Vector(units="N/m", lo=0.0, lo_open=True, scalar_ok=True, doc="position gain, K = [diag(kp) | diag(kd)]"),
        "kd": Vector(units="N·s/m", lo=0.0, lo_open=True, scalar_ok=True, doc="velocity gain"),
        "k1": Number(units="1/s", lo=0.0, lo_open=True, doc="first backstepping gain"),
        "k2": Number(units="1/s", lo=0.0, lo_open=True, doc="second backstepping gain"),
        "Q": SPDMatrix(n=6, default=OPTIONAL, doc="Lyapunov weight (absent: identity); P solves the Lyapunov equation"),
        "rate_damping": Number(units="1/s", lo=0.0, default=2.0, doc="damping of the rate about e when there is no heading control"),
        "heading_axis": _vec3("", "body axis steered by the heading law (absent: the body axis least aligned with e)",
                              default=OPTIONAL, nonzero=True),
        "redesign": Table(default=OPTIONAL, doc="Lyapunov redesign (§IV, errata 14–17)", fields={
            "eta": Eta(doc="bounds η0..η3"),
            "eps": Vector(n=4, lo=0.0, lo_open=True, doc="boundary layers ε0..ε3, each in the units of the vector it normalises"),
        }),
        "heading": Table(default=OPTIONAL, doc="heading control about e (needs a heading in [reference])", fields={
            "kphi": Number(units="1/s", lo=0.0, lo_open=True, default=4.0, doc="heading gain k_φ"),
            "ks": Number(units="1/s", lo=0.0, lo_open=True, default=4.0, doc="heading rate gain k_s"),
        }),
        "observer": Table(default=OPTIONAL, doc="disturbance observer (beyond the paper): the estimated unknown force "
                          "(and torque) joins the known one, which removes steady offsets from model errors and biases",
                          fields={
            "enabled": Flag(default=True, doc="false: the law as printed, without the observer"),
            "gain": Vector(units="1/s", lo=0.0, lo_open=True, scalar_ok=True,
                           doc="L, the bandwidth of the force estimate per world axis; L·h < 1 for the step h"),
            "torque_gain": Vector(units="1/s", lo=0.0, lo_open=True, scalar_ok=True, default=OPTIONAL,
                                  doc="L_ω, the bandwidth of the body-torque estimate (absent: no torque estimate)"),
        }),
    }),
    "initial": Table(default={}, post=_post_initial, exclusive=(("position", "position_offset"),
                                                               ("velocity", "velocity_offset"),
                                                               ("rpy_deg", "axis", "attitude")),
                     companions={"axis": ("angle_deg",)},
                     doc="the initial state at t = 0; the thrust starts at u = (Re)ᵀg_d, u̇ = 0", fields={
        "position": _vec3("m", "absolute position (world)", default=OPTIONAL),
        "position_offset": _vec3("m", "position minus p_d(0) (used when position is absent; default 0)", default=OPTIONAL),
        "velocity": _vec3("m/s", "absolute velocity (world; used when velocity_offset is absent; default 0)", default=OPTIONAL),
        "velocity_offset": _vec3("m/s", "velocity minus ṗ_d(0)", default=OPTIONAL),
        "rpy_deg": _vec3("deg", "roll, pitch, yaw: R = R_z(yaw) R_y(pitch) R_x(roll) (default 0)", default=OPTIONAL),
        "axis": _vec3("", "rotation axis (world = body at identity), with angle_deg", default=OPTIONAL, nonzero=True),
        "angle_deg": Number(units="deg", default=OPTIONAL, doc="rotation angle about axis"),
        "attitude": Rotation(default=OPTIONAL, doc="the rotation matrix R (body→world) itself, rows "
                             "(what `thrusttrack sweep --replay` writes: exact to the bit)"),
        "angular_velocity": _vec3("rad/s", "body angular velocity ω", default=[0.0, 0.0, 0.0]),
    }),
    "limits": Table(default=OPTIONAL, post=_post_limits, doc="actuator limits applied by the plant (anti-windup on u)", fields={
        "torque_max": Vector(units="N·m", lo=0.0, lo_open=True, scalar_ok=True, default=OPTIONAL, doc="|τ_i| ≤ torque_max_i"),
        "thrust_min": Number(units="N", lo=0.0, lo_open=True, default=OPTIONAL, doc="u ≥ thrust_min (> 0: no reverse thrust)"),
        "thrust_max": Number(units="N", lo=0.0, lo_open=True, default=OPTIONAL, doc="u ≤ thrust_max"),
    }),
    "governor": Table(default=OPTIONAL, post=_post_governor,
                      exclusive=tuple(("erg", k) for k in ("sigma_max", "sigma_min", "sigma_step", "u0", "replan")),
                      doc="the guaranteed mode (docs/bounded.md): the law tracks a governed reference on which its "
                          "unclipped commands are proved within [limits] (needs torque_max, thrust_min, thrust_max)", fields={
        "sigma_max": Number(units="1/s", lo=0.0, lo_open=True, default=1.0, doc="the fastest governor rate tried"),
        "sigma_min": Number(units="1/s", lo=0.0, lo_open=True, default=0.05, doc="the slowest governor rate tried"),
        "sigma_step": Number(units="1/s", lo=0.0, lo_open=True, default=0.01, doc="the step between the rates tried"),
        "u0": Number(units="N", lo=0.0, lo_open=True, default=OPTIONAL,
                     doc="the initial thrust (absent: the fastest certified of a few candidates)"),
        "uncertainty": Table(default=OPTIONAL, post=_post_uncertainty,
                             doc="the plants the guarantee must hold for: with the plan, certified with [controller.observer] in "
                                 "the loop (docs/bounded.md §12); with [governor.erg], the robust threshold (§11.2, "
                                 "which holds for any time variation: rate and torque_rate are not needed); the run is "
                                 "refused unless they are certified", fields={
            "force": Number(units="N", lo=0.0, default=0.0, doc="‖δ(t)‖ ≤ force, the unknown force (world)"),
            "torque": Number(units="N·m", lo=0.0, default=0.0, doc="‖δ_ω(t)‖ ≤ torque, the unknown torque (body)"),
            "rate": Number(units="N/s", lo=0.0, default=0.0, doc="‖δ̇(t)‖ ≤ rate (0: a constant force)"),
            "torque_rate": Number(units="N·m/s", lo=0.0, default=0.0, doc="‖δ̇_ω(t)‖ ≤ torque_rate"),
            "mass": Vector(n=2, lo=0.0, lo_open=True, default=[1.0, 1.0], doc="[lo, hi]: the plant's mass / the model's"),
            "inertia": Vector(n=2, lo=0.0, lo_open=True, default=[1.0, 1.0],
                              doc="[lo, hi]: lo·J ≼ J_plant ≼ hi·J"),
        }),
        "erg": Table(default=OPTIONAL, doc="the feedback governor instead of the plan (docs/bounded.md §11): the "
                     "applied reference moves toward p_d only as fast as the margin Γ_c(V2) − V_c allows; needs a "
                     "known force (gravity); continuous time only (no simulation.control_rate); replaces "
                     "governor.sigma_max/sigma_min/sigma_step/u0", fields={
            "sigma": Number(units="1/s", lo=0.0, lo_open=True, default=1.3, doc="the chain's rate σ"),
            "v_max": Number(units="m/s", lo=0.0, lo_open=True, default=1.0, doc="the target's top speed"),
            "eta": Number(units="m", lo=0.0, lo_open=True, default=0.05, doc="the navigation field's smoothing radius"),
            "spin": Number(units="rad/s", lo=0.0, default=0.0, doc="the |e·ω| bound the command bound is taken at"),
        }),
        "replan": NumberList(units="s", lo=0.0, lo_open=True, default=OPTIONAL,
                             doc="times after t0 at which the governor raises σ if a faster plan is certified "
                                 "from there (strictly increasing; absent: one plan)"),
    }),
    "simulation": Table(post=_post_simulation, doc="the horizon and the step", fields={
        "t_final": Number(units="s", lo=0.0, lo_open=True, doc="horizon (from t = 0)"),
        "dt": Number(units="s", lo=0.0, lo_open=True, doc="RK4 step"),
        "control_rate": Number(units="Hz", lo=0.0, lo_open=True, default=OPTIONAL,
                               doc="sampled-data control (absent: continuous); 1/(rate·dt) must be whole"),
        "record_every": Integer(lo=1, default=1, doc="record every k-th step (or control sample)"),
    }),
})


# ----------------------------------------------------------------------------
# validation
# ----------------------------------------------------------------------------

def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def validate(raw: dict) -> dict:
    """The resolved scenario (defaults filled in), or :class:`ScenarioError`."""
    return _table(SCHEMA, raw, "")


def _table(spec: Table, raw, path: str) -> dict:
    if not isinstance(raw, dict):
        raise ScenarioError(path, "must be a table ([" + path + "] or {…})", raw)
    if spec.variant is not None:
        vkey = _join(path, spec.variant)
        if spec.variant not in raw:
            raise ScenarioError(vkey, f"is required: {spec.fields[spec.variant].allowed()}")
        _value(spec.fields[spec.variant], raw[spec.variant], vkey)
    fields = spec.fields_for(raw)
    unknown = [k for k in raw if k not in fields]
    if unknown:
        where = f"in [{path}]" if path else "at the top level"
        extra = hint = ""
        if spec.variant is not None:
            extra = f' for {spec.variant} = "{raw.get(spec.variant)}"'
            hint = (f"; to change {_join(path, spec.variant)}, replace the whole table, e.g. --set '{path}={{"
                    f'{spec.variant} = "{raw.get(spec.variant)}", …}}\'')
        what = "unknown key" if len(unknown) == 1 else f"unknown keys {', '.join(_join(path, k) for k in unknown)}"
        near = difflib.get_close_matches(str(unknown[0]), list(fields), n=1, cutoff=0.6)
        what += f" (did you mean `{_join(path, near[0])}`?)" if near else ""
        raise ScenarioError(_join(path, unknown[0]), f"{what}; allowed {where}{extra}: {', '.join(fields)}{hint}")
    for group in spec.exclusive:
        given = [k for k in group if k in raw]
        if len(given) > 1:
            raise ScenarioError(_join(path, given[1]), f"give only one of {', '.join(_join(path, k) for k in group)}")
    out = {}
    for key, f in fields.items():
        sub = _join(path, key)
        if key in raw:
            out[key] = _value(f, raw[key], sub)
        elif f.default is REQUIRED:
            what = "a table" if isinstance(f, Table) else f.allowed()
            raise ScenarioError(sub, f"is required: {what}")
        elif f.default is OPTIONAL:
            continue
        elif isinstance(f, Table):
            out[key] = _table(f, {}, sub)
        else:
            out[key] = _value(f, f.default, sub)
    if spec.post is not None:
        spec.post(out)
    return out


def alternatives(key: str) -> list[str]:
    """The dotted keys that setting ``key`` replaces: the other alternatives of its
    exclusive group (``initial.position`` replaces ``initial.position_offset``)."""
    parts = key.split(".")
    spec, prefix = SCHEMA, ""
    for part in parts[:-1]:
        sub = spec.fields.get(part)
        if not isinstance(sub, Table):
            return []
        spec, prefix = sub, _join(prefix, part)
    leaf = parts[-1]
    owner = next((k for k, comp in spec.companions.items() if leaf in comp), leaf)
    out = []
    for group in spec.exclusive:
        if owner in group:
            for other in group:
                if other != owner:
                    out.extend(_join(prefix, k) for k in (other, *spec.companions.get(other, ())))
    return out


def variant_of(table: str) -> str | None:
    """The dotted key that selects the variant of the table ``table`` (``reference`` →
    ``reference.shape``), or None if that table has no variants."""
    spec = SCHEMA
    for part in [p for p in table.split(".") if p]:
        spec = spec.fields.get(part)
        if not isinstance(spec, Table):
            return None
    return _join(table, spec.variant) if spec.variant is not None else None


def _value(f, value, key: str):
    if isinstance(f, Table):
        return _table(f, value, key)
    try:
        return f.check(value)
    except _Bad as bad:
        raise ScenarioError(key, bad.message, bad.value) from None


# ----------------------------------------------------------------------------
# documentation
# ----------------------------------------------------------------------------

def _default_text(f) -> str:
    if f.default is REQUIRED:
        return "required"
    if f.default is OPTIONAL:
        return "optional"
    # the defaults are numbers, booleans, strings and lists of them (all finite), whose
    # JSON text is also their TOML text
    return json.dumps(f.default, ensure_ascii=False)


def schema_rows(spec: Table = SCHEMA, path: str = ""):
    """(dotted key, allowed, default, doc) for every key, tables included (for the docs)."""
    rows = []
    for key, f in spec.fields.items():
        sub = _join(path, key)
        if isinstance(f, Table):
            rows.append((f"[{sub}]", "table", "required" if f.default is REQUIRED else "optional", f.doc))
            rows.extend(schema_rows(f, sub))
        else:
            rows.append((sub, f.allowed(), _default_text(f), f.doc))
    for name, fields in spec.variants.items():
        for key, f in fields.items():
            rows.append((f"{_join(path, key)} ({spec.variant} = \"{name}\")", f.allowed(), _default_text(f), f.doc))
    return rows


def spec_at(path: str, doc: dict | None = None):
    """The field (or :class:`Table`) of the dotted key ``path`` (``vehicle.mass``), or None
    if the schema has no such key. ``doc`` is the scenario the key is in (a table's
    variant, e.g. ``reference.shape``, selects its variant's keys)."""
    spec, node = SCHEMA, doc if isinstance(doc, dict) else {}
    for part in [p for p in path.split(".") if p]:
        if not isinstance(spec, Table):
            return None
        spec = spec.fields_for(node).get(part)
        node = node.get(part) if isinstance(node.get(part), dict) else {}
    return spec


def note(f) -> str:
    """A key's unit and what is allowed, in a few words (the comment beside it in a written
    scenario file): ``"kg, > 0"``, ``"N/m, each > 0"``. Made from the field's own
    definition (its units and range), so a new key of any kind gets one."""
    u = f.units
    if isinstance(f, (Number, Vector, NumberList)):
        r = _range_text(f.lo, f.hi, f.lo_open, f.hi_open)
        if isinstance(f, (Vector, NumberList)) and r and not (isinstance(f, Vector) and f.scalar_ok):
            r = f"each {r}"
        if isinstance(f, Vector) and f.nonzero:
            r = ", ".join(x for x in (r, "a direction, not all zero") if x)
        if isinstance(f, Vector) and f.scalar_ok:
            r = ", ".join(x for x in (r, f"one number or {f.n}") if x)
        parts = [u, r]
    elif isinstance(f, Integer):
        parts = [u, f"integer ≥ {f.lo}" if f.lo is not None else "integer"]
    elif isinstance(f, SPDMatrix):
        parts = [u, f"diagonal, each > 0, or an SPD {f.n}×{f.n} matrix"]
    elif isinstance(f, Rotation):
        parts = [u, "rotation matrix (rows): RᵀR = I to 1e-9, det R = +1"]
    elif isinstance(f, Increasing):
        parts = [u, "strictly increasing"]
    elif isinstance(f, Choice):
        parts = [u, f.allowed()]
    elif isinstance(f, Text):
        parts = [u]
    else:
        parts = [u or "", f.allowed() if not u else f.allowed().replace(f" ({u})", "")]
    return ", ".join(p for p in parts if p)


__all__ += ["spec_at", "note"]
