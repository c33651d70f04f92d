"""The guaranteed mode against clipping on nanosat-bounded (docs/bounded.md §5).

    python studies/bounded_tradeoff.py compare        # the designs and tunings, one run each
    python studies/bounded_tradeoff.py plan N; … fly N # an earlier Monte Carlo through simulate_batch
    python studies/bounded_tradeoff.py figure         # docs/img/bounded_torque.png

Every number of docs/bounded.md §5 comes from here; §6 (the Monte Carlo) is two
`thrusttrack sweep` commands, written there.
"""

from __future__ import annotations

import json
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import thrusttrack as tt
from thrusttrack.laws.certificate import certify
from thrusttrack.laws.governor import GovernedReference, Governor
from thrusttrack.trajectories.function import FromFunction

LIMITS = tt.Limits(torque_max=0.01, thrust_min=0.01, thrust_max=1.0)
TOL = 0.01  # m, the settle band


def setup():
    return tt.scenarios.load("nanosat-bounded").build()


def with_trajectory(ctrl, traj):
    return ctrl.with_params(trajectory=traj)


def metrics(res, desired, limits=LIMITS, label=""):
    """Settle time, RMS error against the DESIRED p_d, command peaks and clip time."""
    t = np.asarray(res.t)
    pd = np.asarray(desired.sample(t))[:, 0]
    err = np.linalg.norm(np.asarray(res.p) - pd, axis=1)
    bad = np.nonzero(err >= TOL)[0]
    settle = 0.0 if bad.size == 0 else (np.inf if bad[-1] == t.size - 1 else float(t[bad[-1] + 1]))
    tc = np.abs(np.asarray(res.torque_cmd))
    u = np.asarray(res.u)
    clipped = np.any(tc > np.asarray(limits.torque_max), axis=1) | (u < float(limits.thrust_min)) | (u > float(limits.thrust_max))
    V = np.asarray(res.V)
    return dict(label=label, settle_s=settle, rms_m=float(np.sqrt(np.mean(err ** 2))),
                rms_after20_m=float(np.sqrt(np.mean(err[t >= 20] ** 2))), final_m=float(err[-1]),
                max_torque_cmd_mNm=1e3 * float(tc.max()), u_min=float(u.min()), u_max=float(u.max()),
                clip_fraction=float(clipped.mean()), V_max=float(V.max()),
                V_max_rise=float(max(0.0, np.max(np.diff(V)))))


def blend_reference(desired, xi0, T):
    """Design B: c(t) = (1 − S9(t/T))·(c0 + ċ0 t + c̈0 t²/2 + c⁽³⁾0 t³/6) for t ≤ T, 0 after (C⁴)."""
    xi0 = jnp.asarray(xi0)

    def S9(x):
        return x ** 5 * (126 - 420 * x + 540 * x ** 2 - 315 * x ** 3 + 70 * x ** 4)

    def pos(t):
        x = jnp.clip(t / T, 0.0, 1.0)
        cub = xi0[0] + xi0[1] * t + xi0[2] * t * t / 2 + xi0[3] * t ** 3 / 6
        return desired.position(t) + (1.0 - S9(x)) * cub

    return FromFunction(pos, heading=desired.heading)


