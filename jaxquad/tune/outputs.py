"""Files of ``jaxquad tune``: gains.toml, history.csv, timings.csv, heldout.json and the
figures (``matplotlib.figure.Figure``, no pyplot). Every file is written atomically
(temporary file in the same folder, then ``os.replace``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxquad.files import atomic_savefig, atomic_write, write_json
from jaxquad.tune.loss import TERMS

__all__ = ["atomic_write", "gains_toml", "write_csv", "write_json", "loss_figure", "heldout_figure"]


def _num(x: float) -> str:
    return repr(float(x))


def gains_toml(controller: str, gains, header: str = "") -> str:
    """A ``[ptcm]`` / ``[cmtc]`` fragment with every gain field (``jaxquad simulate --config``)."""
    lines = [f"# {line}" for line in header.splitlines()] + [f"[{controller}]"]
    for f in gains._fields:
        # shortest repr that round-trips in the gains' own dtype (float32: 0.0011, not 0.00109999)
        leaf = np.asarray(getattr(gains, f))
        vals = ", ".join(np.format_float_positional(v, unique=True, trim="0") for v in leaf)
        lines.append(f"{f} = [{vals}]")
    return "\n".join(lines) + "\n"


def write_csv(path: Path, columns, rows) -> None:
    ints = {"iteration", "start"}
    body = [",".join(columns)]
    for r in rows:
        cells = (str(int(v)) if c in ints else _num(v) for c, v in zip(columns, r, strict=True))
        body.append(",".join(cells))
    atomic_write(path, "\n".join(body) + "\n")


def loss_figure(path: Path, columns, rows, gain_names, base=None) -> None:
    """Loss terms and gains (relative to ``base``, default iteration 0) per iteration, of the
    start best on the latest validation (dotted lines: that start changes)."""
    from matplotlib.figure import Figure

    col = {c: i for i, c in enumerate(columns)}
    it = rows[:, col["iteration"]]
    fig = Figure(figsize=(11, 4.2), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    for t in (*TERMS, "total", "val_total"):
        y = rows[:, col[t]]
        if np.any(y > 0):
            ax1.semilogy(it, np.where(y > 0, y, np.nan), label=t, lw=2 if "total" in t else 1)
    ax1.set(xlabel="iteration", ylabel="loss (best start)", title="loss terms")
    ax1.legend(fontsize=7)
    start = rows[:, col["start"]]
    for ax in (ax1, ax2):
        for x in it[1:][np.diff(start) != 0]:
            ax.axvline(x - 0.5, color="0.6", ls=":", lw=1)
    for j, g in enumerate(gain_names):
        y = rows[:, col[g]]
        ax2.semilogy(it, y / (base[j] if base is not None else y[0]), label=g, lw=1)
    ref = "base (Table 2)" if base is not None else "iteration 0"
    ax2.set(xlabel="iteration", ylabel=f"gain / {ref}", title="gains of the best start")
    if len(gain_names) <= 18:
        ax2.legend(fontsize=6, ncol=2)
    atomic_savefig(path, fig)


def heldout_figure(path: Path, m: dict, summary: dict, names=("tuned", "table2")) -> None:
    from matplotlib.figure import Figure

    w = len(m["windows"]) - 1
    pos = np.sqrt(m["ms"][:, :, w][..., [0, 4, 5]].sum(-1))  # (2, S)
    fig = Figure(figsize=(11, 4.2), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    ax1.boxplot([pos[0], pos[1]], tick_labels=list(names), showmeans=True)
    t0, t1 = summary["window"]
    ti, ci = summary["tracking_improvement"], summary["tracking_improvement_ci"]
    ax1.set(
        ylabel=f"position RMS over [{t0:g}, {t1:g}] s (m)",
        title=f"held-out seeds (n={pos.shape[1]}): improvement {ti:.1%} [{ci[0]:.1%}, {ci[1]:.1%}]",
    )
    ax1.title.set_fontsize(9)
    chat = m["chattering"][:, :, w].mean(1)
    x = np.arange(4)
    ax2.bar(x - 0.2, chat[0], 0.4, label=names[0])
    ax2.bar(x + 0.2, chat[1], 0.4, label=names[1])
    ax2.set_xticks(x, [f"u{i + 1}" for i in range(4)])
    ax2.set(yscale="log", ylabel="chattering index (TV / s)", title="mean chattering per input")
    ax2.legend()
    atomic_savefig(path, fig)
