# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 02 · Gain tuning: gradient descent through the closed loop
#
# Table 2's gains were chosen by hand. Every rollout in jaxquad is a differentiable JAX
# function, so the gains can be tuned by gradient descent *through* the simulation: the
# loss is the tracking error over a family of disturbed scenarios, its gradient with
# respect to the log-gains comes from `jax.value_and_grad` of the whole closed loop, and
# optax takes the steps. Here we tune the sliding slopes λ and the adaptation rates γ of
# PTCM (and λ, γ_f and the super-twisting gains of CMTC), look at the loss and the gains
# along the way, and compare tuned and Table 2 gains on seeds the tuner never saw.
#
# `jaxquad.tune.tune(cfg)` is the whole workflow of `jaxquad tune CONFIG.toml --out DIR`
# (docs/tuning.md); with no `out` it writes nothing and returns everything.
#
# **Size knob.** `JAXQUAD_FAST=1` (the test suite) runs a few iterations on 0.3-s rollouts
# with a handful of seeds (for PTCM the suite's own `sweeps/tune_smoke.toml`, whose
# compiled programs the suite shares): it checks that the notebook runs, the numbers mean
# nothing. The
# full size (a 63-set random search with per-channel composition, then 8 Adam iterations
# of 2 starts on 10-s training rollouts, each with a per-channel line search; 32 held-out
# seeds of 80 s) takes several minutes per controller on a 2-core machine, a good part of
# it compiling the gradient of the closed loop once.
#
# Everything is float32 (the tuner's default): no global JAX setting is changed.

# %%
import os

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.ticker import NullFormatter

import jaxquad as jq
import jaxquad.tune as jt

FAST = os.environ.get("JAXQUAD_FAST") == "1"

# %% [markdown]
# ## The tuning problem
#
# A configuration is a plain dictionary (the same keys as a `jaxquad tune` TOML file,
# docs/tuning.md):
#
# * `variables`: the gain fields to tune, all six axes or a list of them. Decision
#   variables are the log-gains, so gains stay positive.
# * `starts`: several starts are tuned at once, start 0 from Table 2, the others from
#   randomly perturbed gains (`init = "perturb"`) or from the best sets of a random search
#   (`init = "random"`, the full-size setting: gradient steps alone move slowly on this
#   landscape, random search finds good basins, the gradient refines them), each with its
#   own learning rate; each iteration is one compiled `value_and_grad` over starts x seeds.
# * `optimizer.line_search`: the Adam update is tried at several multipliers (forward
#   only, same seeds) and, with `per_channel`, each input channel's gains move by the
#   multiplier best for that channel's part of the loss.
# * `train`: each iteration draws fresh seeds of the disturbance family (gusts,
#   turbulence, mass and inertia variations) and rolls out `duration` seconds; the loss is
#   the weighted mean-square error over `window` plus a chattering penalty (`rho_tv`: the
#   chattering index of u2..u4 above Table 2's on the same seeds, `tv_relative`) and a
#   smooth divergence penalty (`rho_d`).
# * `validation`: every few iterations each start is scored on fixed validation seeds;
#   the best validated iterate is the result.
# * `heldout`: tuned and starting gains are then compared on other seeds, over the full
#   80-s horizon.

# %%
if FAST:
    size = dict(
        starts={"count": 2, "perturb": [0.5, 2.0], "learning_rates": [0.05, 0.1]},
        optimizer={"iterations": 3, "learning_rate": 0.05, "checkpoint_every": 100},
        train={"duration": 0.3, "window": [0.1, 0.3], "seeds": 2, "remat_block": 0},
        validation={"seeds": 2, "every": 2},
        heldout={"seeds": 4, "duration": 0.5, "window": [0.2, 0.5], "chunk": 4},
    )
else:  # the recipe of sweeps/tune_lambda_gamma.toml on a smaller budget (10-s rollouts)
    size = dict(
        starts={"count": 2, "table2": False, "init": "random"},
        random={"samples": 63, "box": [0.25, 4.0], "chunk": 16, "compose": True},
        optimizer={
            "iterations": 8,
            "learning_rate": 0.05,
            "line_search": [0.0, 0.5, 1.0, 2.0, 4.0],
            "per_channel": True,
        },
        train={"duration": 10.0, "window": [5.0, 10.0], "seeds": 8},
        validation={"seeds": 8, "every": 4},
        heldout={"seeds": 32, "duration": 80.0, "window": [10.0, 80.0], "chunk": 16},
    )
