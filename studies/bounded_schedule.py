"""Numbers of docs/bounded.md §4.1: where the guaranteed mode's settling time goes, and the
sequence of certified plans (laws/schedule.py).

    python studies/bounded_schedule.py breakdown N    # the first N cases of §6's sweep (seed 2026)
    python studies/bounded_schedule.py quadrotor      # quadrotor-guaranteed with the re-plans
    python studies/bounded_schedule.py switch         # V2 after a switch against RK4's step (the integrator's error)

breakdown: per case, the single plan's σ and its settle time computed from the applied reference
alone (V2 ≡ 0 in the nominal model, so the error is exactly |c(t)|), the time at which the next
faster σ first fails the screen (the binding instant), the σ the plan would get if the bound
charged ω̇⊥ to the smaller perpendicular inertia (a measurement of the heading's cost only: that
bound is NOT proved) and the sequence of plans' settle time.
"""

import sys

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import thrusttrack as tt  # noqa: E402
from thrusttrack.laws.governor import correction_derivatives, screen_flat, screen_grid  # noqa: E402
from thrusttrack.laws.schedule import ScheduledGovernor  # noqa: E402
from thrusttrack.sweep import SweepSpec, sample_case  # noqa: E402

REPLAN = (5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 40.0, 50.0, 60.0, 80.0)


def _settle(ref, t_end=800.0, dt=0.02):
    """Last time + dt with |p_a − p_d| ≥ 1 cm (the flight's error when V2 ≡ 0)."""
    ts = np.arange(0.0, t_end, dt)
    c = np.asarray(jax.vmap(ref.correction)(jnp.asarray(ts)))
    bad = np.nonzero(np.linalg.norm(c, axis=1) >= 0.01)[0]
    return float(ts[bad[-1] + 1]) if bad.size else 0.0


def breakdown(n):
    setup = tt.scenarios.load("nanosat-guaranteed", ["governor.sigma_min=0.02"]).build()
    gov, ctrl = setup.governor, setup.controller
    spec = SweepSpec(n=n, seed=2026, position_error=3.0, body_rate=0.05)
    states = [sample_case(setup, spec, i)[0] for i in range(n)]
    plans = gov.plan_batch(ctrl, states)
    sig = np.asarray(gov.sigmas)
    rows = []
    for s0, pl in zip(states, plans):
        faster = sig[sig > pl.sigma + 1e-9]
        t_bind = np.nan
        if faster.size:   # the binding instant: where σ + step first fails the V2 = 0 screen
            from thrusttrack.laws.certificate import bound_constants, command_bound, error_maps
            nxt = gov.reference(ctrl, s0, sigma=float(faster[-1]), u0=float(pl.ext0.u))
            ts = screen_grid(sig, 0.0, gov.screen_points)
            d = np.asarray(nxt.sample(ts))
            k = bound_constants(ctrl.params, error_maps(ctrl.params))
            b = command_bound(k, np.linalg.norm(4.0 * d[:, 2], axis=-1), np.linalg.norm(d[:, 3], axis=-1),
                              np.linalg.norm(d[:, 4], axis=-1), abs(float(np.asarray(ctrl.params.e) @ np.asarray(s0.w))), 0.0)
            bad = np.nonzero(~b.ok(gov.limits))[0]
            t_bind = float(ts[bad[0]]) if bad.size else np.nan
        rows.append((pl.sigma, _settle(pl.reference), t_bind))
    r = np.array(rows)
    print(f"single plan: σ median {np.median(r[:, 0]):.3g}, settle median {np.median(r[:, 1]):.4g} s "
          f"(90 % {np.percentile(r[:, 1], 90):.4g}); binding instant median {np.nanmedian(r[:, 2]):.3g} s, "
          f"90 % {np.nanpercentile(r[:, 2], 90):.3g} s, {np.mean(r[:, 2] < 10):.0%} before 10 s")
    # the heading's cost (measurement only, not proved): ω̇⊥ charged to the smaller inertia
    try:
        hctrl = ctrl.with_params(body=tt.RigidBody(mass=4.0, inertia=[0.03, 0.015, 0.015],
                                                   thrust_axis=[1.0, 0.0, 0.0]))
        hp = gov.plan_batch(hctrl, states)
        hs = np.array([_settle(p.reference) if p is not None else np.nan for p in hp])
        print(f"bound with ω̇⊥ charged to 0.015 kg·m² (NOT proved): σ median "
              f"{np.median([p.sigma for p in hp if p is not None]):.3g}, settle median {np.nanmedian(hs):.4g} s")
    except Exception as exc:   # noqa: BLE001 - a measurement; report why it could not run
        print(f"heading measurement not run: {exc}")
    sp = ScheduledGovernor(gov, REPLAN).plan_batch(ctrl, states)
    ss = np.array([_settle(p.reference) for p in sp])
    fs = np.array([p.certificate.sigmas[-1] for p in sp])
    print(f"sequence of plans (re-planned at {REPLAN} s): settle median {np.median(ss):.4g} s "
          f"(90 % {np.percentile(ss, 90):.4g}), last σ median {np.median(fs):.3g}")


def quadrotor():
    every = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 8.0)
    for replan, top in (((), 2.0), (every, 2.0), (every, 5.0)):
        sets = ["simulation.t_final=30", f"governor.sigma_max={top}"]
        sets += [f"governor.replan=[{', '.join(map(str, replan))}]"] if replan else []
        setup = tt.scenarios.load("quadrotor-guaranteed", sets).build()
        res = tt.simulate(setup.controller, setup.state0, plant=setup.plant, **setup.sim)
        cert = setup.controller.trajectory
        sig = getattr(cert, "sigmas", None)
        print(f"replan {replan or 'none'}, sigma_max {top}: σ {np.asarray(sig).round(3).tolist() if sig is not None else float(cert.sigma)}, "
              f"settle {res.settle_time(0.01):.4g} s, max |τ_cmd| {np.abs(res.torque_cmd).max(axis=0)}, "
              f"u [{res.u.min():.4g}, {res.u.max():.4g}] N")


def switch():
    setup = tt.scenarios.load("nanosat-guaranteed", ["governor.replan=[5, 10, 15, 20, 30]"]).build()
    print("σ per segment", np.asarray(setup.controller.trajectory.sigmas).tolist())
    for dt in (0.02, 0.01, 0.005, 0.0025):
        res = tt.simulate(setup.controller, setup.state0, plant=setup.plant, t_final=40.0, dt=dt, ext0=setup.sim["ext0"])
        i = int(np.searchsorted(res.t, 15.0 - 1e-9))
        print(f"dt = {dt:g} s: V2 just before the 15 s switch {res.V[i - 1]:.3g}, just after {res.V[i + 1]:.3g}, "
              f"max over 40 s {res.V.max():.3g}")


if __name__ == "__main__":
    what = sys.argv[1] if len(sys.argv) > 1 else "breakdown"
    if what == "breakdown":
        breakdown(int(sys.argv[2]) if len(sys.argv) > 2 else 50)
    elif what == "quadrotor":
        quadrotor()
    elif what == "switch":
        switch()
    else:
        raise SystemExit(f"unknown study {what!r}: breakdown N | quadrotor | switch")