def compare():
    S = setup()
    ctrl, s0 = S.controller, S.state0
    desired = ctrl.trajectory
    sim = dict(t_final=120.0, dt=0.01, record_every=10)
    rows = []
    t = time.time()
    res = tt.simulate(ctrl, s0, plant=S.plant, **sim)
    rows.append(metrics(res, desired, label="clipped law (nanosat-bounded)") | dict(certified=False, wall=time.time() - t))
    gov = Governor(LIMITS)
    plan = gov.plan(ctrl, s0)
    print(f"certified sigma* = {plan.sigma:g} 1/s, level {plan.certificate.level:.3g}, "
          f"proved peak torque {plan.certificate.peak_torque}", flush=True)
    for sigma in sorted({plan.sigma, 0.2, 0.25, 0.3, 0.33, 0.36}):
        ref = gov.reference(ctrl, s0, sigma=sigma, u0=float(plan.ext0.u))
        cert = certify(ctrl, LIMITS, ref)
        t = time.time()
        r = tt.simulate(with_trajectory(ctrl, ref), s0, plant=S.plant, ext0=plan.ext0, **sim)
        rows.append(metrics(r, desired, label=f"A: chain, sigma={sigma:g}") | dict(
            certified=bool(cert.level > 0), level=cert.level, proved_peak_mNm=1e3 * float(cert.peak_torque.max()),
            wall=time.time() - t))
        print(rows[-1], flush=True)
    t = time.time()
    r = tt.simulate(plan.controller, s0, plant=S.plant, ext0=plan.ext0, control_rate=10.0, **sim)
    rows.append(metrics(r, desired, label=f"A: chain, sigma*={plan.sigma:g}, sampled 10 Hz (not certified)") | dict(
        certified=False, wall=time.time() - t))
    print(rows[-1], flush=True)
    from thrusttrack.laws.governor import initial_correction
    xi0 = initial_correction(ctrl.params, desired, 0.0, s0, float(plan.ext0.u))
    for T in (20.0, 40.0, 60.0):
        ref = blend_reference(desired, xi0, T)
        cert = certify(ctrl, LIMITS, ref, horizon=T + 60.0)
        t = time.time()
        r = tt.simulate(with_trajectory(ctrl, ref), s0, plant=S.plant, ext0=plan.ext0, **sim)
        rows.append(metrics(r, desired, label=f"B: blend, T={T:g}") | dict(
            certified=bool(cert.level > 0), level=cert.level, proved_peak_mNm=1e3 * float(cert.peak_torque.max()),
            wall=time.time() - t))
        print(rows[-1], flush=True)
    print(json.dumps(rows, indent=1))


def cases(n, seed=2026):
    """n initial states: attitude uniform on SO(3), offset uniform in the 3 m ball around
    p_d(0), body rate uniform in the 0.05 rad/s ball, at rest (explicit seed)."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    S = setup()
    pd0 = np.asarray(S.controller.trajectory.position(0.0))
    R = Rotation.random(n, random_state=rng).as_matrix()

    def ball(r):
        d = rng.normal(size=(n, 3))
        return r * d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(size=(n, 1)) ** (1 / 3)

    p = pd0 + ball(3.0)
    w = ball(0.05)
    return [tt.State(p[i], np.zeros(3), R[i], w[i]) for i in range(n)]


def plan_cases(n=1000, out="studies/out/bounded_plans.npz"):
    """Stage 1 of the Monte Carlo: the governor's plan (σ, u0, q, certified level) per case."""
    import os

    n = int(n)
    S = setup()
    gov = Governor(LIMITS)
    rows = dict(sigma=np.full(n, np.nan), u0=np.full(n, np.nan), q=np.full((n, 4, 3), np.nan),
                level=np.zeros(n), peak=np.full(n, np.nan))
    t = time.time()
    for i, s0 in enumerate(cases(n)):
        try:
            plan = gov.plan(S.controller, s0)
        except tt.ParameterError:
            continue
        rows["sigma"][i] = plan.sigma
        rows["u0"][i] = float(plan.ext0.u)
        rows["q"][i] = np.asarray(plan.reference.q)
        rows["level"][i] = plan.certificate.level
        rows["peak"][i] = float(plan.certificate.peak_torque.max())
        if i % 50 == 0:
            print(i, f"{time.time() - t:.0f} s", plan.sigma, flush=True)
    os.makedirs(os.path.dirname(out), exist_ok=True)
    np.savez(out, **rows)
    ok = np.isfinite(rows["sigma"])
    print(f"planned {ok.sum()} of {n} in {time.time() - t:.0f} s; sigma quantiles",
          np.quantile(rows["sigma"][ok], [0, 0.05, 0.5, 0.95, 1]))