common = dict(
    dtype="float32",
    seed=0,
    loss={
        "q": [1.0, 0.1, 0.1, 0.1, 1.0, 1.0],
        "rho_tv": [0.0, 5e-2, 5e-2, 5e-2],
        "tv_free": [0.0, 1.0, 1.0, 1.0],
        "tv_relative": True,
        "rho_d": 1.0,
    },
    **size,
)
ptcm_cfg = jt.parse_tune_config(
    dict(
        controller="ptcm",
        variables={f: "all" for f in ("lam", "gamma_f", "gamma_eta", "gamma_alpha", "gamma_mu")},
        bounds={"lam": [0.5, 500.0]},
        **common,
    )
)
if FAST:  # the smoke configuration of the test suite (lam and three gamma_mu): seconds
    ptcm_cfg = jt.load_tune_config("../sweeps/tune_smoke.toml")
cmtc_cfg = jt.parse_tune_config(
    dict(
        controller="cmtc",
        variables={"lam": "all", "gamma_f": "all", "alpha": "all", "beta": "all"},
        bounds={"lam": [0.5, 500.0]},
        **common,
    )
)
print(f"PTCM: {len(jt.gain_space(ptcm_cfg, jq.ptcm_gains()).names)} log-gains")

# %% [markdown]
# ## Tune
#
# `progress(iteration, n, loss, validation loss)` is called once per iteration.


# %%
def progress(it, n, loss, val):
    if it == 0 or (it + 1) % 5 == 0 or it + 1 == n:
        print(f"  iteration {it + 1}/{n}: training loss {loss:.4g}, validation {val:.4g}")


outcomes = {}
for name, cfg in (("ptcm", ptcm_cfg), ("cmtc", cmtc_cfg)):
    print(name.upper())
    outcomes[name] = jt.tune(cfg, progress=progress)
    secs = dict(outcomes[name].result.timings)
    print(f"  compile {secs[-1]:.0f} s, held-out {outcomes[name].heldout['seconds']:.0f} s")

# %% [markdown]
# ## Loss curve and gain trajectories
#
# `result.columns` / `result.rows` are the history (`history.csv` of the command line):
# per iteration, the loss terms of the best start on that iteration's training seeds, the
# validation loss, and the gains of that start. The right panel shows each gain relative to
# Table 2 (a jump: another start became the best on validation).

# %%
fig, axes = plt.subplots(2, 2, figsize=(12, 7))
for row, (name, out) in zip(axes, outcomes.items(), strict=True):
    col = {c: i for i, c in enumerate(out.result.columns)}
    h = out.result.rows
    it = h[:, col["iteration"]]
    for term in ("total", "position", "attitude", "chatter", "val_total"):
        y = h[:, col[term]]
        if np.any(y > 0):
            lw = 2 if "total" in term else 1
            row[0].semilogy(it, np.where(y > 0, y, np.nan), lw=lw, marker=".", label=term)
    row[0].set(xlabel="iteration", ylabel="loss", title=f"{name.upper()}: loss (best start)")
    row[0].legend(fontsize=8)
    fields = list(dict.fromkeys(n.rsplit("_", 1)[0] for n in out.problem.space.names))
    for k, field in enumerate(fields):  # one colour per gain field, one line per axis
        for j, g in enumerate(n for n in out.problem.space.names if n.rsplit("_", 1)[0] == field):
            y = h[:, col[g]] / float(getattr(out.base, field)[jq.AXES.index(g.rsplit("_", 1)[1])])
            row[1].plot(it, y, color=f"C{k}", lw=1, label=field if j == 0 else None)
    row[1].set_yscale("log")
    row[1].set(xlabel="iteration", ylabel="gain / Table 2")
    row[1].set_title(f"{name.upper()}: the tuned gains (one line per axis)")
    row[1].legend(fontsize=8)
for ax in axes.flat:
    ax.grid(alpha=0.3)
    ax.xaxis.set_major_locator(plt.MaxNLocator(integer=True))
fig.tight_layout()

# %% [markdown]
# The result: the best validated iterate, as ratios to Table 2 per field and axis
# (`gains` and `base` are the controller's gain NamedTuples; `jaxquad tune --out DIR`
# writes them as `gains.toml`, which `jaxquad simulate --config` and the sweeps accept).

# %%
fig, axes = plt.subplots(1, 2, figsize=(12, 3.2))
for ax, (name, out) in zip(axes, outcomes.items(), strict=True):
    fields = list(dict.fromkeys(n.rsplit("_", 1)[0] for n in out.problem.space.names))
    ratio = np.array([np.asarray(getattr(out.gains, f)) / getattr(out.base, f) for f in fields])
    im = ax.imshow(np.log2(ratio), cmap="coolwarm", vmin=-2, vmax=2, aspect="auto")
    for (i, j), r in np.ndenumerate(ratio):
        ax.text(j, i, f"{r:.2g}", ha="center", va="center", fontsize=8)
    ax.set_xticks(range(6), jq.AXES)
    ax.set_yticks(range(len(fields)), fields)
    ax.set_title(f"{name.upper()}: tuned / Table 2")
