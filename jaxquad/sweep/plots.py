"""Standard sweep figures (``matplotlib.figure.Figure``, no pyplot): a heat map for a 2-D
grid, the metric against the parameter for 1-D, a ranking of points otherwise (random,
LHS, Sobol, explicit lists of 3+ parameters). One panel per controller; the divergence
rate is drawn with its Wilson 95 % interval (1-D) or marked on the cells (2-D)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxquad.batch.results import window_label
from jaxquad.jobs.files import atomic_savefig

__all__ = ["figure", "figures"]


def _metric(cfg, summary):
    w = cfg.sim_config().windows[cfg.plot.window]
    col = f"{cfg.plot.metric}@{window_label(w)}:{cfg.plot.stat}"
    if col not in summary.data:
        raise KeyError(col)
    label = f"{cfg.plot.stat} {cfg.plot.metric} over [{w[0]:g}, {w[1]:g}] s"
    return col, label


def _rows(summary, name):
    sel = summary["controller"] == name
    return {k: v[sel] for k, v in summary.data.items()}


def figure(cfg, space, summary):
    """The figure that fits the sweep's space: ``(file name, matplotlib Figure)``: a heat map
    (2-D grid), the metric against the parameter (1-D grid) or a ranking (otherwise)."""
    from matplotlib.figure import Figure

    col, label = _metric(cfg, summary)
    names = list(dict.fromkeys(summary["controller"]))
    if space.kind == "grid" and len(space.names) == 2:
        fig = Figure(figsize=(5.2 * len(names), 4.4), layout="constrained")
        for ax, name in zip(np.atleast_1d(fig.subplots(1, len(names))), names, strict=True):
            _heatmap(fig, ax, space, _rows(summary, name), col, label, name)
        return "heatmap.png", fig
    if space.kind == "grid" and len(space.names) == 1:
        fig = Figure(figsize=(10, 4.2), layout="constrained")
        ax1, ax2 = fig.subplots(1, 2)
        for name in names:
            _line(ax1, ax2, space.names[0], _rows(summary, name), col, name)
        ax1.set(xlabel=space.names[0], ylabel=label, title=f"{label} (band: median-P95)")
        ax2.set(xlabel=space.names[0], ylabel="divergence rate", ylim=(-0.02, 1.02))
        ax2.set_title("divergence rate (Wilson 95 % interval)")
        for ax in (ax1, ax2):
            ax.title.set_fontsize(9)
            if _logscale(space.values[:, 0]):
                ax.set_xscale("log")
            ax.legend(fontsize=8)
        return "metric_vs_parameter.png", fig
    fig = Figure(figsize=(11, 4.4), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    _ranking(ax1, ax2, space, summary, names, col, label)
    return "ranking.png", fig


def figures(out: Path, cfg, space, summary) -> list[str]:
    """Write the figure that fits the sweep's space (:func:`figure`); returns its file name."""
    name, fig = figure(cfg, space, summary)
    atomic_savefig(out / name, fig)
    return [name]


def _logscale(v) -> bool:
    v = np.unique(v)
    return len(v) > 2 and v.min() > 0 and v.max() / v.min() > 20


def _heatmap(fig, ax, space, r, col, label, name):
    n0, n1 = space.shape
    z = np.full(n0 * n1, np.nan)
    div = np.zeros(n0 * n1)
    z[r["point"]] = r[col]
    div[r["point"]] = r["diverged_frac"]
    z, div = z.reshape(n0, n1), div.reshape(n0, n1)
    finite = np.isfinite(z)
    shown = np.where(finite, z, np.nan)
    im = ax.imshow(shown, origin="lower", aspect="auto", cmap="viridis")
    fig.colorbar(im, ax=ax, label=label)
    a0 = np.unique(space.values[:, 0])
    a1 = np.unique(space.values[:, 1])
    ax.set_yticks(range(n0), [f"{v:.3g}" for v in a0])
    ax.set_xticks(range(n1), [f"{v:.3g}" for v in a1], rotation=45)
    ax.set(ylabel=space.names[0], xlabel=space.names[1], title=name)
    best = None
    if finite.any():  # the lowest metric among the points with the lowest divergence rate
        key = np.where(finite, div, np.inf)
        cand = np.where(key == key.min(), shown, np.nan)
        best = np.unravel_index(np.nanargmin(cand), shown.shape)
    for i in range(n0):
        for j in range(n1):
            if div[i, j] > 0:
                ax.text(
                    j, i, f"{div[i, j]:.0%}\ndiv", ha="center", va="center", color="red", fontsize=7
                )
    if best is not None:
        ax.plot(
            best[1],
            best[0],
            marker="*",
            color="white",
            ms=12,
            mec="k",
            ls="none",
            label="best (fewest divergences, then metric)",
        )
        ax.legend(fontsize=7, loc="upper right", framealpha=0.6)


def _line(ax1, ax2, pname, r, col, name):
    o = np.argsort(r[pname])
    x = r[pname][o]
    y = np.where(np.isfinite(r[col][o]), r[col][o], np.nan)
    stem = col.rsplit(":", 1)[0]
    lo, hi = r[f"{stem}:median"][o], r[f"{stem}:p95"][o]
    (line,) = ax1.plot(x, y, marker="o", label=name)
    ax1.fill_between(
        x,
        np.where(np.isfinite(lo), lo, np.nan),
        np.where(np.isfinite(hi), hi, np.nan),
        color=line.get_color(),
        alpha=0.2,
    )
    f, dlo, dhi = r["diverged_frac"][o], r["diverged_lo"][o], r["diverged_hi"][o]
    ax2.errorbar(x, f, yerr=[f - dlo, dhi - f], marker="o", capsize=3, label=name)


def _ranking(ax1, ax2, space, summary, names, col, label):
    for name in names:
        r = _rows(summary, name)
        v = np.where(np.isfinite(r[col]), r[col], np.nan)
        o = np.lexsort((np.where(np.isnan(v), np.inf, v), r["diverged_frac"]))
        rank = np.arange(1, len(o) + 1)
        (line,) = ax1.plot(rank, v[o], marker=".", label=name)
        bad = r["diverged_frac"][o] > 0
        if bad.any():
            ax1.plot(rank[bad], v[o][bad], "x", color="red", label=f"{name}: some seeds diverged")
        if len(space.names):
            best = r["point"][o[0]]
            txt = ", ".join(f"{n}={space.values[best, j]:.3g}" for j, n in enumerate(space.names))
            ax1.annotate(
                f"best #{best}: {txt}",
                (1, v[o[0]]),
                fontsize=7,
                xytext=(5, 5),
                textcoords="offset points",
            )
    ax1.set(
        xlabel="rank (fewest divergences, then metric)",
        ylabel=label,
        title="points ranked",
        yscale="log",
    )
    ax1.legend(fontsize=8)
    if len(space.names):  # the metric against the first parameter
        for name in names:
            r = _rows(summary, name)
            ax2.scatter(
                r[space.names[0]], np.where(np.isfinite(r[col]), r[col], np.nan), s=12, label=name
            )
        ax2.set(
            xlabel=space.names[0], ylabel=label, yscale="log", title=f"{label} vs {space.names[0]}"
        )
        if _logscale(space.values[:, 0]):
            ax2.set_xscale("log")
        ax2.legend(fontsize=8)
    for ax in (ax1, ax2):
        ax.title.set_fontsize(9)
