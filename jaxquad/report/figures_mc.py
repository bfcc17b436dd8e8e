"""Figures of ``jaxquad report`` as :class:`matplotlib.figure.Figure` objects (no pyplot, no
backend selected), rendered to PNG bytes by :func:`jaxquad.jobs.files.png_bytes`.

* :func:`position_ecdf_figure` -- the summary's figure: the ECDF of the 3-D position RMS
  per window, every compared set (gain set or controller) overlaid;
* :func:`ecdf_figure` -- empirical CDFs over the healthy seeds of the key metrics of one
  window, every set overlaid;
* :func:`paired_figure` -- seed by seed, each set's position RMS against the first set's;
* :func:`envelope_figure` -- the tracking errors over time: median and 5-95 % band over the
  healthy seeds (the error traces every seed records at ``report.envelope_hz``);
* :func:`worst_figure` -- one set's worst seeds re-simulated: position errors and the
  disturbance realisation d1..d6 (Section 5) along each trajectory.

Log axes go through :func:`jaxquad.plotting.log_axis` (labelled ticks whatever the span).
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from jaxquad.batch.results import column_name
from jaxquad.plotting import log_axis
from jaxquad.report.montecarlo import position_rms
from jaxquad.stats import ecdf

__all__ = [
    "COLORS", "ECDF_METRICS", "color", "ecdf_figure", "envelope_figure", "paired_figure",
    "position_ecdf_figure", "worst_figure",
]  # fmt: skip

COLORS = {"ptcm": "tab:blue", "cmtc": "tab:red"}
_STYLES = ("-", "--", "-.", ":")


def color(label: str, i: int) -> str:
    """The colour of compared set ``label`` (position ``i``): the controllers' own, else the
    i-th of matplotlib's cycle."""
    return COLORS.get(label, f"C{i % 10}")


#: (metric, label, unit) panels of the ECDF figure
ECDF_METRICS = (
    ("rmse", "x", "RMS $e_x$", "m"),
    ("rmse", "y", "RMS $e_y$", "m"),
    ("rmse", "z", "RMS $e_z$", "m"),
    ("max_abs", "x", "max $|e_x|$", "m"),
    ("max_abs", "y", "max $|e_y|$", "m"),
    ("max_abs", "z", "max $|e_z|$", "m"),
    ("chattering", "u2", "chattering $u_2$", "N m/s"),
    ("chattering", "u3", "chattering $u_3$", "N m/s"),
    ("effort", "u1", r"effort $\int u_1^2 dt$", "N$^2$ s"),
)
_POS = ((4, "x", "m"), (5, "y", "m"), (0, "z", "m"))
_ATT = ((1, r"\phi", "rad"), (2, r"\theta", "rad"), (3, r"\psi", "rad"))


def ecdf_figure(columns: dict[str, dict[str, np.ndarray]], window) -> Figure:
    """``columns[set][column_name]``: per-seed values of the healthy seeds."""
    fig = Figure(figsize=(11, 8.2), layout="constrained")
    axes = fig.subplots(3, 3).ravel()
    for ax, (metric, label, title, unit) in zip(axes, ECDF_METRICS, strict=True):
        col = column_name(metric, window, label)
        values = []
        for i, (name, cols) in enumerate(columns.items()):
            v, y = ecdf(cols[col])
            if v.size == 0:
                continue
            values.append(v)
            ax.step(v, y, _STYLES[i % 4], where="post", color=color(name, i), label=name.upper())
        # log where the values span more than a decade; else few enough ticks to read
        if not (values and log_axis(ax, np.concatenate(values), "x")):
            ax.xaxis.set_major_locator(MaxNLocator(nbins=4, min_n_ticks=3))
        ax.set(xlabel=f"{title} ({unit})", ylabel="fraction of seeds", ylim=(0, 1.02))
        ax.grid(alpha=0.3, which="both")
    axes[0].legend(fontsize=8, loc="lower right")
    fig.suptitle(f"ECDFs over the healthy seeds, window [{window[0]:g}, {window[1]:g}] s")
    return fig


def position_ecdf_figure(columns: dict[str, dict[str, np.ndarray]], windows) -> Figure:
    """The summary's figure: the ECDF of the 3-D position RMS (mm) of every set, one panel
    per window. ``columns[set][column_name]``: per-seed values of the healthy seeds."""
    fig = Figure(figsize=(5.4 * len(windows), 3.6), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(windows)))
    for ax, win in zip(axes, windows, strict=True):
        col = column_name("rmse", win, "pos")
        values = []
        for i, (name, cols) in enumerate(columns.items()):
            v, y = ecdf(1e3 * cols[col])
            if v.size:
                values.append(v)
                ax.step(v, y, _STYLES[i % 4], where="post", color=color(name, i), lw=1.6,
                        label=f"{name.upper()} ({v.size} seeds)")  # fmt: skip
        if not (values and log_axis(ax, np.concatenate(values), "x")):
            ax.xaxis.set_major_locator(MaxNLocator(nbins=6, min_n_ticks=3))
        ax.set(xlabel=f"3-D position RMS over [{win[0]:g}, {win[1]:g}] s (mm)",
               ylabel="fraction of seeds", ylim=(0, 1.02))  # fmt: skip
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8, loc="lower right")
    return fig


