"""The guaranteed mode sampled with hold (the certificate's sample-and-hold margin) and the
quadrotor with rotor-derived limits (docs/bounded.md §3.4, §9)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import thrusttrack as tt
from thrusttrack.laws.backstepping import law
from thrusttrack.laws.certificate import certify, error_maps
from thrusttrack.laws.extension import Ext
from thrusttrack.laws.governor import Governor
from thrusttrack.laws.hold import hold_maps
from thrusttrack.laws.rotor_box import Rotors, box_inside, box_vertices, largest_box, quadrotor_rotors, rotor_thrusts

LIMITS = tt.Limits(torque_max=0.01, thrust_min=0.01, thrust_max=1.0)
H_CERT = 1e-3          # s: a sample period the margin covers for this (σ, u0) (asserted below)
SIGMA, U0 = 0.21, 0.1585


@pytest.fixture(scope="module")
def held():
    setup = tt.scenarios.load("nanosat-bounded").build()
    ref = Governor(LIMITS).reference(setup.controller, setup.state0, sigma=SIGMA, u0=U0)
    cert = certify(setup.controller, LIMITS, ref, sample_period=H_CERT, thrust_period=H_CERT)
    assert cert.level > 0, cert.reason
    assert cert.hold_margin <= cert.hold_allowed and "sampled every h = 0.001 s" in cert.claim
    return setup, ref, cert


def test_hold_maps_are_the_law_error_dynamics(held):
    """A: ζᵀHAζ = −W (the identity V̇2 = −W, as a matrix); E_v: ∂ζ/∂v of the law itself (AD)."""
    setup, ref, _ = held
    p = setup.controller.params
    maps = error_maps(p)
    hm = hold_maps(p, maps)
    M = maps.H @ hm.A
    W = np.zeros((12, 12))
    W[:6, :6] = 0.5 * np.asarray(p.Q)
    W[6:9, 6:9] = float(p.k1) * np.eye(3)
    W[9:, 9:] = float(p.k2) * np.eye(3)
    np.testing.assert_allclose(0.5 * (M + M.T), -W, atol=1e-12)
    r = ref.reference(7.0)
    s0 = setup.state0
    ext = Ext(jnp.asarray(0.2), jnp.asarray(0.01))

    def zeta(v):
        _, d = law(p, s0._replace(v=v), ext, r)
        return jnp.concatenate([d.z0, d.z1, d.z2])
    np.testing.assert_allclose(np.asarray(jax.jit(jax.jacfwd(zeta))(s0.v + 0.1)), hm.Ev, atol=1e-12)


def test_sampled_loop_from_the_boundary_stays_in_the_level(held):
    """The claim against itself: started with V2(0) just inside Γ* (through u0), the law sampled
    at 1/h with τ and ü held keeps V2 ≤ Γ* at every step, and the commands within the bounds."""
    setup, ref, cert = held
    ctrl = setup.controller.with_params(trajectory=ref)
    base = Ext(jnp.asarray(U0), jnp.asarray(0.0))
    _, d = law(ctrl.params, setup.state0, Ext(base.u + 1e-3, base.u_dot), ref.reference(0.0))
    du = 1e-3 * np.sqrt(0.999 * cert.level / float(d.V))        # V2 is quadratic in δu
    ext0 = Ext(base.u + du, base.u_dot)
    cov = cert.covers(ref, setup.state0, ext0, sample_period=H_CERT, thrust_period=H_CERT)
    assert cov and cov.V2 > 0.99 * cert.level
    res = tt.simulate(ctrl, setup.state0, ext0=ext0, plant=tt.Plant(setup.plant.body), t_final=10.0, dt=H_CERT,
                      control_rate=1.0 / H_CERT, record_every=1)
    V = np.asarray(res.V)
    assert V.max() <= cert.level and V[-1] < V[0]
    assert np.abs(np.asarray(res.torque_cmd)).max() <= 0.01
    assert 0.01 <= np.asarray(res.u).min() and np.asarray(res.u).max() <= 1.0


def test_sample_period_above_the_certified_one_is_not_covered(held):
    """10 Hz with the Basilisk module's thrust hold (0.01 s) is not certified, with the margin in the
    reason; a period above the certificate's is reported by covers()."""
    setup, ref, cert = held
    c10 = certify(setup.controller, LIMITS, ref, sample_period=0.1, thrust_period=0.01)
    assert c10.level == 0 and "sample-and-hold at h = 0.1 s" in c10.reason
    cov = cert.covers(ref, setup.state0, Ext(jnp.asarray(U0), jnp.asarray(0.0)), sample_period=2 * H_CERT)
    assert not cov and any("sample period" in r for r in cov.reasons)
    with pytest.raises(tt.ParameterError, match="thrust_period"):
        certify(setup.controller, LIMITS, ref, sample_period=1e-3, thrust_period=2e-3)


