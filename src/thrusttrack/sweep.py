"""Monte Carlo robustness sweeps with a crash-safe chunk store.

One concept: the Monte Carlo sweep (case drawing, the chunk store and its resumption, replay).

A sweep samples N initial conditions around a scenario (attitude uniform on SO(3) or
within a maximum angle, position and velocity errors and the body rate uniform in balls
of stated radii, optionally a band-limited unknown force per case), runs them batched
(:func:`thrusttrack.simulate_batch`, ``vmap`` over the closed loop of :func:`thrusttrack.simulate`), and reduces each run to
a row of summaries: final and maximum position error, minimum and final thrust, time
at the thrust limits, non-finite flag and failure time; and, folded at every step (not
only the records), the settle time, the RMS error, the time the clip is active and the
steps at which the law's unclipped command leaves the plant's limits.

A scenario in the guaranteed mode (``[governor]``, docs/bounded.md) gives every case its
own governor plan (its σ, u0 and applied reference depend on the initial state), planned
for the whole chunk at once (:meth:`thrusttrack.laws.governor.Governor.plan_batch`); a
case with no certified plan is not flown (``planned`` False) and does not converge.

Case ``i`` is drawn from ``numpy.random.default_rng([seed, i])`` alone, so any case
can be replayed by itself (``replay``), and the cases do not depend on the chunking.

The store (``out_dir``): ``manifest.json`` (what the sweep is), ``chunks/chunk_K.npz``
(one per chunk, each written to a temporary file and renamed into place, so a chunk is
either complete or absent), then ``results.npz``, ``summary.json``, ``worst.csv`` and
``basin.png``. Killed at any moment and restarted with the same arguments, a sweep
runs only the chunks that are absent; the final result equals an uninterrupted run's
bit for bit (every chunk has the same batch shape: the last one is padded). A chunk
that cannot be read, or does not hold its cases, is run again (and reported), never
trusted. ``case_scenario`` turns case i into a scenario of its own that repeats it
exactly (what ``--replay`` writes).
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import os
import time
import warnings
import zipfile
from typing import Callable

import jax.numpy as jnp
import numpy as np

from . import so3
from ._validate import finite_scalar
from .batch import simulate_batch
from .body import State
from .disturbances import BandLimited, Sum
from .errors import ParameterError
from .outputs import atomic_file
from .plant import Limits, Plant
from .simulate import RunSpec

__all__ = ["SweepSpec", "SweepResult", "sample_case", "case_scenario", "run_sweep", "replay", "load_results",
           "noise_seed", "check_rotor_spec"]

FIELDS = ("final_error", "max_error_late", "min_u", "final_u", "frac_u_min", "frac_u_max", "ends_at_limit",
          "nonfinite", "t_fail", "final_V", "tilt0_deg", "angle0_deg", "pos0_error", "rate0",
          # folded at every step (thrusttrack.summary.box_counts against the plant's limits)
          "settle_time", "rms_error", "clip_time", "torque_violation_steps", "thrust_violation_steps",
          "peak_torque_cmd", "u_lo", "u_hi", "V_initial", "V_max",
          # the guaranteed mode (nan / False otherwise)
          "governed", "planned", "sigma", "u0", "level",
          # the feedback governor, [governor.erg] (nan otherwise): the least margin Δ, the target's final distance to p_d
          "erg_margin_min", "erg_w_final_error")
MAX_RECORDS = 200
# a rotor-plant sweep's ([plant.rotors]) rows besides: the fraction of the recorded control samples at
# which the mixer changed the command, and the rotor speeds' range over the records (rad/s)
ROTOR_FIELDS = ("rotor_saturation", "rotor_speed_min", "rotor_speed_max", "noise_seed")
NOISE_STREAM = 1   # case i's mocap noise seed: default_rng([seed, i, NOISE_STREAM]), apart from its state's draws


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """What a sweep samples and how it judges a case.

    n : number of cases ≥ 1; seed : integer ≥ 0; chunk : cases per batched chunk ≥ 1 (at most n:
        a larger chunk is taken as n, so a small sweep is not padded to the default 250)
    max_attitude_deg : attitude error bound, (0, 180]; 180 means uniform on SO(3)
    position_error, velocity_error : radii (m, m/s) of the uniform balls around p_d(0), ṗ_d(0)
    body_rate : radius (rad/s) of the uniform ball of body rates around the scenario's
        initial ω (0: the scenario's ω); drawn after the other draws of a case, so the
        attitudes, positions, velocities and forces do not depend on it
    disturbance : bound (N) of a band-limited random unknown force per case (0: none)
    tol : m; a case converged if it ends finite, with u ≥ 0 and position error < tol
    """

    n: int
    seed: int = 0
    chunk: int = 250
    max_attitude_deg: float = 180.0
    position_error: float = 1.0
    velocity_error: float = 0.0
    disturbance: float = 0.0
    tol: float = 0.01
    body_rate: float = 0.0

    def __post_init__(self):
        for name, lo in (("n", 1), ("seed", 0), ("chunk", 1)):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < lo:
                raise ParameterError(f"--{name}", f"must be an integer ≥ {lo}", v)
        a = finite_scalar("--max-attitude-deg", self.max_attitude_deg, positive=True)
        if a > 180.0:
            raise ParameterError("--max-attitude-deg", "must be in (0, 180] degrees", a)
        finite_scalar("--position-error", self.position_error, nonneg=True)
        finite_scalar("--velocity-error", self.velocity_error, nonneg=True)
        finite_scalar("--disturbance", self.disturbance, nonneg=True)
        finite_scalar("--body-rate", self.body_rate, nonneg=True)
        finite_scalar("--tol", self.tol, positive=True)
        if self.chunk > self.n:  # a chunk is never larger than the sweep: --n 20 runs one chunk of 20, not 250
            object.__setattr__(self, "chunk", int(self.n))

    @property
    def n_chunks(self) -> int:
        return -(-self.n // self.chunk)


def _ball(rng, radius):
    d = rng.normal(size=3)
    n = np.linalg.norm(d)
    return d / n * radius * rng.uniform() ** (1.0 / 3.0) if n > 0 else np.zeros(3)


def _desired(traj):
    """The path the user asked for (a governed reference's desired path, docs/bounded.md)."""
    from .laws.governor import GovernedReference

    return traj.desired if isinstance(traj, GovernedReference) else traj


def sample_case(setup, spec: SweepSpec, i: int):
    """(state0, disturbance or None) of case ``i``: a pure function of (seed, i). The balls
    are around the DESIRED path's p_d(0), ṗ_d(0) (also in the guaranteed mode, whose applied
    reference starts on the scenario's own vehicle), so a scenario and its guaranteed twin
    draw the same states from the same seed."""
    rng = np.random.default_rng([spec.seed, i])
    traj = _desired(setup.controller.trajectory)
    ref0 = np.asarray(traj.derivatives(0.0))  # scenarios start at t = 0
    base = setup.state0
    if spec.max_attitude_deg >= 180.0:
        R = so3.random_rotation(rng)
    else:
        R = so3.random_rotation(rng, max_angle=np.radians(spec.max_attitude_deg)) @ np.asarray(base.R)
    p = ref0[0] + _ball(rng, spec.position_error)
    v = ref0[1] + _ball(rng, spec.velocity_error)
    dist = None
    if spec.disturbance > 0:
        dist = BandLimited(bound=spec.disturbance, band=(0.05, 1.0), seed=int(rng.integers(0, 2**31 - 1)))
    w = np.asarray(base.w, dtype=float)
    if spec.body_rate > 0:
        w = w + _ball(rng, spec.body_rate)
    return State(p, v, np.asarray(R), w), dist


def noise_seed(spec: SweepSpec, i: int) -> int:
    """Case ``i``'s motion-capture noise seed on the rotor plant, in [0, 2³²): a pure function
    of (seed, i), drawn from its own stream so the case's state draws do not depend on it."""
    return int(np.random.default_rng([spec.seed, int(i), NOISE_STREAM]).integers(0, 2**32))


def check_rotor_spec(scenario, spec: SweepSpec) -> None:
    """A rotor-plant scenario ([plant.rotors]) takes no --disturbance (its plant has no unknown
    force but the wind); checked before anything is written."""
    if scenario.config.get("plant", {}).get("rotors") is not None and spec.disturbance > 0:
        raise ParameterError("--disturbance", f"{scenario.source} has [plant.rotors]: the rotor plant takes a constant "
                             "wind (plant.rotors.wind), not a random unknown force; sweep with --disturbance 0",
                             spec.disturbance)


def _plant_for(plant: Plant, dist):
    if dist is None:
        return plant
    d = dist if plant.disturbance is None else Sum((plant.disturbance, dist))
    return Plant(body=plant.body, forces=plant.forces, torques=plant.torques, disturbance=d, limits=plant.limits)


def _record_every(setup) -> int:
    """Records per run kept to ≤ MAX_RECORDS (the rows need the series, not every step)."""
    sim = dict(setup.sim)
    rate = setup.rotors.control.sample_rate if setup.rotors is not None else sim.get("control_rate")
    spec = RunSpec.make(0.0, float(sim["t_final"]), float(sim["dt"]), rate, 1)
    return max(1, -(-spec.n_records // MAX_RECORDS))


def _tilt_deg(params, traj, state):
    """Angle between the thrust axis Re and the desired force g_d at t = 0 (deg)."""
    ref = traj.reference(0.0)
    from .laws.backstepping import desired_force

    gd = desired_force(params, ref, State(*(jnp.asarray(x) for x in state)))
    n = jnp.asarray(state.R) @ params.e
    c = jnp.dot(n, gd) / jnp.maximum(jnp.linalg.norm(gd), 1e-300)
    return float(np.degrees(np.arccos(np.clip(float(c), -1.0, 1.0))))


def run_chunk(setup, spec: SweepSpec, k: int, timing: dict | None = None) -> dict:
    """Run chunk ``k`` (cases k·chunk … ) batched; returns its summary rows (numpy).
    ``timing``: a dict whose "compile" and "simulate" seconds are increased by the batch's."""
    if setup.rotors is not None:
        return _rotor_chunk(setup, spec, k, timing)
    lo = k * spec.chunk
    idx = np.arange(lo, lo + spec.chunk)
    real = idx < spec.n
    cases = [sample_case(setup, spec, int(i) if r else lo) for i, r in zip(idx, real)]  # pad with case lo
    ctrl, plant = setup.controller, setup.plant
    sim = dict(setup.sim)
    t_final = float(sim["t_final"])
    rate = sim.get("control_rate")
    step = float(sim["dt"]) if rate is None else 1.0 / float(rate)   # one folded sample
    plants = [_plant_for(plant, c[1]) for c in cases] if spec.disturbance > 0 else plant
    trajs = ext0 = None
    desired = _desired(ctrl.trajectory)  # the tilt and offset are measured against the desired path
    B = len(cases)
    governed = setup.governor is not None
    planned = np.zeros(B, dtype=bool)
    sigma, u0, level = np.full(B, np.nan), np.full(B, np.nan), np.full(B, np.nan)
    if governed:  # the guaranteed mode: each case its own plan, planned for the chunk at once
        plans = setup.governor.plan_batch(ctrl, [c[0] for c in cases])
        planned = np.array([pl is not None for pl in plans])
        if not planned.any():  # nothing to fly: every row is a failure to plan
            return _unplanned_rows(setup, spec, cases, idx, real, desired)
        stand_in = plans[int(np.argmax(planned))]
        flown = [pl if pl is not None else stand_in for pl in plans]  # an unplanned case flies a stand-in, not counted
        trajs = [pl.reference for pl in flown]
        ext0 = (np.array([float(pl.ext0.u) for pl in flown]), np.zeros(B))
        for b, pl in enumerate(plans):
            if pl is not None:
                sigma[b], u0[b], level[b] = pl.sigma, float(pl.ext0.u), pl.certificate.level
    states = [c[0] for c in cases]
    if governed and not planned.all():
        states = [s if ok else states[int(np.argmax(planned))] for s, ok in zip(states, planned)]
    res = simulate_batch(ctrl, states, plants=plants, trajectories=trajs, ext0=ext0, t_final=t_final,
                         dt=float(sim["dt"]), control_rate=rate, record_every=_record_every(setup),
                         box=plant.limits if plant.limits is not None else Limits())
    if timing is not None:
        timing["compile"] = timing.get("compile", 0.0) + res.compile_time
        timing["simulate"] = timing.get("simulate", 0.0) + res.run_time
    recs, alive, t_fail = res.records, res.alive, res.t_fail
    alive, t_fail = np.asarray(alive), np.asarray(t_fail)
    err = np.linalg.norm(recs["p"] - recs["p_d"], axis=-1)  # (B, T)
    t = recs["t"][0]
    late = t >= 0.8 * t_final
    lim = plant.limits
    u = recs["u"]
    lo_u = float(lim.thrust_min) if lim is not None else -np.inf
    hi_u = float(lim.thrust_max) if lim is not None else np.inf
    sm, bx = res.summary_arrays, res.box_arrays
    rows = {
        "index": idx[real],
        "final_error": err[:, -1],
        "max_error_late": np.max(err[:, late], axis=1),
        "min_u": np.min(u, axis=1),
        "final_u": u[:, -1],
        "frac_u_min": np.mean(u <= lo_u * (1 + 1e-12), axis=1) if np.isfinite(lo_u) else np.zeros(len(idx)),
        "frac_u_max": np.mean(u >= hi_u * (1 - 1e-12), axis=1) if np.isfinite(hi_u) else np.zeros(len(idx)),
        "ends_at_limit": (u[:, -1] <= lo_u * (1 + 1e-12)) | (u[:, -1] >= hi_u * (1 - 1e-12)),
        "nonfinite": ~alive,
        "t_fail": t_fail,
        "final_V": recs["V"][:, -1],
        **_initial_rows(setup, cases, desired),
        "settle_time": np.asarray(sm["settle_time_s"], dtype=float),
        "rms_error": np.asarray(sm["rms_position_error_m"], dtype=float),
        "clip_time": np.asarray(bx["outside_steps"], dtype=float) * step,
        "torque_violation_steps": np.asarray(bx["torque_outside_steps"], dtype=np.int64),
        "thrust_violation_steps": np.asarray(bx["thrust_outside_steps"], dtype=np.int64),
        "peak_torque_cmd": np.max(np.asarray(bx["peak_torque_cmd_Nm"]), axis=1),
        "u_lo": np.asarray(bx["min_u_N"], dtype=float),
        "u_hi": np.asarray(bx["max_u_N"], dtype=float),
        "V_initial": np.asarray(sm["V_initial"], dtype=float),
        "V_max": np.asarray(bx["V_max"], dtype=float),
        "governed": np.full(B, governed),
        "planned": planned,
        "sigma": sigma, "u0": u0, "level": level,
    }
    erg = getattr(ctrl.params, "erg", None)
    rows["erg_margin_min"] = rows["erg_w_final_error"] = np.full(B, np.nan)
    if erg is not None and "erg" in recs:   # the feedback governor (docs/bounded.md §11): its margin and target
        from .laws.erg import erg_records
        g = erg_records(erg, recs["V"], recs["erg"])
        rows["erg_margin_min"] = np.min(g["erg_margin"], axis=1)
        rows["erg_w_final_error"] = np.linalg.norm(g["erg_w"][:, -1] - recs["p_d"][:, -1], axis=-1)
    if governed:  # a case without a plan was not flown: its run rows are a failure, not the stand-in's
        for f in _RUN_FIELDS:
            rows[f] = _unflown(rows[f], planned)
        rows["nonfinite"] = rows["nonfinite"] & planned
    return {k_: (v[real] if k_ != "index" else v) for k_, v in rows.items()}


def _rotor_chunk(setup, spec: SweepSpec, k: int, timing: dict | None) -> dict:
    """:func:`run_chunk` on the rotor plant: :func:`thrusttrack.rotors.simulate_rotors_batch`,
    one noise seed per case (:func:`noise_seed`). The rows as on the rigid-body plant, with
    no thrust or torque limits (the mixer's saturation is ``rotor_saturation``; ``clip_time``
    is the time it is active, over the records)."""
    from .rotors.loop import simulate_rotors_batch

    lo = k * spec.chunk
    idx = np.arange(lo, lo + spec.chunk)
    real = idx < spec.n
    ids = [int(i) if r else lo for i, r in zip(idx, real)]    # pad with case lo
    cases = [sample_case(setup, spec, i) for i in ids]
    seeds = [noise_seed(spec, i) for i in ids]
    ctrl, sim, rr = setup.controller, dict(setup.sim), setup.rotors
    t_final = float(sim["t_final"])
    every = _record_every(setup)
    recs, alive, t_fail, ct, rt = simulate_rotors_batch(rr.control, ctrl.trajectory, setup.plant, [c[0] for c in cases],
                                                        t_final=t_final, dt=float(sim["dt"]), seeds=seeds,
                                                        summary_only=False, record_every=every)
    if timing is not None:
        timing["compile"] = timing.get("compile", 0.0) + ct
        timing["simulate"] = timing.get("simulate", 0.0) + rt
    B = len(cases)
    err = np.linalg.norm(recs["p"] - recs["p_d"], axis=-1)
    late = recs["t"][0] >= 0.8 * t_final
    u, sm = recs["u"], recs["summary"]
    clipped = recs["clipped"]
    zeros = np.zeros(B, dtype=np.int64)
    rows = {
        "index": idx[real], "final_error": err[:, -1], "max_error_late": np.max(err[:, late], axis=1),
        "min_u": np.min(u, axis=1), "final_u": u[:, -1], "frac_u_min": np.zeros(B), "frac_u_max": np.zeros(B),
        "ends_at_limit": np.zeros(B, dtype=bool), "nonfinite": ~np.asarray(alive), "t_fail": np.asarray(t_fail),
        "final_V": recs["V"][:, -1], **_initial_rows(setup, cases, ctrl.trajectory),
        "settle_time": np.asarray(sm["settle_time_s"], dtype=float),
        "rms_error": np.asarray(sm["rms_position_error_m"], dtype=float),
        "clip_time": np.sum(clipped, axis=1) * every / rr.control.sample_rate,
        "torque_violation_steps": zeros, "thrust_violation_steps": zeros.copy(),
        "peak_torque_cmd": np.max(np.abs(recs["torque_cmd"]), axis=(1, 2)),
        "u_lo": np.min(u, axis=1), "u_hi": np.max(u, axis=1),
        "V_initial": np.asarray(sm["V_initial"], dtype=float), "V_max": np.max(recs["V"], axis=1),
        "governed": np.zeros(B, dtype=bool), "planned": np.zeros(B, dtype=bool),
        "sigma": np.full(B, np.nan), "u0": np.full(B, np.nan), "level": np.full(B, np.nan),
        "erg_margin_min": np.full(B, np.nan), "erg_w_final_error": np.full(B, np.nan),
        "rotor_saturation": np.mean(clipped, axis=1),
        "rotor_speed_min": np.min(recs["rotor_speeds"], axis=(1, 2)),
        "rotor_speed_max": np.max(recs["rotor_speeds"], axis=(1, 2)),
        "noise_seed": np.asarray(seeds, dtype=np.int64),
    }
    return {k_: (v[real] if k_ != "index" else v) for k_, v in rows.items()}


# the rows of a flown run (a case the guaranteed mode cannot plan has none)
_RUN_FIELDS = ("final_error", "max_error_late", "min_u", "final_u", "frac_u_min", "frac_u_max", "ends_at_limit",
               "t_fail", "final_V", "settle_time", "rms_error", "clip_time", "torque_violation_steps",
               "thrust_violation_steps", "peak_torque_cmd", "u_lo", "u_hi", "V_initial", "V_max")


def _unflown(a, planned):
    a = np.array(a)
    fill = False if a.dtype == bool else (-1 if a.dtype.kind == "i" else np.nan)
    a[~planned] = fill
    return a


def _initial_rows(setup, cases, desired):
    ctrl = setup.controller
    return {
        "tilt0_deg": np.array([_tilt_deg(ctrl.params, desired, c[0]) for c in cases]),
        "angle0_deg": np.array([np.degrees(np.linalg.norm(np.asarray(so3.log(np.asarray(setup.state0.R).T @ c[0].R))))
                                for c in cases]),
        "pos0_error": np.array([np.linalg.norm(c[0].p - np.asarray(desired.derivatives(0.0))[0]) for c in cases]),
        "rate0": np.array([np.linalg.norm(np.asarray(c[0].w) - np.asarray(setup.state0.w)) for c in cases]),
    }


def _unplanned_rows(setup, spec, cases, idx, real, desired):
    B = len(cases)
    no = np.zeros(B, dtype=bool)
    rows = {f: _unflown(np.zeros(B, dtype=np.int64 if f.endswith("_steps") else (bool if f == "ends_at_limit" else float)),
                        no) for f in _RUN_FIELDS}
    rows.update(index=idx[real], nonfinite=no.copy(), governed=np.ones(B, dtype=bool), planned=no.copy(),
                sigma=np.full(B, np.nan), u0=np.full(B, np.nan), level=np.full(B, np.nan),
                erg_margin_min=np.full(B, np.nan), erg_w_final_error=np.full(B, np.nan),
                **_initial_rows(setup, cases, desired))
    return {k_: (v[real] if k_ != "index" else v) for k_, v in rows.items()}


# ----------------------------------------------------------------------------
# the store
# ----------------------------------------------------------------------------

def _manifest(scenario, spec: SweepSpec) -> dict:
    from . import __version__

    text = scenario.to_toml()
    return {"kind": "thrusttrack-sweep", "scenario": scenario.name,
            "scenario_sha256": hashlib.sha256(text.encode()).hexdigest(),
            "spec": dataclasses.asdict(spec), "thrusttrack_version": __version__}


def _chunk_path(out_dir: str, k: int) -> str:
    return os.path.join(out_dir, "chunks", f"chunk_{k:06d}.npz")


def _open_store(out_dir: str, manifest: dict) -> None:
    os.makedirs(os.path.join(out_dir, "chunks"), exist_ok=True)
    mpath = os.path.join(out_dir, "manifest.json")
    if os.path.exists(mpath):
        try:
            with open(mpath, encoding="utf-8") as fh:
                old = json.load(fh)
        except (OSError, ValueError):
            raise ParameterError("--out", f"{mpath} is not a sweep manifest; use a new folder") from None
        if old != manifest:
            diff = [k for k in manifest if old.get(k) != manifest[k]]
            raise ParameterError("--out", f"holds a different sweep (differs in {', '.join(diff)}); "
                                 "use a new folder, or the same arguments to resume", out_dir)
    else:
        def w(tmp):
            with open(tmp, "w", encoding="utf-8") as fh:
                json.dump(manifest, fh, indent=2)
        atomic_file(mpath, w)


def _done_chunks(out_dir: str, spec: SweepSpec) -> tuple[set[int], list[tuple[int, str]]]:
    """The chunks in the store that are complete, and the unreadable ones as (k, reason).

    A chunk counts only if it opens, holds every field, and its ``index`` is exactly its
    cases; anything else (a truncated file, a foreign one) is recomputed, never trusted."""
    done, bad = set(), []
    for k in range(spec.n_chunks):
        p = _chunk_path(out_dir, k)
        if not os.path.exists(p):
            continue
        lo = k * spec.chunk
        expect = np.arange(lo, min(lo + spec.chunk, spec.n))
        try:
            with np.load(p) as z:
                n = len(expect)
                ok = (np.array_equal(z["index"], expect)
                      and all(f in z.files and z[f].shape == (n,) for f in FIELDS))
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
            bad.append((k, f"{type(exc).__name__}: {exc}"))
            continue
        if ok:
            done.add(k)
        else:
            bad.append((k, "it does not hold this chunk's cases and fields"))
    return done, bad


@dataclasses.dataclass(frozen=True)
class SweepResult:
    """All cases of a sweep (arrays indexed by case) and the spec."""

    spec: SweepSpec
    rows: dict
    # seconds of this call, by part: compile (building the batch's program), simulate (the
    # batches), rows (drawing the cases, reducing the series to rows), write (the chunks,
    # the results and the report); empty when the result was loaded, not run
    timing: dict = dataclasses.field(default_factory=dict, compare=False)

    @property
    def converged(self) -> np.ndarray:
        r = self.rows
        return (~r["nonfinite"]) & (r["final_error"] < self.spec.tol) & (r["min_u"] >= 0.0)

    @property
    def settled(self) -> np.ndarray:
        """Converged, and the error stays below 1 cm from a time on (the summary's settle time, every step)."""
        return self.converged & np.isfinite(self.rows["settle_time"])

    @property
    def mode(self) -> str:
        return "guaranteed" if bool(np.any(self.rows["governed"])) else "law"

    def summary(self, n_worst: int = 10) -> dict:
        r, n = self.rows, self.spec.n
        reversed_ = (~r["nonfinite"]) & (r["final_u"] < 0)
        order = np.argsort(np.where(r["nonfinite"] | ~np.isfinite(r["final_error"]), np.inf, r["final_error"]))[::-1][:n_worst]
        flown = np.isfinite(r["clip_time"])
        st = r["settle_time"][self.settled]
        viol_t, viol_u = r["torque_violation_steps"][flown], r["thrust_violation_steps"][flown]
        out = {
            "n": n, "seed": self.spec.seed, "mode": self.mode,
            "converged_fraction": float(np.mean(self.converged)),
            "tol_m": self.spec.tol,
            "settled_fraction": float(np.mean(self.settled)),
            "settle_time_s": _quantiles(st),
            "rms_error_m": _quantiles(r["rms_error"][flown]),
            "clip_time_s": dict(_quantiles(r["clip_time"][flown]), cases_clipping=int(np.sum(r["clip_time"][flown] > 0))),
            "unclipped_command_violations": {
                "torque_steps": int(viol_t.sum()), "thrust_steps": int(viol_u.sum()),
                "cases": int(np.sum((viol_t > 0) | (viol_u > 0))),
                "peak_torque_cmd_Nm": float(np.max(r["peak_torque_cmd"][flown])) if flown.any() else None,
                "u_range_N": [float(np.min(r["u_lo"][flown])), float(np.max(r["u_hi"][flown]))] if flown.any() else None},
            "thrust_reversed_fraction": float(np.mean(reversed_)),
            "ended_at_thrust_limit_fraction": float(np.mean((~r["nonfinite"]) & r["ends_at_limit"])),
            "nonfinite_count": int(np.sum(r["nonfinite"])),
            "worst": [{"case": int(r["index"][i]), "final_error_m": float(r["final_error"][i]),
                       "tilt0_deg": float(r["tilt0_deg"][i]), "pos0_error_m": float(r["pos0_error"][i]),
                       "min_u_N": float(r["min_u"][i]), "nonfinite": bool(r["nonfinite"][i])} for i in order],
            "spec": dataclasses.asdict(self.spec),
        }
        if "rotor_saturation" in r:   # the rotor plant ([plant.rotors])
            out["rotors"] = {"saturation_fraction": _quantiles(r["rotor_saturation"]),
                             "speed_min_rad_s": float(np.min(r["rotor_speed_min"])),
                             "speed_max_rad_s": float(np.max(r["rotor_speed_max"]))}
        if self.mode == "guaranteed":
            ok = r["planned"]
            out["governor"] = {
                "not_planned": int(np.sum(~ok)), "sigma_1_per_s": _quantiles(r["sigma"][ok]),
                "level": _quantiles(r["level"][ok]),
                # the certified set is invariant: V2 ≤ V2(0) ≤ Γ* along the run (V2(0) = 0 by construction)
                "V_initial_max": float(np.max(r["V_initial"][ok])) if ok.any() else None,
                "V_max_over_level_max": float(np.max(r["V_max"][ok] / r["level"][ok])) if ok.any() else None}
        return out


def _quantiles(a) -> dict:
    """count, min, 5 %, median, 90 %, 95 %, max and mean of ``a`` (only the count on an empty set)."""
    a = np.asarray(a, dtype=float)
    if a.size == 0:
        return dict(count=0)
    q = np.quantile(a, [0.0, 0.05, 0.5, 0.9, 0.95, 1.0])
    return dict(count=int(a.size), min=float(q[0]), p5=float(q[1]), median=float(q[2]), p90=float(q[3]),
                p95=float(q[4]), max=float(q[5]), mean=float(np.mean(a)))


def load_results(out_dir: str, spec: SweepSpec) -> SweepResult:
    parts = []
    for k in range(spec.n_chunks):
        with np.load(_chunk_path(out_dir, k)) as z:
            parts.append({f: z[f] for f in ("index",) + FIELDS + ROTOR_FIELDS if f in z.files})
    # a rotor-plant sweep's rows besides FIELDS, when every chunk holds them
    extra = tuple(f for f in ROTOR_FIELDS if all(f in p for p in parts))
    rows = {f: np.concatenate([p[f] for p in parts]) for f in ("index",) + FIELDS + extra}
    return SweepResult(spec=spec, rows=rows)


def run_sweep(scenario, spec: SweepSpec, out_dir: str, progress: Callable[[int, int], None] | None = None,
              scheduler: str | None = None, report: Callable[[str], None] | None = None) -> SweepResult:
    """Run (or resume) the sweep of ``scenario`` into ``out_dir``; returns the SweepResult.

    ``report(message)`` is told, before any chunk runs, that the sweep resumes (and how many
    chunks it found) and which chunks are unreadable and run again; without ``report`` an
    unreadable chunk is a warning.

    ``scheduler``: None runs the chunks here, one after another (Dask is not imported);
    ``"tcp://HOST:PORT"`` or ``"local:N"`` runs them as tasks on a Dask cluster
    (:mod:`thrusttrack.dask_sweep`). The store and the result are the same either way.
    """
    check_rotor_spec(scenario, spec)
    setup = scenario.build()
    if setup.governor is not None and setup.controller.params.observer is not None:
        raise ParameterError("controller.observer", "a sweep plans each case with the nominal certificate, which does "
                             "not cover the observer; the observed guaranteed mode is certified for the scenario's own "
                             "start only (docs/bounded.md §12; benchmarks/observed_montecarlo.py sweeps plants)")
    client = cluster = None
    if scheduler is not None:  # connect first: an unreachable scheduler leaves nothing on disk
        from . import dask_sweep

        client, cluster = dask_sweep.connect(scheduler)
    try:
        return _run_store(scenario, setup, spec, out_dir, progress, client, report)
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()


def _run_store(scenario, setup, spec, out_dir, progress, client, report) -> SweepResult:
    resuming = os.path.exists(os.path.join(out_dir, "manifest.json"))
    _open_store(out_dir, _manifest(scenario, spec))
    done, bad = _done_chunks(out_dir, spec)
    for k, why in bad:
        msg = f"chunk {k} ({_chunk_path(out_dir, k)}) is unreadable ({why}); running it again"
        if report is not None:
            report(msg)
        else:
            warnings.warn(msg, stacklevel=3)
    if resuming and report is not None:
        report(f"resuming the sweep in {out_dir}: {len(done)} of {spec.n_chunks} chunks found, "
               f"{spec.n_chunks - len(done)} to run")
    if progress is not None:
        progress(len(done), spec.n_chunks)
    todo = [k for k in range(spec.n_chunks) if k not in done]

    timing = {"compile": 0.0, "simulate": 0.0, "rows": 0.0, "write": 0.0}

    def write(k, rows):
        tic = time.perf_counter()
        atomic_file(_chunk_path(out_dir, k), lambda tmp: np.savez(tmp, **rows))
        timing["write"] += time.perf_counter() - tic

    if client is None:
        for k in todo:
            tic = time.perf_counter()
            before = timing["compile"] + timing["simulate"]
            rows = run_chunk(setup, spec, k, timing)
            timing["rows"] += time.perf_counter() - tic - (timing["compile"] + timing["simulate"] - before)
            write(k, rows)
            done.add(k)
            if progress is not None:
                progress(len(done), spec.n_chunks)
    elif todo:
        from . import dask_sweep

        tic = time.perf_counter()
        dask_sweep.run_chunks(client, scenario, spec, todo, write, progress, len(done), run_chunk,
                              cache_dir=dask_sweep.default_cache_dir())
        timing["cluster"] = time.perf_counter() - tic   # compile, simulate and rows on the workers
    tic = time.perf_counter()
    result = load_results(out_dir, spec)
    write_report(result, out_dir)
    timing["write"] += time.perf_counter() - tic
    return dataclasses.replace(result, timing=timing)


def write_report(result: SweepResult, out_dir: str) -> None:
    r = result.rows
    atomic_file(os.path.join(out_dir, "results.npz"), lambda tmp: np.savez(tmp, **r, converged=result.converged))
    s = result.summary()

    def wj(tmp):
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump(s, fh, indent=2)
            fh.write("\n")

    atomic_file(os.path.join(out_dir, "summary.json"), wj)

    def wc(tmp):
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write("case,final_error_m,tilt0_deg,pos0_error_m,min_u_N,nonfinite\n")
            for w in s["worst"]:
                fh.write(f"{w['case']},{w['final_error_m']!r},{w['tilt0_deg']!r},{w['pos0_error_m']!r},{w['min_u_N']!r},{w['nonfinite']}\n")

    atomic_file(os.path.join(out_dir, "worst.csv"), wc)
    atomic_file(os.path.join(out_dir, "basin.png"), lambda tmp: _basin_png(result, tmp))


def _basin_png(result: SweepResult, path: str) -> None:
    import matplotlib.pyplot as plt

    fig = basin_figure(result)
    fig.savefig(path, dpi=110, format="png")
    plt.close(fig)


def basin_figure(result: SweepResult):
    """The basin plot (initial tilt against initial position error, converged or not), its
    legend to the right of the axes so that it covers no point."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .plotting import OUTSIDE_LEGEND

    r, ok = result.rows, result.converged
    fig, ax = plt.subplots(figsize=(8.2, 4.6))
    ax.scatter(r["tilt0_deg"][ok], r["pos0_error"][ok], s=6, c="C2", label=f"converged ({ok.mean():.1%})", alpha=0.7)
    ax.scatter(r["tilt0_deg"][~ok], r["pos0_error"][~ok], s=10, c="C3", marker="x", label="not converged", alpha=0.9)
    ax.set_xlabel("initial angle between thrust axis Re and desired force g_d [deg]")
    ax.set_ylabel("initial position error [m]")
    ax.set_xlim(0, 180)
    ax.set_title(f"basin: {result.spec.n} cases, seed {result.spec.seed}, tol {result.spec.tol:g} m")
    ax.legend(**OUTSIDE_LEGEND)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def case_scenario(scenario, spec: SweepSpec, i: int):
    """Case ``i`` of the sweep as a scenario of its own: the base scenario with the case's
    initial state written exactly (``initial.position``, ``velocity``, the attitude matrix
    ``attitude`` and ``angular_velocity``, every float to the bit) and, with
    ``spec.disturbance > 0``, its band-limited force as ``[disturbance.band_limited]``.
    Running it (``.simulate()``, or ``thrusttrack run`` on its ``to_toml()``) is the replay."""
    from .scenarios import loads
    from .scenarios.tomlio import dumps

    if not isinstance(i, (int, np.integer)) or isinstance(i, bool) or not 0 <= i < spec.n:
        raise ParameterError("--replay", f"must be a case index in [0, {spec.n - 1}]", i)
    s0, dist = sample_case(scenario.build(), spec, int(i))
    cfg = copy.deepcopy(scenario.config)
    cfg["initial"] = {"position": [float(x) for x in np.asarray(s0.p)],
                      "velocity": [float(x) for x in np.asarray(s0.v)],
                      "attitude": [[float(x) for x in row] for row in np.asarray(s0.R)],
                      "angular_velocity": [float(x) for x in np.asarray(s0.w)]}
    if dist is not None:
        d = cfg.setdefault("disturbance", {})
        if "band_limited" in d:
            raise ParameterError("--disturbance", "the scenario has a [disturbance.band_limited] of its own; a case "
                                 "of a sweep with --disturbance > 0 would need a second one: sweep with "
                                 "--disturbance 0, or remove the scenario's", spec.disturbance)
        d["band_limited"] = {"bound": float(dist.bound), "band": [float(x) for x in np.asarray(dist.band)],
                             "seed": int(dist.seed), "n_modes": int(dist.n_modes), "rms": float(dist.rms),
                             "torque_bound": float(dist.torque_bound)}
    mn = cfg.get("plant", {}).get("mocap_noise")
    if mn is not None and "rotors" in cfg["plant"]:   # the case's own noise
        mn["seed"] = noise_seed(spec, int(i))
    name = f"{scenario.name}-seed{spec.seed}-case{int(i)}"
    source = f"case {int(i)} of the sweep of {scenario.name} (seed {spec.seed})"
    return loads(dumps(cfg), name=name, source=source)


def replay(scenario, spec: SweepSpec, i: int, **sim_kw):
    """Run case ``i`` of the sweep alone with :func:`thrusttrack.simulate`; returns its SimResult.

    The run is that of :func:`case_scenario` (the same as running the replay's
    ``scenario.toml``); ``sim_kw`` override its simulate() options."""
    from .simulate import simulate

    case = case_scenario(scenario, spec, i)
    setup = case.build()
    if setup.rotors is not None:
        if sim_kw:
            raise ParameterError("sim_kw", "a rotor-plant case is replayed as its scenario runs (no options)", sim_kw)
        return case.simulate()
    sim = dict(setup.sim)
    sim.update(sim_kw)
    return simulate(setup.controller, setup.state0, plant=setup.plant, **sim)
