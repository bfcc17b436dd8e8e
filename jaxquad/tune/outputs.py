"""Files of ``jaxquad tune``: gains.toml, history.csv, timings.csv, heldout.json and the
figures (``matplotlib.figure.Figure``, no pyplot). Every file is written atomically
(temporary file in the same folder, then ``os.replace``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxquad.control.params import AXES
from jaxquad.jobs.files import atomic_savefig, atomic_write, write_json
from jaxquad.jobs.record import to_toml

__all__ = [
    "atomic_write",
    "gains_toml",
    "heldout_figure",
    "progress_figure",
    "write_csv",
    "write_table",
    "write_json",
]


def _num(x: float) -> str:
    return repr(float(x))


def gains_toml(controller: str, gains, header: str = "", design: dict | None = None) -> str:
    """A ``[ptcm]`` / ``[cmtc]`` fragment with every gain field (``jaxquad simulate --config``),
    and a ``[design]`` table with ``design`` (the fields the gains were tuned with that
    differ from the defaults; none: no table)."""
    lines = [f"# {line}" for line in header.splitlines()] + [f"[{controller}]"]
    for f in gains._fields:
        # shortest repr that round-trips in the gains' own dtype (float32: 0.0011, not 0.00109999)
        leaf = np.asarray(getattr(gains, f))
        vals = ", ".join(np.format_float_positional(v, unique=True, trim="0") for v in leaf)
        lines.append(f"{f} = [{vals}]")
    return "\n".join(lines) + "\n" + (to_toml({"design": design}) if design else "")


def write_csv(path: Path, columns, rows) -> None:
    """CSV of ``rows`` (sequences in the order of ``columns``): integers as integers, other
    numbers by their shortest round-trip repr, strings quoted when they hold a comma."""
    body = [",".join(columns)]
    for r in rows:
        cells = []
        for v in r:
            if isinstance(v, str):
                cells.append(f'"{v}"' if "," in v or '"' in v else v)
            elif isinstance(v, bool | np.bool_ | int | np.integer):
                cells.append(str(int(v)))
            else:
                cells.append(_num(v))
        body.append(",".join(cells))
    atomic_write(path, "\n".join(body) + "\n")


def write_table(path: Path, columns, rows, table: str, flags=()) -> None:
    """``path`` (a ``.csv``: :func:`write_csv`) and the same table as Parquet beside it
    (``.parquet``, :func:`jaxquad.tables.write_parquet`: the CSV's column names; integers
    int64, the columns named in ``flags`` (0/1 in the CSV) bool, labels string, other
    numbers float64), ``jaxquad.table`` = ``table`` in its metadata."""
    from jaxquad.tables import write_parquet

    write_csv(path, columns, rows)
    data = {}
    for i, c in enumerate(columns):
        v = np.asarray([r[i] for r in rows]) if rows else np.zeros(0)
        data[c] = v.astype(bool) if c in flags else v
    write_parquet(Path(path).with_suffix(".parquet"), data, {"jaxquad.table": table})


def progress_figure(
    path: Path, history: list, validated: list, space, base, limit, picked: int = -1,
    walk: float = 1.0,
) -> None:  # fmt: skip
    """What a run did and what bound it: the training risk per generation and every
    validated set's (filled: feasible, open: a limit failed, x: failed the screen,
    star: the pick); each constrained input's
    validation chattering ratio against its limit; the favourite's gains / base, one panel
    per field with its axes labelled."""
    from matplotlib.figure import Figure

    fields = list(dict.fromkeys(f for f, _ in space.entries))
    ncol = max(2, -(-len(fields) // 2))
    fig = Figure(figsize=(4 * ncol, 8.4), layout="constrained")
    grid = fig.add_gridspec(3, ncol)
    ax1 = fig.add_subplot(grid[0, : ncol // 2 or 1])
    ax2 = fig.add_subplot(grid[0, ncol // 2 or 1 :])
    gen = np.array([h["generation"] for h in history]) + 1
    ax1.plot(
        gen, [h["best_f"] for h in history], lw=0.8, color="0.5", label="training (best feasible)"
    )
    if validated:
        vg = np.array([v["generation"] for v in validated])
        vf = np.array([v["f"] for v in validated])
        ok = np.array([v["feasible"] for v in validated])
        ax1.plot(vg[ok], vf[ok], "o", color="C0", label="validation, feasible")
        ax1.plot(vg[~ok], vf[~ok], "o", mfc="none", color="C3", label="validation, a limit fails")
        scr = np.array([("screen" in v) and not v["screen"]["passed"] for v in validated])
        if scr.any():
            ax1.plot(vg[scr], vf[scr], "x", color="k", ms=8, label="failed the screen")
        if picked >= 0:
            label = "the pick" if walk == 1 else f"the pick (walked back to t = {walk:g})"
            ax1.plot(vg[picked], vf[picked], "*", color="gold", mec="k", ms=14, label=label)
        for j, (u, lim) in enumerate(limit.items()):
            r = np.array([v[f"ratio_{u}"] for v in validated])
            ax2.plot(vg, r, "o-", ms=3, lw=0.6, color=f"C{j}", label=f"{u} seed-mean ratio")
            ax2.axhline(lim, color=f"C{j}", ls=":", lw=1)
    ax1.set(xlabel="generation", ylabel="log risk of position ms", title="objective")
    ax1.legend(fontsize=7)
    ax2.set(
        xlabel="generation",
        ylabel="chattering index / base's",
        title="validation: chattering vs limit (dotted)",
    )
    ax2.legend(fontsize=7)
    th = np.array([h["theta"] for h in history])
    for k, f in enumerate(fields):
        ax = fig.add_subplot(grid[1 + k // ncol, k % ncol])
        for j, (ff, i) in enumerate(space.entries):
            if ff == f:
                ax.semilogy(gen, np.exp(th[:, j] - base[j]), lw=1, label=AXES[i])
        ax.axhline(1, color="0.6", lw=0.6)
        ax.set(xlabel="generation", ylabel=f"{f} / base", title=f)
        ax.legend(fontsize=6, ncol=3)
    atomic_savefig(path, fig)


def heldout_figure(path: Path, evals: dict, summary: dict, mission: str | None = None) -> None:
    """Per-seed position RMS of tuned vs Table 2 at each amplitude scale (box plots, with
    the improvement and its interval), and the seed-mean chattering per input (nominal);
    ``mission``: the test mission's label, in the titles."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4.2), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    data, labels = [], []
    for s, (tuned, base) in evals.items():
        for name, d in (("tuned", tuned), ("Table 2", base)):
            data.append(1e3 * np.sqrt(d["ms"][:, 0][:, [0, 4, 5]].sum(-1)))
            labels.append(f"{name}\nx{s:g}")
    ax1.boxplot(data, tick_labels=labels, showmeans=True)
    t0, t1 = summary["window"]
    ti, ci = summary["tracking_improvement"], summary["tracking_improvement_ci"]
    ax1.set(
        yscale="log",
        ylabel=f"position RMS over [{t0:g}, {t1:g}] s (mm)",
        title=f"{'' if mission is None else f'mission {mission}, '}test seeds "
        f"(n={summary['n_seeds']}), nominal: {ti:.1%} [{ci[0]:.1%}, {ci[1]:.1%}]",
    )
    ax1.tick_params(axis="x", labelsize=7)
    ax1.title.set_fontsize(9)
    tuned, base = evals[min(evals)]
    chat = np.stack([tuned["chattering"][:, 0].mean(0), base["chattering"][:, 0].mean(0)])
    x = np.arange(4)
    ax2.bar(x - 0.2, chat[0], 0.4, label="tuned")
    ax2.bar(x + 0.2, chat[1], 0.4, label="Table 2")
    ax2.set_xticks(x, [f"u{i + 1}" for i in range(4)])
    ax2.set(yscale="log", ylabel="chattering index (TV / s)", title="seed-mean chattering, nominal")
    ax2.legend()
    atomic_savefig(path, fig)
