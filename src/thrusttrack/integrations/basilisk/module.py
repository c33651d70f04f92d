"""The flight-software module: :class:`TrackingModule`, a Basilisk ``sysModel.SysModel``
written in Python that reads ``scStateInMsg``, evaluates the jitted thrusttrack law once
per control period and writes ``cmdForceOutMsg`` and ``cmdTorqueOutMsg``, holding the
controller's own states (u, u̇, the observer) between calls."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from Basilisk.architecture import messaging, sysModel

from ..._validate import finite_scalar
from ...backend import Backend, coerce_backend
from ...jaxc.call import fast_function, select_c
from ...body import State
from ...errors import ParameterError
from ...laws.extension import ERG_HELD, Ext, ThrustHold, advance_held, coerce_ext, project, thrust_range
from ...plant import Limits, apply_limits
from .frames import NS, R_to_mrp, mrp_to_R, mrp_to_R_traced

__all__ = ["TrackingModule", "sample", "sample_jit", "sample_packed", "sample_packed_jit", "BACKENDS"]

BACKENDS = tuple(b.value for b in Backend)   # the values tt.Backend accepts as strings


def sample(law_fn, params, traj, limits, t, sigma, r, v, w, ext):
    """The law at (t, state, ext): the record of this sample (the command in it) and the
    observer-state rate."""
    R = mrp_to_R_traced(sigma)
    state = State(r, v, R, w)
    ref = traj.reference(t)
    cmd, diag = law_fn(params, state, ext, ref)
    _, tau = apply_limits(limits, ext.u, cmd.torque)
    p_d, v_d = traj.tracked(t, ref)   # the desired path (a governed reference's, not the applied one)
    rec = dict(R=R, torque=tau, torque_cmd=cmd.torque, thrust_ddot=cmd.thrust_ddot, V=diag.V, W=diag.W,
               heading_error=diag.heading_error, V_heading=diag.V_heading, p_d=p_d, v_d=v_d)
    return rec, cmd.ext_rate.obs


sample_jit = jax.jit(sample, static_argnames=("law_fn",))


def sample_packed(law_fn, defs, leaves, x):
    """:func:`sample` on packed host inputs, one packed output (the per-step call of
    :class:`TrackingModule`: no Python pytree code and one transfer each way).

    ``defs`` (static): the treedefs of (params, trajectory, limits, observer state);
    ``leaves``: their leaves as one tuple; ``x``: (t, σ, r, v, ω, u, u̇, obs leaves…).
    Returns the record's leaves then the observer rate's, raveled and concatenated
    (the layout of :func:`packed_layout`)."""
    p_def, tr_def, lim_def, obs_def = defs
    n_p, n_tr = p_def.num_leaves, tr_def.num_leaves
    params = jax.tree.unflatten(p_def, leaves[:n_p])
    traj = jax.tree.unflatten(tr_def, leaves[n_p:n_p + n_tr])
    limits = jax.tree.unflatten(lim_def, leaves[n_p + n_tr:])
    return sample_vector(law_fn, params, traj, limits, x, obs_def)


_LAYOUTS: dict = {}   # (law, treedefs, leaf shapes) -> the packed output's layout (TrackingModule._pack_layout)


def sample_vector(law_fn, params, traj, limits, x, obs_def):
    """:func:`sample` at the packed x, as one packed vector (the body of :func:`sample_packed`;
    the form the C back end compiles, params, trajectory and limits in its parameter struct)."""
    t, sigma, r, v, w, u, ud = x[0], x[1:4], x[4:7], x[7:10], x[10:13], x[13], x[14]
    obs = None if obs_def is None else jax.tree.unflatten(obs_def, [x[15 + 3 * i:18 + 3 * i] for i in range(obs_def.num_leaves)])
    rec, obs_rate = sample(law_fn, params, traj, limits, t, sigma, r, v, w, Ext(u, ud, obs))
    return jnp.concatenate([jnp.ravel(a) for a in jax.tree.leaves((rec, obs_rate))])


sample_packed_jit = jax.jit(sample_packed, static_argnames=("law_fn", "defs"))


class TrackingModule(sysModel.SysModel):
    """The thrusttrack tracking law as a Basilisk module.

    Parameters
    ----------
    controller : a thrusttrack controller (``tt.Backstepping``): its ``law``, ``params``,
        ``trajectory``, ``initial_ext`` and ``body.thrust_axis`` are used.
    dt : float > 0, s. The control period: the law is evaluated once every ``dt`` and
        its torque τ and ü are held until the next evaluation.
    substeps : int ≥ 1. Calls per control period: the module expects to be called
        every ``dt / substeps`` (its task's rate). Between evaluations it writes, at
        every call, the mean of the held-ü thrust profile over the coming call
        interval. ``substeps = 1`` (the module in a task at the control rate) holds
        the thrust over the period; a module in the dynamics task (``substeps`` =
        period / integrator step) flies the law's quadratic thrust profile as a
        throttle driver would, which is what :func:`thrusttrack.simulate` integrates.
    limits : tt.Limits or None. Actuators as flown: each torque component is clipped
        to ±torque_max, the thrust to [thrust_min, thrust_max], and (u, u̇) are
        projected onto the thrust range after every call (the anti-windup of
        :func:`thrusttrack.simulate`).
    ext0 : Ext or None. The thrust states at the first call; default
        ``controller.initial_ext(t, state)`` from the first state read.
    record : bool. Keep a record of every ``record_every``-th law evaluation
        (:meth:`records`).
    record_every : int ≥ 1.
    backend : tt.Backend (or its string value). AUTO (default): the module's sample (MRP → R,
        the reference, the law, the torque limit) generated as C (float64) by
        thrusttrack.jaxc and called through ctypes (jaxc/call.py), or JAX with a
        BackendWarning when no C compiler is found or it does not translate; JAX: XLA;
        C / C_FLOAT32: the C or an error.

    Messages
    --------
    scStateInMsg : ``SCStatesMsgReader`` (r_BN_N, v_BN_N, sigma_BN, omega_BN_B).
    cmdForceOutMsg : ``CmdForceBodyMsg``, forceRequestBody = e·thrust, N, body frame.
    cmdTorqueOutMsg : ``CmdTorqueBodyMsg``, torqueRequestBody = τ (clipped), N·m, body frame.

    The law's time is the simulation time, t = CurrentSimNanos·1e-9 s. A call at a
    time other than the expected multiple of dt/substeps raises ParameterError("dt").
    A non-finite state or command stops the law: from then on the module writes zero
    force and torque and :attr:`t_fail` holds the time.
    """

    def __init__(self, controller, dt, *, substeps: int = 1, limits: Limits | None = None, ext0=None,
                 record: bool = True, record_every: int = 1, backend=Backend.AUTO):
        super().__init__()
        self.backend = coerce_backend(backend)   # codegen: the same sample, printed as C, via ctypes
        self._c = None   # the bound C call of the packed sample (built with the layout), or None: JAX
        for name in ("law", "params", "trajectory", "initial_ext", "body"):
            if not hasattr(controller, name):
                raise ParameterError("controller", f"must be a thrusttrack controller (it has no .{name})", controller)
        if getattr(controller.params, "erg", None) is not None:
            raise ParameterError("controller", f"has the feedback governor: {ERG_HELD}")
        dt = finite_scalar("dt", dt, positive=True)
        period_ns = int(round(dt * NS))
        if period_ns < 1 or abs(period_ns - dt * NS) > 1e-3:
            raise ParameterError("dt", "must be a whole number of nanoseconds (Basilisk's clock)", dt)
        if not isinstance(substeps, (int, np.integer)) or isinstance(substeps, bool) or substeps < 1:
            raise ParameterError("substeps", "must be an integer ≥ 1", substeps)
        if period_ns % int(substeps):
            raise ParameterError("substeps", f"must divide the control period dt = {period_ns} ns "
                                             "into whole nanoseconds", substeps)
        if not isinstance(record_every, (int, np.integer)) or isinstance(record_every, bool) or record_every < 1:
            raise ParameterError("record_every", "must be an integer ≥ 1", record_every)
        if limits is None:
            limits = Limits()
        elif not isinstance(limits, Limits):
            raise ParameterError("limits", "must be a tt.Limits(...) or None", limits)
        if ext0 is not None:
            if not isinstance(ext0, Ext):
                raise ParameterError("ext0", "must be a tt.Ext (or None for controller.initial_ext)", ext0)
            ext0 = coerce_ext(ext0, controller.params, field="ext0")
        self.ModelTag = "thrusttrack"
        self.controller = controller
        self.dt = dt
        self.substeps = int(substeps)
        self.limits = limits
        self.ext0 = ext0
        self.record = bool(record)
        self.record_every = int(record_every)
        self._period_ns = period_ns
        self._call_ns = period_ns // self.substeps
        self._h = self._call_ns / NS
        self._e = np.asarray(controller.body.thrust_axis, dtype=float)
        self._e_list = self._e.tolist()
        self._tau_written = None   # the torque array last put into its payload (held between samples)
        self._range = thrust_range(limits)
        self.scStateInMsg = messaging.SCStatesMsgReader()
        self.cmdForceOutMsg = messaging.CmdForceBodyMsg()
        self.cmdTorqueOutMsg = messaging.CmdTorqueBodyMsg()
        self._payloads = (messaging.CmdForceBodyMsgPayload(), messaging.CmdTorqueBodyMsgPayload())
        self.error = None
        self._clear(0)

    # -- Basilisk's interface -------------------------------------------------
    def Reset(self, CurrentSimNanos):
        """Clear the thrust states, the held command and the record."""
        self.error = None
        if not self.scStateInMsg.isLinked():
            self._raise(ParameterError("scStateInMsg", "is not subscribed: call "
                                       "module.scStateInMsg.subscribeTo(spacecraft.scStateOutMsg)"))
        self._clear(int(CurrentSimNanos))

    def UpdateState(self, CurrentSimNanos):
        """Read the state; every ``substeps`` calls evaluate the law; write force and torque."""
        now = int(CurrentSimNanos)
        expected = self._t0_ns + self._calls * self._call_ns
        if now != expected:
            self._raise(ParameterError("dt", f"the module was called at t = {now} ns but expected {expected} ns: "
                                       f"its task must run every dt/substeps = {self._call_ns} ns", self.dt))
        k = self._calls
        self._calls += 1
        if self.t_fail is not None:
            self._write(now, 0.0, np.zeros(3))
            return
        msg = self.scStateInMsg()
        # (σ, r, v, ω) from the message's lists, one finiteness check; an array at a sample only
        srvw = msg.sigma_BN + msg.r_BN_N + msg.v_BN_N + msg.omega_BN_B
        t = now / NS
        if not all(map(math.isfinite, srvw)):
            return self._fail(now, t)
        rec = None
        if k % self.substeps == 0:
            srvw = np.array(srvw, dtype=float)
            sigma, r, v, w = srvw[0:3], srvw[3:6], srvw[6:9], srvw[9:12]
            if self._u is None:
                self._start(t, r, v, sigma, w)
            if self._packed is None:
                self._pack_layout(t, sigma, r, v, w)
            p = self._packed
            obs_leaves = () if self._obs is None else tuple(jax.tree.leaves(self._obs))
            x = np.concatenate(((t,), srvw, (self._u, self._ud)) + obs_leaves)
            call = self._c
            if call is not None:   # the generated C of the same packed sample (jaxc.call)
                with call.lock:
                    call.x[...] = x
                    if call() != 0:       # a non-finite result (the C zeroes it), as the check below
                        return self._fail(now, t)
                    out = call.y.astype(np.float64)
            else:
                out = np.asarray(sample_packed_jit(self.controller.law, p["defs"], p["leaves"], x))
                if not np.isfinite(out).all():
                    return self._fail(now, t)
            parts = [out[a:b].reshape(shape) for a, b, shape in p["slices"]]
            n = p["n_rec"]
            rec = jax.tree.unflatten(p["rec_def"], parts[:n])
            obs_rate = None if p["rate_def"] is None else jax.tree.unflatten(p["rate_def"], parts[n:])
            self._held = (np.asarray(rec["torque"], dtype=float), float(rec["thrust_ddot"]), obs_rate)
            self._n_samples += 1
            if not (self.record and (k // self.substeps) % self.record_every == 0):
                rec = None
        tau, u_ddot, obs_rate = self._held
        u, ud, obs = self._u, self._ud, self._obs
        # the thrust written for [t, t + h] is the mean of u(s) under the held ü (the same
        # impulse), clipped to the range; (u, u̇, obs) advance and are projected
        held = advance_held(Ext(u, ud, obs), u_ddot, obs_rate, self._h, hold=ThrustHold.MEAN, limits=self._range)
        thrust = min(max(held.thrust, self._range.lo), self._range.hi)
        self._u, self._ud, self._obs = held.ext[:3]
        if not (math.isfinite(thrust) and math.isfinite(self._u) and math.isfinite(self._ud)):
            return self._fail(now, t)
        self._write(now, thrust, tau)
        if rec is not None:
            self._log.append(dict(t=t, p=r, v=v, w=w, u=u, u_dot=ud, thrust=thrust, **rec,
                                  **({} if obs is None else {"obs": obs})))

    # -- results --------------------------------------------------------------
    @property
    def period_ns(self) -> int:
        """The control period, ns (Basilisk's clock)."""
        return self._period_ns

    @property
    def ext(self) -> Ext | None:
        """The thrust states (u, u̇, obs) for the next call (None before the first)."""
        if self._u is None:
            return None
        return Ext(np.asarray(self._u), np.asarray(self._ud), self._obs)

    @property
    def n_samples(self) -> int:
        """How many times the law has been evaluated since the last Reset."""
        return self._n_samples

    def records(self) -> dict:
        """The recorded samples as arrays with a leading time axis: t, p, v, R, w, u,
        u_dot (the law's thrust states at the sample), thrust (the thrust written at
        the sample, N), torque (applied, clipped) and torque_cmd (the law's), N·m,
        thrust_ddot, V, W, heading_error, V_heading, p_d, v_d, and obs if present."""
        if not self._log:
            raise ParameterError("records", "nothing recorded yet (run the simulation, with record=True)")
        keys = self._log[0].keys()
        out = {}
        for key in keys:
            if key == "obs":
                out[key] = jax.tree.map(lambda *a: np.stack(a), *[d[key] for d in self._log])
            else:
                out[key] = np.stack([np.asarray(d[key], dtype=float) for d in self._log])
        return out

    def precompile(self, t: float, state: State) -> None:
        """Compile the per-step call for ``state``'s shapes now (a run's clock then does
        not pay for it); the module's states are left as they were."""
        saved = (self._u, self._ud, self._obs, self._packed)
        ext = self.ext0 if self.ext0 is not None else self.controller.initial_ext(t, state)
        self._u, self._ud = float(ext.u), float(ext.u_dot)
        self._obs = None if ext.obs is None else jax.tree.map(np.asarray, ext.obs)
        try:
            sigma, r, v, w = (np.asarray(a, dtype=float) for a in (R_to_mrp(state.R), state.p, state.v, state.w))
            self._pack_layout(t, sigma, r, v, w)
            x = np.concatenate(((t,), sigma, r, v, w, (self._u, self._ud)) +
                               (() if self._obs is None else tuple(jax.tree.leaves(self._obs))))
            if self._c is None:   # (the C, when chosen, was built by _pack_layout)
                jax.block_until_ready(sample_packed_jit(self.controller.law, self._packed["defs"], self._packed["leaves"], x))
        finally:
            self._u, self._ud, self._obs, self._packed = saved

    # -- internals ------------------------------------------------------------
    def _clear(self, t0_ns: int) -> None:
        self._t0_ns = t0_ns
        self._calls = 0
        self._n_samples = 0
        self._u = self._ud = self._obs = None
        self._held = None
        self._packed = None
        self._log = []
        self.t_fail = None

    def _pack_layout(self, t, sigma, r, v, w) -> None:
        """The packed call's static parts (treedefs, device leaves) and output layout, once
        per flight; the layout (the shapes from an abstract evaluation: nothing runs) once per
        law and structure in a process (:data:`_LAYOUTS`), so that a flight does not trace."""
        c = self.controller
        leaves, defs = [], []
        for tree in (c.params, c.trajectory, self.limits):
            lv, td = jax.tree.flatten(tree)
            leaves += lv
            defs.append(td)
        obs_def = None if self._obs is None else jax.tree.structure(self._obs)
        defs = tuple(defs) + (obs_def,)
        key = (c.law, defs, tuple(np.shape(a) for a in leaves),
               () if self._obs is None else tuple(np.shape(a) for a in jax.tree.leaves(self._obs)))
        layout = _LAYOUTS.get(key)
        if layout is None:
            ext = Ext(np.asarray(self._u), np.asarray(self._ud), self._obs)
            rec, rate = jax.eval_shape(lambda *a: sample(c.law, *a), c.params, c.trajectory, self.limits,
                                       np.asarray(t), sigma, r, v, w, ext)
            r_leaves, rec_def = jax.tree.flatten(rec)
            rate_leaves, rate_def = ([], None) if rate is None else jax.tree.flatten(rate)
            shapes = [a.shape for a in r_leaves] + [a.shape for a in rate_leaves]
            sizes = [int(np.prod(sh)) for sh in shapes]
            ends = np.cumsum(sizes).tolist()
            layout = _LAYOUTS[key] = dict(rec_def=rec_def, n_rec=len(r_leaves), shapes=shapes, rate_def=rate_def,
                                          slices=[(e - n, e, sh) for e, n, sh in zip(ends, sizes, shapes)])
        self._packed = dict(layout, defs=defs, leaves=tuple(jnp.asarray(a) for a in leaves))
        law, obs_def = c.law, defs[3]

        def build():
            fn = fast_function(lambda prm, tr, lim, x: sample_vector(law, prm, tr, lim, x, obs_def),
                               (c.params, c.trajectory, self.limits), (np.zeros(15 + 3 * (0 if obs_def is None else obs_def.num_leaves)),),
                               name="tt_basilisk", precision=self.backend.precision,
                               key=("basilisk.sample_vector", law, str(obs_def)))
            return fn.bind(c.params, c.trajectory, self.limits)

        try:
            self._c = select_c(self.backend, "TrackingModule", build)
        except ParameterError as exc:   # Backend.C that cannot be built: kept in .error (the director drops it)
            self._raise(exc)

    def _raise(self, exc: Exception) -> None:
        """Keep ``exc`` in :attr:`error` and raise it. (Basilisk's director turns an
        exception from a Python module into a RuntimeError("SWIG director method
        error") and drops the original; :func:`simulate` re-raises :attr:`error`.)"""
        self.error = exc
        raise exc

    def _start(self, t, r, v, sigma, w) -> None:
        """The thrust states at the first call: ext0, or the law's default at this state."""
        ext = self.ext0
        if ext is None:
            ext = self.controller.initial_ext(t, State(r, v, mrp_to_R(sigma), w))
        obs = None if ext.obs is None else jax.tree.map(np.asarray, ext.obs)
        self._u, self._ud, self._obs = project(Ext(float(ext.u), float(ext.u_dot), obs), self._range)[:3]

    def _fail(self, now: int, t: float) -> None:
        self.t_fail = t
        self._write(now, 0.0, np.zeros(3))

    def _write(self, now: int, thrust: float, tau: np.ndarray) -> None:
        # the payloads are made once and refilled (write copies them into the message)
        f, m = self._payloads
        e0, e1, e2 = self._e_list
        f.forceRequestBody = [e0 * thrust, e1 * thrust, e2 * thrust]   # e·thrust, as NumPy's product
        self.cmdForceOutMsg.write(f, now, self.moduleID)
        if tau is not self._tau_written:   # the held torque is the same array until the next sample
            m.torqueRequestBody = np.asarray(tau, dtype=float).tolist()
            self._tau_written = tau
        self.cmdTorqueOutMsg.write(m, now, self.moduleID)
