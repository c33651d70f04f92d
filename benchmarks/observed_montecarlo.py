"""The Monte Carlo of docs/bounded.md §12 (issue 23, "Evidence"): the guaranteed nanosat WITH its
observer in the loop, flown on perturbed plants drawn inside the declared set of its observed
certificate (laws/integral.py), and the same just outside it.

One applied reference (nanosat-bounded's start, the governor at σ = 0.1 1/s) and one certificate
(observer L = L_ω = 1 1/s, the declared set DIRECTION scaled by --scale); per case, seeded:

* the plant's mass m' = r·m, r uniform in the set's range; its inertia diag(J)·f, each f_i uniform
  in the set's range (a diagonal J' with lo·J ≼ J' ≼ hi·J);
* the force δ(t) = A_0 + Σ_{k=1..4} A_k sin(2π f_k t + φ_k) (a constant plus a band-limited
  multisine, f_k uniform in [0.005, 0.05] Hz, random directions and phases), scaled so that
  ‖δ‖ ≤ Σ‖A_k‖ ≤ force and ‖δ̇‖ ≤ Σ 2π f_k ‖A_k‖ ≤ rate; the torque likewise.

Counted per case: steps at which the unclipped command leaves the box (|τ_i| > 10 mN·m, u outside
[0.01, 1] N); the largest √(2V2(t))/Y(t) over the steps (≤ 1: under the certified curve) and V2/Γ;
converged: ‖p − p_d‖ < 1 cm over the last 20 s; the same plant without the observer.
"Outside": the set times each --outside factor (every deviation, the rates too), the same draws
scaled, checked against the same certificate's curve and level (which do not cover them).

    PYTHONPATH=src python benchmarks/observed_montecarlo.py --n 1000 --n-outside 250 --json out.json
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

import thrusttrack as tt  # noqa: E402
from thrusttrack.laws.governor import Governor  # noqa: E402
from thrusttrack.laws.integral import certify_observed  # noqa: E402
from thrusttrack.laws.uncertainty import Uncertainty  # noqa: E402

LIMITS = tt.Limits(torque_max=0.01, thrust_min=0.01, thrust_max=1.0)
SIGMA, POINTS, T_FINAL, DT = 0.1, 1024, 200.0, 0.02
DIRECTION = Uncertainty(force=1e-3, torque=1e-4, mass=(0.999, 1.001), inertia=(0.999, 1.001))
RATE, TORQUE_RATE = 1e-4, 1e-5        # N/s, N·m/s (scaled with the set)


def draw(rng, unc, rate, torque_rate, body):
    """One plant of the set (module doc)."""
    m = float(body.mass) * rng.uniform(*unc.mass)
    J = np.diag(np.asarray(body.inertia)) * rng.uniform(unc.inertia[0], unc.inertia[1], size=3)

    def signal(bound, rate_bound):
        f = np.concatenate([[0.0], rng.uniform(0.005, 0.05, size=4)])
        d = rng.normal(size=(5, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        a = rng.uniform(0.2, 1.0, size=5)
        ph = np.concatenate([[np.pi / 2], rng.uniform(0, 2 * np.pi, size=4)])
        s = rng.uniform(0.5, 1.0)     # the fraction of the bound used
        amp = a * s * bound / a.sum()
        r = float(np.sum(2 * np.pi * f * amp))
        if r > rate_bound:
            amp[1:] *= max(rate_bound, 0.0) / r
        return f, d * amp[:, None], ph

    f, A, ph = signal(unc.force, rate)
    fw, Aw, phw = signal(unc.torque, torque_rate)
    # one Sinusoids with the torque modes as extra rows (zero force there) and vice versa
    dist = tt.disturbances.Sinusoids(amplitudes=np.vstack([A, np.zeros_like(Aw)]), frequencies=np.concatenate([f, fw]),
                                     phases=np.concatenate([ph, phw]),
                                     torque_amplitudes=np.vstack([np.zeros_like(A), Aw]))
    return tt.Plant(tt.RigidBody(m, J, body.thrust_axis), disturbance=dist)


def fly(ctrl, setup, u0, plant, cert):
    res = tt.simulate(ctrl, setup.state0, ext0=(u0, 0.0), plant=plant, t_final=T_FINAL, dt=DT)
    t, V = np.asarray(res.t), np.asarray(res.V)
    tau, u = np.abs(np.asarray(res.torque_cmd)), np.asarray(res.u)
    out = int(np.sum(np.any(tau > 0.01, axis=-1) | (u < 0.01) | (u > 1.0)))
    err = np.linalg.norm(np.asarray(res.position_error).reshape(len(t), -1), axis=-1)
    ratio = float(np.max(np.sqrt(2 * V) / cert.curve(t)))
    return out, ratio, float(V.max() / cert.level), bool(err[t >= T_FINAL - 20].max() < 0.01), float(err[-1]), res.backend


def sweep(n, seed, scale, setup, ref, ctrl, plain, u0, cert):
    rng = np.random.default_rng(seed)
    unc = DIRECTION.scaled(scale)
    rows = []
    for i in range(n):
        plant = draw(rng, unc, RATE * scale, TORQUE_RATE * scale, setup.plant.body)
        o = fly(ctrl, setup, u0, plant, cert)
        p = fly(plain, setup, u0, plant, cert) if plain is not None else None
        rows.append((o, p))
    return rows


def summary(rows, label):
    out = np.array([r[0][0] for r in rows])
    ratio = np.array([r[0][1] for r in rows])
    vg = np.array([r[0][2] for r in rows])
    conv = np.array([r[0][3] for r in rows])
    err = np.array([r[0][4] for r in rows])
    s = dict(label=label, cases=len(rows), steps_out_of_bounds=int(out.sum()), cases_out_of_bounds=int((out > 0).sum()),
             max_sqrt2V_over_Y=float(ratio.max()), cases_above_curve=int((ratio > 1).sum()),
             max_V2_over_level=float(vg.max()), cases_left_set=int((vg > 1).sum()), converged_pct=100 * float(conv.mean()),
             final_error_median_m=float(np.median(err)), backend=rows[0][0][5])
    if rows[0][1] is not None:
        e0 = np.array([r[1][4] for r in rows])
        s.update(off_converged_pct=100 * float(np.mean([r[1][3] for r in rows])), off_final_error_median_m=float(np.median(e0)),
                 off_steps_out_of_bounds=int(sum(r[1][0] for r in rows)))
    return s


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=23)
    ap.add_argument("--scale", type=float, default=0.27, help="the declared set: DIRECTION times this")
    ap.add_argument("--outside", default="1.5,10,50,100", help="the outside sweeps: the set times each of these")
    ap.add_argument("--n-outside", type=int, default=None, help="cases per outside sweep (default --n)")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    setup = tt.scenarios.load("nanosat-bounded").build()
    ref = Governor(LIMITS).reference(setup.controller, setup.state0, sigma=SIGMA)
    ctrl = setup.controller.with_params(observer=tt.Observer(gain=1.0, torque_gain=1.0), trajectory=ref)
    plain = setup.controller.with_params(trajectory=ref)
    u0 = Governor(LIMITS).initial_thrust(setup.controller.params, ref.desired, 0.0, setup.state0)
    unc = DIRECTION.scaled(a.scale)
    t = time.time()
    cert = certify_observed(ctrl, LIMITS, ref, unc, rate=RATE * a.scale, torque_rate=TORQUE_RATE * a.scale, points=POINTS)
    print(f"certificate ({time.time() - t:.1f} s): {cert.claim}")
    if cert.level <= 0:
        raise SystemExit(2)
    factors = [float(x) for x in a.outside.split(",")]
    for f in factors:
        c2 = certify_observed(ctrl, LIMITS, ref, unc.scaled(f), rate=RATE * a.scale * f,
                              torque_rate=TORQUE_RATE * a.scale * f, points=POINTS)
        print(f"outside set ×{f:g}: {'certified' if c2.level > 0 else 'not certified: ' + c2.reason}")
    res = []
    runs = [("inside", a.scale, plain, a.n)] + [(f"outside ×{f:g}", a.scale * f, None, a.n_outside or a.n) for f in factors]
    for label, scale, off, n in runs:
        t = time.time()
        s = summary(sweep(n, a.seed, scale, setup, ref, ctrl, off, u0, cert), label)
        s["wall_s"] = round(time.time() - t, 1)
        print(json.dumps(s), flush=True)
        res.append(s)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(dict(certificate=cert.claim, level=cert.level, peak=cert.peak, sweeps=res), fh, indent=1)


if __name__ == "__main__":
    main()