def test_rotor_box_vertices_and_points():
    """The largest box lies in the rotor polytope (vertices, and 2000 random points of the box map to
    rotor thrusts in [0, f_max]); a box 0.1 % larger in torque, or a wider thrust range, sticks out."""
    rot = quadrotor_rotors()
    box = largest_box(rot, 2.4525, 7.3575, shape=(0.003, 0.003, 0.005))
    assert box_inside(box, rot)
    f = rotor_thrusts(rot, box_vertices(box)[:, 0], box_vertices(box)[:, 1:])
    assert np.isclose(f.max(), 2.5, rtol=1e-12) or np.isclose(f.min(), 0.0, atol=1e-12)   # it touches
    rng = np.random.default_rng(3)
    tm = np.asarray(box.torque_max)
    u = rng.uniform(2.4525, 7.3575, 2000)
    tau = rng.uniform(-1, 1, (2000, 3)) * tm
    f = rotor_thrusts(rot, u, tau)
    assert f.min() >= -1e-12 and f.max() <= 2.5 + 1e-12
    assert not box_inside(tt.Limits(torque_max=1.001 * tm, thrust_min=2.4525, thrust_max=7.3575), rot)
    assert not box_inside(tt.Limits(torque_max=tm, thrust_min=2.4, thrust_max=7.3575), rot)
    with pytest.raises(tt.ParameterError, match="thrust_max"):
        largest_box(rot, 1.0, 10.5)


def test_allocation_matches_rotorpy():
    """The core allocation is RotorPy's f_to_TM for the Crazyflie."""
    pytest.importorskip("rotorpy")
    from rotorpy.vehicles.crazyflie_params import quad_params as qp
    from rotorpy.vehicles.multirotor import Multirotor

    rot = Rotors(np.stack([qp["rotor_pos"][k] for k in ("r1", "r2", "r3", "r4")]), qp["rotor_directions"],
                 qp["k_m"] / qp["k_eta"], qp["k_eta"] * qp["rotor_speed_max"] ** 2)
    np.testing.assert_allclose(rot.allocation, Multirotor(qp).f_to_TM, rtol=1e-12, atol=1e-15)


def test_quadrotor_guaranteed_rotor_thrusts_within_limits():
    """quadrotor-guaranteed: its [limits] box is the largest_box (rounded down, inside); every step,
    the rotor thrusts of the unclipped command through the mixer are in [0, 2.5] N; it settles."""
    # σ tried from 1.5 down (the file: from 2.0): the same plan, σ = 1.3, found sooner
    sc = tt.scenarios.load("quadrotor-guaranteed", overrides=["simulation.record_every=1", "governor.sigma_max=1.5"])
    setup = sc.build()
    assert float(setup.controller.trajectory.sigma) == 1.3
    rot = quadrotor_rotors()
    box = largest_box(rot, 2.4525, 7.3575, shape=(0.003, 0.003, 0.005))
    lim = setup.plant.limits
    assert box_inside(lim, rot)
    np.testing.assert_allclose(np.asarray(lim.torque_max), np.asarray(box.torque_max), rtol=1e-5)
    res = sc.simulate()
    f = rotor_thrusts(rot, np.asarray(res.u), np.asarray(res.torque_cmd))
    assert f.min() >= 0.0 and f.max() <= 2.5
    np.testing.assert_array_equal(np.asarray(res.torque), np.asarray(res.torque_cmd))
    t = np.asarray(res.t)
    err = np.linalg.norm(np.asarray(res.p) - np.asarray(res.p_d), axis=1)
    assert err[0] > 3.0 and np.all(err[t >= 12.0] < 0.01)


def test_basilisk_sampled_hold_certified_and_10hz_not():
    """Basilisk: at the certified 1 kHz (thrust held over its 1 ms step) V2 stays ≤ Γ* at every sample
    and the torque within the bound; at 10 Hz the same reference is not certified, and the hold
    shows in V2 (10⁴ × its 1 kHz rise: the error is O(h) in ζ, O(h²) in V2)."""
    pytest.importorskip("Basilisk")
    from thrusttrack.integrations.basilisk import simulate as bsim

    setup = tt.scenarios.load("nanosat-bounded").build()
    ref = Governor(LIMITS).reference(setup.controller, setup.state0, sigma=SIGMA, u0=U0)
    cert = certify(setup.controller, LIMITS, ref, sample_period=H_CERT, thrust_period=H_CERT)
    ctrl = setup.controller.with_params(trajectory=ref)
    ext0 = Ext(jnp.asarray(U0), jnp.asarray(0.0))
    plant = tt.Plant(setup.plant.body, limits=LIMITS)
    res = bsim(ctrl, setup.state0, t_final=2.0, dt=H_CERT, control_rate=1.0 / H_CERT, plant=plant, ext0=ext0)
    assert np.asarray(res.V).max() <= cert.level
    assert np.abs(np.asarray(res.torque_cmd)).max() <= 0.01
    res10 = bsim(ctrl, setup.state0, t_final=2.0, dt=0.01, control_rate=10.0, plant=plant, ext0=ext0)
    assert certify(setup.controller, LIMITS, ref, sample_period=0.1, thrust_period=0.01).level == 0
    assert np.abs(np.asarray(res10.torque_cmd)).max() <= 0.01
    assert np.asarray(res10.V).max() > 1e3 * np.asarray(res.V).max()
