"""Matplotlib figures matching the paper's Figures 15-28 for one controller's trajectory.

Figures are built as :class:`matplotlib.figure.Figure` objects and saved directly, without
pyplot: no backend is selected or needed (a Jupyter session keeps its inline backend).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

__all__ = ["controller_figures", "paper_figures"]

_POS = [(4, "x", "m"), (5, "y", "m"), (0, "z", "m")]
_ATT = [(1, r"\phi", "rad"), (2, r"\theta", "rad"), (3, r"\psi", "rad")]
_U = [("u_1", "N"), ("u_2", "N m"), ("u_3", "N m"), ("u_4", "N m")]


def _stack(n, title):
    fig = Figure(figsize=(7, 2.0 * n + 0.6))
    axes = fig.subplots(n, 1, sharex=True)
    fig.suptitle(title)
    return fig, np.atleast_1d(axes)


def _focus(ax, t, y):
    """Scale the y axis to the signal after the 1-s start-up transient (noted in the label)."""
    m = t >= min(1.0, t[-1] / 2)
    lo, hi = np.min(y[m]), np.max(y[m])
    pad = 0.1 * (hi - lo) + 1e-9
    if np.min(y) < lo - pad or np.max(y) > hi + pad:
        ax.set_ylim(lo - pad, hi + pad)
        ax.text(
            0.01,
            0.9,
            f"start-up peak {y[np.argmax(np.abs(y))]:.3g} clipped",
            transform=ax.transAxes,
            fontsize=7,
            color="0.4",
        )


def _finish(fig) -> Figure:
    fig.axes[-1].set_xlabel("t (s)")
    fig.tight_layout()
    return fig


def paper_figures(name: str, traj: dict) -> dict[str, Figure]:
    """The paper's Figures 15-28 of one run as :class:`~matplotlib.figure.Figure` objects,
    keyed by file stem (``position_errors``, ``attitude_errors``, ``position_tracking``,
    ``attitude_tracking``, ``path3d_0-<T>``, ``path3d_0-4``, ``controls``).

    ``traj`` is a trajectory of :func:`jaxquad.report.paper.simulate` (``t``, ``X``, ``X_d``,
    ``e``, ``u``, ``windows``). No pyplot: in Jupyter a figure shows as the value of a cell or
    with ``display(fig)``; ``fig.savefig(path)`` writes it.
    """
    t, X, Xd, e, u = traj["t"], traj["X"], traj["X_d"], traj["e"], traj["u"]
    N = name.upper()
    figs = {}
    for rows, kind, fig_no in ((_POS, "position", "15/16"), (_ATT, "attitude", "17/18")):
        fig, axes = _stack(3, f"{N}: {kind} tracking errors (paper Fig. {fig_no})")
        for ax, (i, sym, unit) in zip(axes, rows, strict=True):
            ax.plot(t, e[:, i], lw=0.9)
            _focus(ax, t, e[:, i])
            ax.set_ylabel(f"$e_{{{sym}}}$ ({unit})")
            ax.grid(alpha=0.3)
        figs[f"{kind}_errors"] = _finish(fig)
    for rows, kind, fig_no in ((_POS, "position", "19/20"), (_ATT, "attitude", "21/22")):
        fig, axes = _stack(3, f"{N}: {kind} and reference (paper Fig. {fig_no})")
        for ax, (i, sym, unit) in zip(axes, rows, strict=True):
            ax.plot(t, Xd[:, i], "--", lw=1.2, label="reference")
            ax.plot(t, X[:, i], lw=0.9, label="actual")
            ax.set_ylabel(f"${sym}$ ({unit})")
            ax.grid(alpha=0.3)
        axes[0].legend(loc="upper right", fontsize=8)
        figs[f"{kind}_tracking"] = _finish(fig)
    duration = float(traj["windows"][0][1])
    for t_end, fig_no in ((duration, "23/24"), (4.0, "25/26")):
        m = t <= t_end
        fig = Figure(figsize=(6.5, 5.5))
        ax = fig.add_subplot(projection="3d")
        ax.plot(Xd[m, 4], Xd[m, 5], Xd[m, 0], "--", lw=1.2, label="reference")
        ax.plot(X[m, 4], X[m, 5], X[m, 0], lw=0.9, label="quadrotor")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
        ax.legend(fontsize=8)
        ax.set_title(f"{N}: 3D path over [0, {t_end:g}] s (paper Fig. {fig_no})")
        fig.tight_layout()
        figs[f"path3d_0-{t_end:g}"] = fig
    fig, axes = _stack(4, f"{N}: control laws (paper Fig. 27/28)")
    for j, (ax, (sym, unit)) in enumerate(zip(axes, _U, strict=True)):
        ax.plot(t, u[:, j], lw=0.8)
        _focus(ax, t, u[:, j])
        ax.set_ylabel(f"${sym}$ ({unit})")
        ax.grid(alpha=0.3)
    figs["controls"] = _finish(fig)
    return figs


def controller_figures(name: str, traj: dict, out: Path) -> list[Path]:
    """Write the PNG figures of one run (:func:`paper_figures`) into ``out``; returns their
    paths."""
    paths = []
    for stem, fig in paper_figures(name, traj).items():
        path = Path(out) / f"{stem}.png"
        fig.savefig(path, dpi=110)
        paths.append(path)
    return paths
