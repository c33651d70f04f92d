"""``SimResult``: the immutable record of one run; it summarises, exports and plots itself."""

from __future__ import annotations

import csv
import dataclasses
import json
from typing import Any

import numpy as np

from .errors import Status
from .summary import monotone_violation, reduce_series

__all__ = ["SimResult", "monotone_violation", "jsonable", "CSV_UNITS"]

_SERIES = ("t", "p", "v", "R", "w", "u", "u_dot", "thrust", "torque", "torque_cmd", "thrust_ddot",
           "V", "W", "heading_error", "V_heading", "p_d", "v_d", "delta", "delta_w")
_OPTIONAL = ("d_hat", "dw_hat", "g_d", "erg_margin", "erg_threshold", "erg_Vc", "erg_w", "p_a")
# d_hat, dw_hat: with a disturbance observer; g_d: recorded by simulate; erg_*, p_a: with the feedback governor
ROTOR_SERIES = ("rotor_speeds", "rotor_cmd")  # (N, n) rad/s in meta: a rotor-plant run's (exported, numbered 1..n)
# the unit of each series in timeseries.csv's header (ASCII; "1": dimensionless; V in N^2 with the unit time
# constant of docs/derivation.md section 7.7)
CSV_UNITS = {"t": "s", "p": "m", "v": "m/s", "R": "1", "w": "rad/s", "u": "N", "u_dot": "N/s", "thrust": "N",
             "torque": "N*m", "torque_cmd": "N*m", "thrust_ddot": "N/s^2", "V": "N^2", "W": "N^2/s", "heading_error": "rad",
             "V_heading": "-", "p_d": "m", "v_d": "m/s", "delta": "N", "delta_w": "N*m", "d_hat": "N", "dw_hat": "N*m",
             "g_d": "N", "rotor_speeds": "rad/s", "rotor_cmd": "rad/s",
             "erg_margin": "-", "erg_threshold": "-", "erg_Vc": "-", "erg_w": "m", "p_a": "m"}