def fly(n=1000, plans="studies/out/bounded_plans.npz", t_final=400.0, dt=0.02, chunk=250,
        out="studies/out/bounded_mc.json", modes="guaranteed,clipped"):
    """Stage 2 of the Monte Carlo, through simulate_batch: the guaranteed mode (each case its
    own applied reference; plant WITHOUT limits, so the recorded torque is the unclipped
    command, checked at every step) and the clipped law (plant with the limits)."""
    n, t_final, dt, chunk = int(n), float(t_final), float(dt), int(chunk)
    S = setup()
    ctrl = S.controller
    desired = ctrl.trajectory
    P = np.load(plans)
    states = cases(n)
    free = tt.Plant(body=S.plant.body)
    ok = np.isfinite(P["sigma"][:n])
    res = dict(n=n, t_final=t_final, dt=dt, planned=int(ok.sum()))
    g_rows, c_rows = [], []
    t = time.time()
    idx = np.nonzero(ok)[0]
    modes = modes.split(",")
    for a in range(0, idx.size if "guaranteed" in modes else 0, chunk):
        ii = idx[a:a + chunk]
        trajs = [GovernedReference(desired, float(P["sigma"][i]), P["q"][i], 0.0) for i in ii]
        b = tt.simulate_batch(ctrl, [states[i] for i in ii], trajectories=trajs, plants=free,
                              ext0=(P["u0"][ii], np.zeros(ii.size)), t_final=t_final, dt=dt, summary_only=True)
        sm = b.summary_arrays
        g_rows.append(dict(settle=np.asarray(sm["settle_time_s"]), final=np.asarray(sm["final_position_error_m"]),
                           rms=np.asarray(sm["rms_position_error_m"]), tau=np.max(np.asarray(sm["peak_torque_Nm"]), axis=1),
                           umin=np.asarray(sm["min_thrust_N"]), umax=np.asarray(sm["peak_thrust_N"]),
                           Vrise=np.asarray(sm["V_max_rise"]), V0=np.asarray(sm["V_initial"]),
                           Vf=np.asarray(sm["V_final"])))
        print("guaranteed", a + ii.size, f"{time.time() - t:.0f} s", flush=True)
    for a in range(0, n if "clipped" in modes else 0, chunk):
        ii = np.arange(a, min(n, a + chunk))
        b = tt.simulate_batch(ctrl, [states[i] for i in ii], plants=S.plant, t_final=t_final, dt=dt, record_every=10)
        r = b.records
        tc = np.abs(np.asarray(r["torque_cmd"]))
        u = np.asarray(r["u"])
        clip = np.any(tc > 0.01, axis=-1) | (u < 0.01) | (u > 1.0)
        sm = b.summary_arrays
        c_rows.append(dict(settle=np.asarray(sm["settle_time_s"]), final=np.asarray(sm["final_position_error_m"]),
                           rms=np.asarray(sm["rms_position_error_m"]), clip=clip.mean(axis=1) * t_final,
                           tau_cmd=tc.max(axis=(1, 2)), Vrise=np.asarray(sm["V_max_rise"])))
        print("clipped", a + ii.size, f"{time.time() - t:.0f} s", flush=True)
    cat = lambda rows, k: np.concatenate([r[k] for r in rows])  # noqa: E731
    for name, rows in (("guaranteed", g_rows), ("clipped", c_rows)):
        if not rows:
            continue
        np.savez(out.replace(".json", f"_{name}.npz"), **{k: cat(rows, k) for k in rows[0]})
        st = cat(rows, "settle")
        fin = cat(rows, "final")
        conv = np.isfinite(st) & (fin < TOL)
        d = dict(converged=int(conv.sum()), cases=int(st.size),
                 settle_quantiles_s=dict(zip(("min", "p5", "p50", "p95", "max"),
                                             np.quantile(st[conv], [0, 0.05, 0.5, 0.95, 1]).round(2).tolist())),
                 rms_median_m=float(np.median(cat(rows, "rms"))))
        if name == "guaranteed":
            tau = cat(rows, "tau")
            d |= dict(max_torque_cmd_mNm=1e3 * float(tau.max()), torque_violations=int((tau > 0.01).sum()),
                      thrust_violations=int(((cat(rows, "umin") < 0.01) | (cat(rows, "umax") > 1.0)).sum()),
                      V_rises=int((cat(rows, "Vrise") > 0).sum()), V_max_rise=float(cat(rows, "Vrise").max()),
                      V_initial_max=float(cat(rows, "V0").max()), V_final_max=float(cat(rows, "Vf").max()),
                      sigma_quantiles=np.quantile(P["sigma"][:n][ok], [0, 0.05, 0.5, 0.95, 1]).round(3).tolist())
        else:
            clip = cat(rows, "clip")
            d |= dict(clip_time_s_quantiles=np.quantile(clip, [0, 0.5, 0.95, 1]).round(2).tolist(),
                      max_torque_cmd_mNm=1e3 * float(cat(rows, "tau_cmd").max()),
                      V_rises=int((cat(rows, "Vrise") > 0).sum()))
        res[name] = d
    res["wall_s"] = time.time() - t
    with open(out, "w") as fh:
        json.dump(res, fh, indent=1)
    print(json.dumps(res, indent=1))