def paired_figure(results: dict, window, w: int) -> Figure:
    """Seed by seed (healthy in both), each set's 3-D position RMS over ``window`` (the
    ``w``-th) against the first set's, one panel per compared set; ``results``:
    ``montecarlo.collect``."""
    labels = list(results)
    first = labels[0]
    fig = Figure(figsize=(4.6 * (len(labels) - 1) + 0.6, 4.4), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(labels) - 1))
    a = 1e3 * position_rms(results[first]["metrics"])[:, w]
    da = np.asarray(results[first]["metrics"]["diverged"], bool)
    for i, (ax, lab) in enumerate(zip(axes, labels[1:], strict=True), start=1):
        b = 1e3 * position_rms(results[lab]["metrics"])[:, w]
        ok = ~da & ~np.asarray(results[lab]["metrics"]["diverged"], bool)
        x, y = a[ok], b[ok]
        if x.size:
            lo, hi = min(x.min(), y.min()), max(x.max(), y.max())
            ax.plot([lo, hi], [lo, hi], "k--", lw=0.8, label="equal")
            size = float(np.clip(2000 / x.size, 3, 16))
            ax.scatter(x, y, s=size, alpha=0.6, color=color(lab, i), lw=0, label=f"{x.size} seeds")
            for which in ("x", "y"):
                log_axis(ax, np.r_[x, y], which)
            below = float(np.mean(y < x))
            ax.set_title(f"{lab.upper()} lower than {first.upper()} on {below:.1%} of seeds",
                         fontsize=9)  # fmt: skip
            ax.legend(fontsize=8, loc="upper left")
        ax.set(xlabel=f"{first.upper()} position RMS (mm)",
               ylabel=f"{lab.upper()} position RMS (mm)")  # fmt: skip
        ax.grid(alpha=0.3, which="both")
    fig.suptitle(f"Paired seeds: 3-D position RMS over [{window[0]:g}, {window[1]:g}] s")
    return fig


def _focus(ax, t, lo, hi, t_min=1.0):
    """Scale y to the band after the start-up transient (noted on the axes)."""
    t_min = min(t_min, t[-1] / 2)
    m = t >= t_min
    a, b = np.nanmin(lo[m]), np.nanmax(hi[m])
    pad = 0.1 * (b - a) + 1e-12
    if np.nanmin(lo) < a - pad or np.nanmax(hi) > b + pad:
        ax.set_ylim(a - pad, b + pad)
        ax.text(0.01, 0.92, f"t < {t_min:g} s transient clipped", transform=ax.transAxes,
                fontsize=7, color="0.4")  # fmt: skip


def envelope_figure(env: dict, kind: str) -> Figure:
    """``env[controller] = (t, q05, q50, q95)`` with q* (T, 6); ``kind`` position/attitude."""
    rows = _POS if kind == "position" else _ATT
    fig = Figure(figsize=(9, 7), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    for ax, (i, sym, unit) in zip(axes, rows, strict=True):
        los, his = [], []
        for j, (name, (t, q05, q50, q95)) in enumerate(env.items()):
            c = color(name, j)
            ax.fill_between(t, q05[:, i], q95[:, i], color=c, alpha=0.2, lw=0)
            ax.plot(t, q50[:, i], _STYLES[j % 4], color=c, lw=1.0,
                    label=f"{name.upper()} median, 5-95 %")  # fmt: skip
            los.append(q05[:, i])
            his.append(q95[:, i])
        if los:
            _focus(ax, t, np.min(los, 0), np.max(his, 0))
        ax.set_ylabel(f"$e_{{{sym}}}$ ({unit})")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(f"{kind} tracking errors over the seeds: median and 5-95 % band")
    return fig


def worst_figure(name: str, runs: dict, rms: list[float], window: str = "") -> Figure:
    """The re-simulated worst seeds of ``name`` (``montecarlo.worst_runs``): position errors
    (left) and the disturbances d1..d6 of the realisation (right), one row per seed."""
    k = len(runs["seeds"])
    fig = Figure(figsize=(11, 2.6 * k + 0.8), layout="constrained")
    axes = np.atleast_2d(fig.subplots(k, 2, sharex=True))
    t = runs["t"]
    for r, seed in enumerate(runs["seeds"]):
        ax, bx = axes[r]
        div = bool(runs["metrics"]["diverged"][r])
        t_div = float(runs["metrics"]["t_diverged"][r])
        keep = t < t_div if div else np.ones(t.shape, bool)  # a diverged run is frozen after
        keep[:2] = True
        tk, e = t[keep], runs["e"][r][keep]
        for i, sym, _ in _POS:
            ax.plot(tk, e[:, i], lw=0.8, label=f"$e_{sym}$")
        if div:
            ax.axvline(t_div, color="k", ls=":", lw=1)
            title = f"seed {seed}: diverged at {t_div:.3g} s (shown up to it)"
        else:
            _focus(ax, tk, e[:, [0, 4, 5]].min(1), e[:, [0, 4, 5]].max(1))
            title = f"seed {seed}: position RMS [{window}] {rms[r]:.3g} m"
        ax.set_title(title, fontsize=9)
        ax.set_ylabel("error (m)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=3, loc="best")
        for j in range(6):
            bx.plot(tk, runs["d"][r][keep, j], lw=0.8, label=f"$d_{j + 1}$")
        bx.set_title(f"seed {seed}: disturbance realisation (mass {runs['m'][r][keep].min():.2f}-"
                     f"{runs['m'][r][keep].max():.2f} kg)", fontsize=9)  # fmt: skip
        bx.set_ylabel("d")
        bx.grid(alpha=0.3)
        bx.legend(fontsize=7, ncol=3, loc="best")
    axes[-1, 0].set_xlabel("t (s)")
    axes[-1, 1].set_xlabel("t (s)")
    fig.suptitle(f"{name.upper()}: the {k} worst seeds, re-simulated")
    return fig
