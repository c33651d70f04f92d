"""The paper's figures, drawn from a SimResult only.

* ``path3d``: the vehicle path against the reference in 3-D (Figs. 1, 3, 5);
* ``histories``: velocities, inputs (u and τ) and V over time (Figs. 2, 4, 6).
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")  # files, no screen
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["figures", "path3d", "histories"]


def path3d(res, title=None):
    fig = plt.figure(figsize=(6.4, 5.6))
    ax = fig.add_subplot(projection="3d")
    ax.plot(*res.p.T, color="C0", lw=2.2, label="vehicle $p$", zorder=2)
    ax.plot(*res.p_d.T, "--", color="k", lw=1.0, label="reference $p_d$", zorder=3)
    ax.scatter(*res.p[0], color="C3", s=25, label="start")
    # a few body thrust-axis arrows along the path
    idx = np.linspace(0, len(res.t) - 1, 12).astype(int)
    span = float(np.max(np.ptp(np.vstack([res.p, res.p_d]), axis=0))) or 1.0
    e = res.meta.get("thrust_axis", None)
    if e is not None:
        d = np.einsum("nij,j->ni", res.R[idx], np.asarray(e)) * 0.08 * span
        ax.quiver(*res.p[idx].T, *d.T, color="C1", lw=0.8, label="thrust axis $Re$")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    lo = np.min(np.vstack([res.p, res.p_d]), axis=0)
    hi = np.max(np.vstack([res.p, res.p_d]), axis=0)
    c, r = 0.5 * (lo + hi), 0.5 * max(np.max(hi - lo), 1e-3)
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(title or "path tracking")
    fig.tight_layout()
    return fig


def histories(res, title=None):
    t = res.t
    fig, axs = plt.subplots(4, 1, figsize=(7.0, 9.0), sharex=True)
    ax = axs[0]
    for i, n in enumerate("xyz"):
        ax.plot(t, res.v[:, i], color=f"C{i}", label=f"$v_{n}$")
        ax.plot(t, res.v_d[:, i], "--", color=f"C{i}", lw=0.9, alpha=0.7)
    ax.set_ylabel("velocity [m/s]")
    ax.legend(ncol=3, fontsize=8, title="solid: vehicle, dashed: reference", title_fontsize=7)
    ax = axs[1]
    ax.plot(t, res.thrust, color="k", label="thrust $u$")
    if res.thrust_range is not None:
        labelled = False
        for b in res.thrust_range:
            if np.isfinite(b):
                ax.axhline(b, color="0.5", ls=":", lw=0.9, label=None if labelled else "limit")
                labelled = True
    ax.set_ylabel("thrust u [N]")
    ax.legend(fontsize=8)
    ax = axs[2]
    for i, n in enumerate("xyz"):
        ax.plot(t, res.torque[:, i] * 1e3, color=f"C{i}", label=f"$\\tau_{n}$")
    if res.torque_max is not None:
        labelled = False
        for tm in np.unique(res.torque_max):
            if np.isfinite(tm):
                ax.axhline(tm * 1e3, color="0.5", ls=":", lw=0.9, label=None if labelled else "limit")
                ax.axhline(-tm * 1e3, color="0.5", ls=":", lw=0.9)
                labelled = True
    ax.set_ylabel("torque τ [mN·m]")
    ax.legend(ncol=3, fontsize=8)
    ax = axs[3]
    V = np.asarray(res.V)
    pos = V > 0
    if np.any(pos):
        ax.semilogy(t[pos], V[pos], color="C4", label="$V_2$")
        ax.legend(fontsize=8)
    ax.set_ylabel("Lyapunov V")
    ax.set_xlabel("time t [s]")
    for a in axs:
        a.grid(alpha=0.3)
    fig.suptitle(title or "velocities, inputs and Lyapunov function")
    fig.tight_layout()
    return fig


def figures(res, title=None) -> dict:
    return {"path3d": path3d(res, title), "histories": histories(res, title)}