def figure(out="docs/img/bounded_torque.png"):
    """The unclipped torque command against its bound: clipped law vs guaranteed mode."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    S = setup()
    ctrl, s0 = S.controller, S.state0
    desired = ctrl.trajectory
    sim = dict(t_final=120.0, dt=0.01, record_every=10)
    clip = tt.simulate(ctrl, s0, plant=S.plant, **sim)
    plan = Governor(LIMITS).plan(ctrl, s0)
    gov = tt.simulate(plan.controller, s0, plant=S.plant, ext0=plan.ext0, **sim)
    cert = plan.certificate
    fig, ax = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    t = np.asarray(clip.t)
    for i, c in enumerate("xyz"):
        ax[0].plot(t, 1e3 * np.asarray(clip.torque_cmd)[:, i], lw=0.8, label=f"τ_cmd,{c}")
    ax[0].axhline(10, color="k", ls="--", lw=0.8)
    ax[0].axhline(-10, color="k", ls="--", lw=0.8, label="±τ_max")
    ax[0].set_yscale("symlog", linthresh=10)
    ax[0].set_ylabel("mN·m")
    ax[0].set_title("clipped law (nanosat-bounded): the law's own torque command, symlog")
    ax[0].legend(ncol=4, fontsize=8)
    tg = np.asarray(gov.t)
    for i, c in enumerate("xyz"):
        ax[1].plot(tg, 1e3 * np.asarray(gov.torque_cmd)[:, i], lw=1.0, label=f"τ_cmd,{c}")
    tb = cert.samples.ts
    ax[1].plot(tb, 1e3 * cert.bound.torque[:, 1], color="C1", ls=":", lw=1.0, label="proved bound on |τ_y| at Γ* (on |τ_z|: about half)")
    ax[1].plot(tb, 1e3 * cert.bound.torque[:, 0], color="C0", ls=":", lw=1.0, label="proved bound x")
    ax[1].axhline(10, color="k", ls="--", lw=0.8)
    ax[1].axhline(-10, color="k", ls="--", lw=0.8, label="±τ_max")
    ax[1].set_ylim(-11, 11)
    ax[1].set_ylabel("mN·m")
    ax[1].set_title(f"guaranteed mode (σ = {plan.sigma:g} 1/s, u0 = {float(plan.ext0.u):.3g} N): unclipped command, never clipped")
    ax[1].legend(ncol=3, fontsize=8)
    for r, lab in ((clip, "clipped"), (gov, "guaranteed")):
        tt_ = np.asarray(r.t)
        err = np.linalg.norm(np.asarray(r.p) - np.asarray(desired.sample(tt_))[:, 0], axis=1)
        ax[2].semilogy(tt_, err, label=lab)
    ax[2].axhline(TOL, color="k", ls="--", lw=0.8, label="1 cm")
    ax[2].set_ylabel("‖p − p_d‖ (m)")
    ax[2].set_xlabel("t (s)")
    ax[2].legend(fontsize=8)
    ax[2].set_ylim(1e-6, 10)
    ax[2].set_xlim(0, sim["t_final"])
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    print("wrote", out)


if __name__ == "__main__":
    {"compare": compare, "plan": plan_cases, "fly": fly, "figure": figure}[sys.argv[1]](*sys.argv[2:])
