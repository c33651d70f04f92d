"""Numbers of docs/bounded.md §12: the certificate of the law WITH its observer (laws/integral.py)
on the guaranteed scenarios' starts, the largest certified uncertainty per kind for observer
bandwidths chosen by the certificate, and the flights that show why more is impossible.

    python studies/bounded_observed.py table      # the largest certified, per σ and bandwidths
    python studies/bounded_observed.py hover      # the quadrotor hover's peak V2 against the ceiling
    python studies/bounded_observed.py helix      # the same for the nanosatellite's targets
"""

import sys

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import thrusttrack as tt  # noqa: E402
from thrusttrack.laws.integral import best_gains, certify_observed  # noqa: E402
from thrusttrack.laws.uncertainty import Uncertainty  # noqa: E402

NANO = dict(scenario="nanosat-bounded", limits=tt.Limits(torque_max=0.01, thrust_min=0.01, thrust_max=1.0), u0=None,
            points=1024, sigmas=(0.1, 0.05),
            kinds={"force": Uncertainty(force=1e-3), "torque": Uncertainty(torque=1e-3),
                   "mass": Uncertainty(mass=(0.9, 1.1)), "inertia": Uncertainty(inertia=(0.8, 1.2)),
                   "target": Uncertainty(force=1e-3, torque=1e-3, mass=(0.9, 1.1), inertia=(0.8, 1.2))})
QUAD = dict(scenario="quadrotor-guaranteed", limits=None, u0=4.905, points=8192, sigmas=(1.3, 0.5),
            kinds={"force": Uncertainty(force=0.02 * 0.5 * 9.81), "mass": Uncertainty(mass=(0.9, 1.1)),
                   "target": Uncertainty(force=0.02 * 0.5 * 9.81, mass=(0.9, 1.1))})
GAINS = (0.3, 1.0, 3.0, 10.0)
TORQUE_GAINS = (None, 0.3, 1.0, 3.0)


def table(case, iterations=10):
    from thrusttrack.laws.governor import Governor
    s = tt.scenarios.load(case["scenario"]).build()
    lim = case["limits"] or s.governor.limits
    for sigma in case["sigmas"]:
        ref = Governor(lim).reference(s.controller, s.state0, sigma=sigma, u0=case["u0"])
        for kind, u in case["kinds"].items():
            gains, tg = GAINS, (None,)          # the force bandwidth for a force or a mass error
            if kind in ("torque", "inertia"):
                gains, tg = (1.0,), TORQUE_GAINS   # the torque bandwidth for a torque or an inertia error
            elif kind == "target" and case is NANO:
                gains, tg = (1.0,), (None, 1.0)
            rows = best_gains(s.controller, lim, ref, u, gains, tg, points=case["points"], s_max=1e3,
                              iterations=iterations)
            sc, L, Lw = rows[0]
            print(f"{case['scenario']} σ = {sigma} {kind}: largest ×{sc:.3g} of {u} at L = {L}, L_ω = {Lw} "
                  f"(all: {[(f'{r[0]:.3g}', r[1], r[2]) for r in rows]})", flush=True)


def hover():
    """The quadrotor on its hover (V2(t0) = 0), a constant force of 2 % of its weight, the observer
    from d̂ = 0: the peak V2 of the flight for each bandwidth, against 4.4e-5, the largest level the
    command bound allows on the hover (docs/bounded.md §3.5). A flight above it leaves every level set
    the bound allows: no V2-level certificate can cover it."""
    from thrusttrack.trajectories.analytic import Hover
    s = tt.scenarios.load("quadrotor").build()
    body = s.plant.body
    s0 = s.state0._replace(p=np.array([0.0, 0.0, 1.0]), R=np.eye(3), v=np.zeros(3), w=np.zeros(3))
    for what, plant in (("2 % weight force", tt.Plant(body, forces=s.plant.forces, disturbance=tt.disturbances.Constant(
            force=(0.02 * 0.5 * 9.81, 0.0, 0.0)))),
                        ("mass ×1.1", tt.Plant(tt.RigidBody(0.55, np.diag(np.asarray(body.inertia)), body.thrust_axis),
                                               forces=s.plant.forces))):
        for L in (0.3, 1.0, 3.0, 10.0, 30.0, 100.0):
            ctrl = s.controller.with_params(trajectory=Hover((0.0, 0.0, 1.0)), observer=tt.Observer(gain=L))
            res = tt.simulate(ctrl, s0, ext0=(0.5 * 9.81, 0.0), plant=plant, t_final=20.0, dt=0.001)
            V = np.asarray(res.V)
            err = np.linalg.norm(np.asarray(res.position_error).reshape(len(V), -1), axis=-1)
            print(f"hover, {what}, L = {L}: peak V2 = {V.max():.3g} ({V.max() / 4.4e-5:.3g}× the ceiling 4.4e-5), "
                  f"error at 20 s = {err[-1]:.2g} m", flush=True)


def helix():
    """The nanosatellite (nanosat-bounded's start, σ = 0.1) with the observer from d̂ = 0 under each of
    the issue's targets alone: the peak V2 of a 200 s flight against 1.4e-4, the largest level the
    command bound allows on the desired helix itself (a ceiling for every plan, §3.5)."""
    from thrusttrack.laws.governor import Governor
    lim = NANO["limits"]
    s = tt.scenarios.load("nanosat-bounded").build()
    ref = Governor(lim).reference(s.controller, s.state0, sigma=0.1)
    u0 = Governor(lim).initial_thrust(s.controller.params, ref.desired, 0.0, s.state0)
    body = s.plant.body
    J = np.diag(np.asarray(body.inertia))
    cases = {"force 1 mN": (1.0, J, (0.0, 1e-3, 0.0), (0.0, 0.0, 0.0)),
             "torque 1 mN·m": (1.0, J, (0.0, 0.0, 0.0), (0.0, 1e-3, 0.0)),
             "mass ×0.9": (0.9, J, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
             "inertia ×0.8": (1.0, 0.8 * J, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))}
    for what, (r, Jp, f, tq) in cases.items():
        plant = tt.Plant(tt.RigidBody(r * float(body.mass), Jp, body.thrust_axis),
                         disturbance=tt.disturbances.Constant(force=f, torque=tq))
        for L in (0.3, 1.0, 3.0, 10.0):
            ctrl = s.controller.with_params(trajectory=ref, observer=tt.Observer(gain=L, torque_gain=L))
            res = tt.simulate(ctrl, s.state0, ext0=(u0, 0.0), plant=plant, t_final=200.0, dt=0.02)
            V = np.asarray(res.V)
            err = np.linalg.norm(np.asarray(res.position_error).reshape(len(V), -1), axis=-1)
            tau = np.abs(np.asarray(res.torque_cmd)).max()
            print(f"helix, {what}, L = L_ω = {L}: peak V2 = {V.max():.3g} ({V.max() / 1.4e-4:.3g}× the ceiling "
                  f"1.4e-4), peak |τ| = {tau * 1e3:.3g} mN·m, error at 200 s = {err[-1]:.2g} m", flush=True)


if __name__ == "__main__":
    what = sys.argv[1] if len(sys.argv) > 1 else "table"
    if what == "hover":
        hover()
    elif what == "helix":
        helix()
    elif what == "quad":
        table(QUAD, iterations=8)
    else:
        table(NANO)