@dataclasses.dataclass(frozen=True)
class SimResult:
    """Time series of a closed-loop run (leading axis: record times).

    t (N,) s; p, v, p_d, v_d (N, 3) world m, m/s; R (N, 3, 3) body→world; w (N, 3)
    body rad/s; u, u_dot (N,) the thrust states N, N/s; thrust (N,) the applied thrust;
    torque (N, 3) the applied (saturated) torque, torque_cmd the commanded one, N·m;
    thrust_ddot (N,) ü N/s²; V, W (N,) Lyapunov function and decrease rate;
    heading_error (N,) rad; V_heading (N,); delta, delta_w the true disturbance;
    d_hat, dw_hat (N, 3) the observer's estimates of them (None without an observer).
    g_d (N, 3) world N, the law's desired force (the thrust u Re tracks it; ``tilt``);
    None where the run did not record it (the RotorPy and Basilisk plants).
    status : Status; t_fail : time of the failure, s (nan if none): NONFINITE, the step
    that failed; THRUST_REVERSED, the first record with u < 0.
    backend : "jax" or "c", what ran the loop (``simulate(backend=...)``).
    """

    t: np.ndarray
    p: np.ndarray
    v: np.ndarray
    R: np.ndarray
    w: np.ndarray
    u: np.ndarray
    u_dot: np.ndarray
    thrust: np.ndarray
    torque: np.ndarray
    torque_cmd: np.ndarray
    thrust_ddot: np.ndarray
    V: np.ndarray
    W: np.ndarray
    heading_error: np.ndarray
    V_heading: np.ndarray
    p_d: np.ndarray
    v_d: np.ndarray
    delta: np.ndarray
    delta_w: np.ndarray
    status: Status = Status.OK
    t_fail: float = float("nan")
    compile_time: float = 0.0
    run_time: float = 0.0
    dt: float = 0.0
    control_rate: float | None = None
    torque_max: np.ndarray | None = None
    thrust_range: tuple[float, float] | None = None
    meta: dict = dataclasses.field(default_factory=dict)
    d_hat: np.ndarray | None = None
    dw_hat: np.ndarray | None = None
    g_d: np.ndarray | None = None
    erg_margin: np.ndarray | None = None     # the feedback governor's Δ = Γ_c − V_c (docs/bounded.md §11)
    erg_threshold: np.ndarray | None = None  # its Γ_c(V2) (or the robust Γ̃)
    erg_Vc: np.ndarray | None = None         # its chain's V_c
    erg_w: np.ndarray | None = None          # its target w (N, 3)
    p_a: np.ndarray | None = None            # the applied reference the law tracked (N, 3)
    loop_summary: dict | None = None   # the summary folded over every step when records skip steps
    backend: str = "jax"               # what ran the loop: "jax" (XLA) or "c" (the generated C)

    # -- construction --------------------------------------------------------
    @classmethod
    def from_records(cls, recs: dict, *, alive: bool, t_fail: float, plant=None, **kw) -> "SimResult":
        arrs = {k: np.asarray(recs[k]) for k in _SERIES + _OPTIONAL if k in recs}
        status = Status.OK
        if not alive:
            status = Status.NONFINITE
            keep = arrs["t"] <= t_fail + 0.5 * max(kw.get("dt", 0.0), 0.0)
            keep[0] = True
            arrs = {k: v[keep] for k, v in arrs.items()}
        elif kw.get("loop_summary") is not None and kw["loop_summary"]["u_min"] < 0.0:
            status = Status.THRUST_REVERSED
            t_fail = kw["loop_summary"]["t_reversed"]                 # the first step with u < 0
        elif np.min(arrs["u"]) < 0.0:
            status = Status.THRUST_REVERSED
            t_fail = float(arrs["t"][np.argmax(arrs["u"] < 0.0)])  # the first record with u < 0
        torque_max = thrust_range = None
        if plant is not None and plant.limits is not None:
            tm = np.asarray(plant.limits.torque_max)
            torque_max = tm if np.any(np.isfinite(tm)) else None
            lo, hi = float(plant.limits.thrust_min), float(plant.limits.thrust_max)
            thrust_range = (lo, hi) if (np.isfinite(lo) or np.isfinite(hi)) else None
        for a in arrs.values():
            a.setflags(write=False)
        return cls(**arrs, status=status, t_fail=float("nan") if status == Status.OK else t_fail,
                   torque_max=torque_max, thrust_range=thrust_range, **kw)

    # -- derived quantities --------------------------------------------------
    @property
    def position_error(self) -> np.ndarray:
        """‖p − p_d‖ (N,), m."""
        return np.linalg.norm(self.p - self.p_d, axis=1)

    @property
    def tilt(self) -> np.ndarray | None:
        """(N,) rad: the angle between the thrust axis Re and its desired direction g_d/‖g_d‖
        (None without g_d); the thrust axis is ``meta["thrust_axis"]``."""
        e = self.meta.get("thrust_axis")
        if self.g_d is None or e is None:
            return None
        e = np.asarray(e, dtype=float)
        Re = np.einsum("nij,j->ni", self.R, e / np.linalg.norm(e))
        gd = np.asarray(self.g_d)
        ang = np.arctan2(np.linalg.norm(np.cross(Re, gd), axis=1), np.einsum("ni,ni->n", Re, gd))
        return np.where(np.linalg.norm(gd, axis=1) > 0, ang, np.nan)   # no desired direction at g_d = 0

    @property
    def ok(self) -> bool:
        return self.status == Status.OK

    def saturation(self) -> dict[str, Any]:
        """Fraction of the recorded samples at which each limit was active."""
        out: dict[str, Any] = {}
        if self.torque_max is not None:
            act = np.abs(self.torque_cmd) > self.torque_max * (1 + 1e-12)
            out["torque"] = [float(x) for x in act.mean(axis=0)]
            out["torque_any"] = float(act.any(axis=1).mean())
        if self.thrust_range is not None:
            lo, hi = self.thrust_range
            out["thrust_min"] = float(np.mean(self.u <= lo * (1 + 1e-12)))
            out["thrust_max"] = float(np.mean(self.u >= hi * (1 - 1e-12))) if np.isfinite(hi) else 0.0
        return out

    def settle_time(self, tol: float = 0.01) -> float:
        """Earliest time after which the position error stays below ``tol`` m (nan if never);
        over every step when the records skip steps and ``tol`` is the loop's (0.01 m)."""
        loop = self.loop_summary
        if loop is not None and tol == loop["settle_tol_m"]:
            return loop["settle_time_s"]
        return reduce_series(self.arrays(), tol, self.t)["settle_time_s"]

    def summary(self, settle_tol: float = 0.01, t_rms_from: float | None = None) -> dict[str, Any]:
        """Final, RMS and max position error, settle time, input peaks, saturation, V monotone, status.

        The reduction is :func:`thrusttrack.summary.reduce_series`, the one the compiled
        loop accumulates (its definitions are there); ``t_rms_from`` restricts the RMS to
        t ≥ t_rms_from. When the records skip steps (``simulate``'s default records every
        10 ms), the errors, peaks, V monotone, settle time and status are the loop's, over
        every step, for ``settle_tol`` = 0.01 m and no ``t_rms_from``; otherwise (and the
        saturation fractions and torque variation always) they are over the records.
        """
        sel = None if t_rms_from is None else self.t >= t_rms_from
        loop = self.loop_summary
        if loop is not None and t_rms_from is None and settle_tol == loop["settle_tol_m"]:
            red = loop           # over every step (the records skip some)
        else:
            red = reduce_series(self.arrays(), settle_tol, self.t, rms_select=sel)
        tv = np.sum(np.abs(np.diff(self.torque, axis=0)), axis=0) / max(self.t[-1] - self.t[0], 1e-300) if self.t.size > 1 else np.zeros(3)
        return {
            "status": self.status.name,
            "ok": self.ok,
            "message": self.status.message,
            "t_final": float(self.t[-1]),
            "t_fail": None if np.isnan(self.t_fail) else float(self.t_fail),
            "final_position_error_m": float(red["final_position_error_m"]),
            "rms_position_error_m": float(red["rms_position_error_m"]),
            "max_position_error_m": float(red["max_position_error_m"]),
            "settle_time_s": red["settle_time_s"],
            "settle_tol_m": settle_tol,
            "peak_thrust_N": float(red["peak_thrust_N"]),
            "min_thrust_N": float(red["min_thrust_N"]),
            "peak_torque_Nm": [float(x) for x in red["peak_torque_Nm"]],
            "torque_total_variation_per_s": [float(x) for x in tv],
            "saturation": self.saturation(),
            "V_initial": float(red["V_initial"]),
            "V_final": float(red["V_final"]),
            "V_monotone": bool(red["V_monotone"]),
            "V_max_rise": float(red["V_max_rise"]),
            "final_heading_error_rad": float(red["final_heading_error_rad"]),
            "compile_time_s": self.compile_time,
            "run_time_s": self.run_time,
            "dt_s": self.dt,
            "control_rate_hz": self.control_rate,
            "backend": self.backend,
        }

    # -- export --------------------------------------------------------------
    def arrays(self) -> dict[str, np.ndarray]:
        out = {k: getattr(self, k) for k in _SERIES}
        out.update({k: getattr(self, k) for k in _OPTIONAL if getattr(self, k) is not None})
        return out

    def exported(self) -> dict[str, np.ndarray]:
        """The series the files hold: :meth:`arrays`, and a rotor-plant run's rotor speeds
        and commands (``meta``, :data:`ROTOR_SERIES`)."""
        out = self.arrays()
        out.update({k: np.asarray(self.meta[k]) for k in ROTOR_SERIES if k in self.meta})
        return out

    def to_npz(self, path) -> None:
        np.savez_compressed(path, **self.exported(), status=np.asarray(self.status.name))

    def to_csv(self, path) -> None:
        """One column per scalar series, one row per record, each number as Python's
        shortest repr (it reads back to the same float64). The header names each column
        and its unit, ``name [unit]`` (ASCII): ``t [s]``, ``p_x [m]``, ``R_01 [1]``,
        ``torque_x [N*m]``, … (:data:`CSV_UNITS`; V in N² and W in N²/s with the unit time constant
        of docs/derivation.md §7.7)."""
        names: list[str] = []
        cols: list[np.ndarray] = []
        for k, a in self.exported().items():
            a = np.asarray(a, dtype=float)
            unit = f" [{CSV_UNITS[k]}]"
            if k in ROTOR_SERIES:   # rotor_speeds_1 … rotor_speeds_n
                names += [f"{k}_{i + 1}{unit}" for i in range(a.shape[1])]
                cols.append(a)
            elif a.ndim == 1:
                names.append(k + unit)
                cols.append(a[:, None])
            elif a.ndim == 2:
                names += [f"{k}_{'xyz'[i]}{unit}" for i in range(a.shape[1])]
                cols.append(a)
            else:
                names += [f"{k}_{i}{j}{unit}" for i in range(3) for j in range(3)]
                cols.append(a.reshape(a.shape[0], 9))
        rows = np.concatenate(cols, axis=1).tolist()   # Python floats: repr as repr(float(x))
        with open(path, "w", newline="", encoding="ascii") as fh:
            csv.writer(fh).writerow(names)
            fh.write("".join(",".join(map(repr, row)) + "\r\n" for row in rows))  # the csv module's line end

    def to_json(self, path, **summary_kw) -> None:
        with open(path, "w") as fh:
            json.dump(jsonable(self.summary(**summary_kw)), fh, indent=2)

    def plot(self, out_dir=None, *, prefix: str = "", title: str | None = None, show: bool = False):
        """Draw the paper's figures (3-D path; velocities, inputs and V). Returns the figures,
        and writes ``{prefix}path3d.png`` and ``{prefix}histories.png`` into ``out_dir`` if given
        (created if it does not exist)."""
        from . import plotting

        figs = plotting.figures(self, title=title)
        if out_dir is not None:
            plotting.save(figs, out_dir, prefix)  # creates out_dir if needed
        if show:
            import matplotlib.pyplot as plt
            plt.show()
        return figs


def jsonable(x):
    """A copy of ``x`` that ``json.dump`` writes as standard JSON: NaN/inf → null,
    NumPy scalars → Python numbers (used by every JSON the project writes)."""
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return jsonable(x.item())
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x