cbar = fig.colorbar(im, ax=axes, label="log2(tuned / Table 2)")

# %% [markdown]
# ## Tuned vs Table 2 on held-out seeds
#
# `heldout` is the summary (`heldout.json`): the tracking improvement
# `1 - RMS_tuned / RMS_table2` of the position RMS with a paired-bootstrap confidence
# interval; `heldout_metrics` holds the per-seed metrics `(2, seeds, windows, ...)` of the
# tuned (index 0) and Table 2 (index 1) gains. Each dot below is one held-out seed: below
# the diagonal the tuned gains track better.


# %%
def position_rms(m):
    """Per-seed position RMS (2, S) over the held-out tracking window (the last one)."""
    ms = m["ms"][:, :, -1]
    return np.sqrt(ms[..., 0] + ms[..., 4] + ms[..., 5])  # axes z, x, y of jq.AXES


fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
for ax, (name, out) in zip(axes[:2], outcomes.items(), strict=True):
    pos = 1e3 * position_rms(out.heldout_metrics)
    lim = [0.95 * pos.min(), 1.05 * pos.max()]
    ax.plot(pos[1], pos[0], "o", ms=4)
    ax.plot(lim, lim, "k--", lw=0.8)
    ax.set(xlim=lim, ylim=lim, aspect="equal")
    ti, ci = out.heldout["tracking_improvement"], out.heldout["tracking_improvement_ci"]
    ax.set(
        xlabel="Table 2: position RMS (mm)",
        ylabel="tuned: position RMS (mm)",
        title=f"{name.upper()}: improvement {ti:.1%} [{ci[0]:.1%}, {ci[1]:.1%}]",
    )
    ax.title.set_fontsize(10)
    ax.grid(alpha=0.3)
x = np.arange(4)
for k, (name, out) in enumerate(outcomes.items()):
    ratio = [out.heldout["chattering_ratio"][f"u{i + 1}"] for i in range(4)]
    axes[2].bar(x + 0.4 * k - 0.2, ratio, 0.4, label=name.upper())
axes[2].axhline(1.0, color="k", lw=0.8)
axes[2].set_xticks(x, [f"u{i + 1}" for i in range(4)])
axes[2].set(ylabel="chattering: tuned / Table 2", title="input chattering (held-out mean)")
axes[2].legend()
fig.tight_layout()
for name, out in outcomes.items():
    print(name, "diverged on held-out seeds:", out.heldout["diverged"])

# %% [markdown]
# ## Tuned PTCM vs tuned CMTC
#
# Both tunings used the same budget and the same held-out seeds, so the four variants can
# be compared seed by seed: the empirical distribution (ECDF) of the position RMS over the
# held-out seeds.

# %%
fig, ax = plt.subplots(figsize=(7, 4))
for name, out in outcomes.items():
    pos = 1e3 * position_rms(out.heldout_metrics)
    for g, (label, ls) in enumerate((("tuned", "-"), ("Table 2", ":"))):
        v = np.sort(pos[g])
        ax.step(
            v, np.arange(1, len(v) + 1) / len(v), ls, where="post", label=f"{name.upper()} {label}"
        )
t0, t1 = outcomes["ptcm"].heldout["window"]
ax.set_xscale("log")
ax.xaxis.set_minor_formatter(NullFormatter())
ax.set(
    xlabel=f"position RMS over [{t0:g}, {t1:g}] s (mm)",
    ylabel="fraction of seeds",
    title="held-out seeds: ECDF of the position RMS",
)
ax.grid(alpha=0.3, which="both")
ax.legend()
fig.tight_layout()

# %% [markdown]
# Reading the result: the tuner buys tracking with input activity unless the loss says
# otherwise (`rho_c` on squared input increments, `rho_tv` / `tv_free` on the chattering
# index itself, a soft constraint). The full recipe, `sweeps/tune_lambda_gamma.toml`
# (a 2 x 191-set composed random search, then 10 line-searched Adam iterations on 20-s
# rollouts, validation on 80 s, 64 held-out seeds), and what it gives against a random
# search of the same wall time are in docs/tuning.md, "Measured". Tuning is no guarantee,
# which is why the result is the best *validated* iterate and the held-out seeds are
# separate.
#
# From the command line, the same with checkpoints, resume and all the outputs:
#
# ```sh
# jaxquad tune sweeps/tune_lambda_gamma.toml --out out/tune_lg     # PTCM
# jaxquad tune sweeps/tune_cmtc.toml --out out/tune_cmtc           # CMTC
# jaxquad simulate --config out/tune_lg/gains.toml --out out/paper_tuned
# ```
