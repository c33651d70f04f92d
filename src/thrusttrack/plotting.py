"""The paper's figures, drawn from a SimResult only.

* ``path3d``: the vehicle path against the reference in 3-D (Figs. 1, 3, 5);
* ``histories``: the position error (log scale, with the settle band), velocities,
  inputs (u and τ) and V over time (Figs. 2, 4, 6).

Legends sit to the right of the axes, never over the data.
"""

from __future__ import annotations

import os
import weakref

import matplotlib

matplotlib.use("Agg")  # files, no screen
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["figures", "path3d", "histories", "save", "log_floor", "ERROR_FLOOR", "OUTSIDE_LEGEND", "DPI"]

DPI = 110             # dots per inch of the figures, as drawn and as saved
ERROR_FLOOR = 1e-12   # m: errors below this are drawn at it on log axes (and the axis says so)
OUTSIDE_LEGEND = dict(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize=8)
_NOTED = weakref.WeakSet()   # axes that already say that values were raised to the floor


def log_floor(ax, values, floor=ERROR_FLOOR, unit="m"):
    """``values`` raised to ``floor`` for a log axis; if any were below it, the axis says so."""
    values = np.asarray(values, dtype=float)
    if np.any(values < floor) and ax not in _NOTED:
        _NOTED.add(ax)
        ax.text(0.01, 0.02, f"values < {floor:g} {unit} drawn at {floor:g} {unit}", transform=ax.transAxes,
                fontsize=7, color="0.35", va="bottom")
    return np.maximum(values, floor)


def save(figs: dict, out_dir, prefix: str = "", dpi: int = DPI) -> None:
    """Write each figure as ``{out_dir}/{prefix}{name}.png``, creating ``out_dir`` if needed.

    The whole figure as laid out (each figure here lays itself out, legends included, with
    ``tight_layout``): no second layout pass to crop it. Drawn at the figure's own dpi
    (:data:`DPI`), the text measured for the layout is measured once."""
    os.makedirs(out_dir, exist_ok=True)
    for name, fig in figs.items():
        fig.savefig(os.path.join(out_dir, f"{prefix}{name}.png"), dpi=dpi)


def path3d(res, title=None):
    fig = plt.figure(figsize=(6.4, 5.6), dpi=DPI)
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
    ax.legend(loc="upper left", bbox_to_anchor=(0.0, 1.0), fontsize=8, framealpha=0.9)
    ax.set_title(title or "path tracking")
    fig.tight_layout()
    return fig


def histories(res, title=None, settle_tol=0.01):
    t = res.t
    fig, axs = plt.subplots(5, 1, figsize=(8.4, 11.0), sharex=True, dpi=DPI)
    ax = axs[0]
    ax.semilogy(t, log_floor(ax, res.position_error), color="C0", label="$\\|p - p_d\\|$")
    ax.axhline(settle_tol, color="0.4", ls=":", lw=0.9, label=f"settle band {settle_tol * 100:g} cm")
    ax.set_ylabel("position error [m]")
    ax.legend(**OUTSIDE_LEGEND)
    ax = axs[1]
    for i, n in enumerate("xyz"):
        ax.plot(t, res.v[:, i], color=f"C{i}", label=f"$v_{n}$")
        ax.plot(t, res.v_d[:, i], "--", color=f"C{i}", lw=0.9, alpha=0.7)
    ax.set_ylabel("velocity [m/s]")
    ax.legend(title="solid: vehicle\ndashed: reference", title_fontsize=7, **OUTSIDE_LEGEND)
    ax = axs[2]
    ax.plot(t, res.thrust, color="k", label="thrust $u$")
    if res.thrust_range is not None:
        labelled = False
        for b in res.thrust_range:
            if np.isfinite(b):
                ax.axhline(b, color="0.5", ls=":", lw=0.9, label=None if labelled else "limit")
                labelled = True
    ax.set_ylabel("thrust u [N]")
    ax.legend(**OUTSIDE_LEGEND)
    ax = axs[3]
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
    ax.legend(**OUTSIDE_LEGEND)
    ax = axs[4]
    V = np.asarray(res.V)
    pos = V > 0
    if np.any(pos):
        ax.semilogy(t[pos], V[pos], color="C4", label="$V_2$")
        ax.legend(**OUTSIDE_LEGEND)
    ax.set_ylabel("Lyapunov V")
    ax.set_xlabel("time t [s]")
    for a in axs:
        a.grid(alpha=0.3)
    fig.suptitle(title or "position error, velocities, inputs and Lyapunov function")
    fig.tight_layout()
    return fig


def figures(res, title=None) -> dict:
    return {"path3d": path3d(res, title), "histories": histories(res, title)}
