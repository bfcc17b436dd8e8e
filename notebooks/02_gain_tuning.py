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
# # 02 · Gain tuning: better tracking, no more chattering
#
# Table 2's gains were chosen by hand. Here we tune the sliding slopes λ and the
# adaptation rates γ of PTCM (and λ, γ_f and the super-twisting gains α, β of CMTC) as an
# engineer would state the problem: track better over a family of disturbed scenarios,
# without more input chattering than Table 2 and without ever diverging. Both controllers
# get the same strategy (CMA-ES) and the same budget; we look at what the search
# validated, at the tuned gains, and at tuned vs Table 2 gains on seeds no decision used.
#
# `jaxquad.tune.tune(cfg)` is the whole workflow of `jaxquad tune CONFIG.toml --out DIR`
# (docs/tuning.md); with no output directory it writes nothing and returns everything.
#
# **Size knob.** `JAXQUAD_FAST=1` (the test suite) runs 8 small CMA-ES generations on
# 0.4-s rollouts with a handful of seeds (for PTCM the suite's own
# `sweeps/tune_smoke.toml`, whose compiled programs the suite shares): it checks that the
# notebook runs, the numbers mean nothing. The full size is the problem of
# `sweeps/tune_lambda_gamma.toml` / `sweeps/tune_cmtc.toml` (20-s training rollouts,
# validation and 64 test seeds over 80 s) on a 5-minute budget per controller instead of
# 10, compilation and the test evaluation included.
#
# Everything is float32 (the tuner's default): no global JAX setting is changed.

# %%
import os

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

import jaxquad as jq
import jaxquad.tune as jt
from jaxquad.plotting import log_axis

FAST = os.environ.get("JAXQUAD_FAST") == "1"

# %% [markdown]
# ## The tuning problem
#
# For a gain set, each draw s (a seed of the disturbance family: gusts, turbulence, mass
# and inertia variations, possibly with the amplitudes scaled up) gives the position mean
# square `e_s = ms_z + ms_x + ms_y` over a window of the rollout. The problem
# (`[objective]`) is
#
# * **minimise** a risk of the `e_s` (`risk = "mean"`, or `"cvar"` / `"quantile"`),
# * **subject to** the seed-mean chattering index (TV / s) of u2..u4 at most
#   `(1 + tolerance)` x Table 2's on the same draws (2 %), no stressed draw above
#   `max_seed_ratio` (3x) Table 2's index seed by seed, and no divergence.
#
# Feasibility comes first (every feasible set ranks before every infeasible one), so no
# penalty weight has to be tuned. The decision variables are the log-gains of the chosen
# entries (`variables`), so gains stay positive.
#
# **Splits.** Every generation trains on *fresh* draws (`train.seeds`, every other one
# stressed x1.2). Every `validation.every` generations the strategy's favourite and the
# generation's best feasible set are scored on *fixed* validation seeds over the full 80 s
# (nominal and x1.2). The feasible validated sets, best first, then go through a screen
# that checks every constraint again on more validation seeds, which the pick was not
# chosen on (`validation.screen_seeds` at x1.2: no divergence, no per-seed chattering
# ratio above `max_seed_ratio`; `validation.screen_nominal` of them nominal: the seed-mean
# limit); the first that passes is the result (Table 2 if none does). The test seeds (`heldout`, nominal, x1.2 and x1.5)
# are evaluated only after the pick and never enter a decision.
#
# **Methods** (`method`): `"cmaes"` (the default), `"gradient"` (optax steps on an
# augmented Lagrangian, through the differentiable closed loop), `"random"` (Sobol points in
# a box around Table 2) and `"hybrid"` (CMA-ES, then the gradient refines). The budget is
# wall clock (`"5m"`) or a number of generations (`"8g"`, the same result on every machine).

# %%
BUDGET = "5m"
if FAST:  # the smoke configuration of the test suite (lam and three gamma_mu): seconds
    ptcm_cfg = jt.load_tune_config("../sweeps/tune_smoke.toml")
    smoke_cmtc = {"controller": "cmtc", "variables": {"lam": "all"}}
    cmtc_cfg = jt.load_tune_config("../sweeps/tune_smoke.toml", smoke_cmtc)
else:  # the recipes of sweeps/, with the same shorter budget for both controllers
    ptcm_cfg = jt.load_tune_config("../sweeps/tune_lambda_gamma.toml", {"budget": BUDGET})
    cmtc_cfg = jt.load_tune_config("../sweeps/tune_cmtc.toml", {"budget": BUDGET})

configs = {"ptcm": ptcm_cfg, "cmtc": cmtc_cfg}
for name, cfg in configs.items():
    n = sum(6 if axes == "all" else len(axes) for axes in cfg.variables.values())
    print(
        f"{name.upper()}: {n} log-gains ({', '.join(cfg.variables)}), {cfg.method}, budget "
        f"{cfg.budget}; {cfg.train.seeds} draws x {cfg.train.duration:g} s per generation, "
        f"validation {cfg.validation.seeds} seeds x {cfg.validation.duration:g} s every "
        f"{cfg.validation.every}, test {cfg.heldout.seeds} seeds"
    )

# %% [markdown]
# ## Tune
#
# `progress(generation, total, info)` is called once per generation (`total` is `None`
# with a wall-clock budget; `info` holds the best validated position RMS so far, the
# seconds left and the number of feasible sets in the generation's population).


# %%
def progress(gen, total, info):
    if gen == 1 or gen % 10 == 0 or gen == total:
        left = "" if info["left"] is None else f", {max(0.0, info['left']):.0f} s left"
        print(
            f"  generation {gen}: {info['feasible']} feasible in the population, best "
            f"validated position RMS {1e3 * info['val']:.3f} mm{left}"
        )


outcomes = {}
for name, cfg in configs.items():
    print(name.upper())
    out = outcomes[name] = jt.tune(cfg, progress=progress)
    r = out.result
    if r.picked >= 0:
        v = r.validated[r.picked]
        pick = f"picked generation {v['generation']} ({v['source']})"
    else:
        pick = "no validated set was feasible and passed the screen: Table 2"
    secs = ", ".join(f"{k} {t:.0f} s" for k, t in r.timings.items())
    print(f"  {r.generations} generations ({r.stopped}), {len(r.validated)} validated, {pick}")
    print(f"  {secs}")

# %% [markdown]
# ## What the search validated
#
# `result.validated` has one entry per validated set (`validation.csv` of the command
# line): its generation, its source (the strategy's favourite or the generation's best),
# the validation position RMS, the seed-mean chattering ratio to Table 2 per input, whether
# it is feasible and, if not, which limit failed by how much (`fails`), and for the sets
# that reached the robustness screen its verdict (`screen`). Filled markers are feasible,
# open ones fail a limit, a black cross failed the screen; the star is the pick. Right:
# the ratios of the constrained inputs against their limit.


# %%
def readable_scale(ax, values, which="y"):
    """Log scale only where the finite positive values span more than a decade, with
    labelled ticks (``jaxquad.plotting.log_axis``); otherwise linear, every tick labelled."""
    log_axis(ax, values, which)


fig, axes = plt.subplots(2, 2, figsize=(12, 7.5))
for row, (name, out) in zip(axes, outcomes.items(), strict=True):
    cfg, r = configs[name], out.result
    val = r.validated
    gen = np.array([v["generation"] for v in val])
    rms = 1e3 * np.array([v["rms"] for v in val])
    ok = np.array([v["feasible"] for v in val], bool)
    fav = np.array([v["source"] == "favourite" for v in val], bool)
    for src, marker in (("favourite", "o"), ("best of generation", "s")):
        for sel, fill, color, what in ((ok, None, "C0", "feasible"), (~ok, "none", "C3", "fails")):
            sel = sel & (fav if src == "favourite" else ~fav)
            if sel.any():
                row[0].plot(
                    gen[sel], rms[sel], marker, mfc=fill, color=color, label=f"{src}, {what}"
                )
    screened_out = np.array([not v.get("screen", {}).get("passed", True) for v in val], bool)
    if screened_out.any():
        row[0].plot(gen[screened_out], rms[screened_out], "kx", ms=9, label="failed the screen")
    if r.picked >= 0:
        row[0].plot(gen[r.picked], rms[r.picked], "*", ms=14, color="gold", mec="k", label="pick")
    readable_scale(row[0], rms)
    row[0].set(
        xlabel="generation",
        ylabel="validation position RMS, nominal (mm)",
        title=f"{name.upper()}: validated sets",
    )
    row[0].legend(fontsize=7)
    limit = 1 + cfg.objective.tolerance
    ratios = []
    for u in cfg.objective.constrained:
        j = int(u[1]) - 1
        ratio = np.array([v[f"ratio_u{j + 1}"] for v in val])
        ratios.append(ratio)
        row[1].plot(gen[ok], ratio[ok], "o", color=f"C{j}", label=u)
        row[1].plot(gen[~ok], ratio[~ok], "o", mfc="none", color=f"C{j}")
    row[1].axhline(limit, color="k", ls="--", lw=1, label=f"limit {limit:g}")
    readable_scale(row[1], np.concatenate([*ratios, [limit]]))
    row[1].set(
        xlabel="generation",
        ylabel="chattering index / Table 2's (seed mean)",
        title=f"{name.upper()}: validation chattering (open: a limit fails)",
    )
    row[1].legend(fontsize=7, ncol=2)
for ax in axes.flat:
    ax.grid(alpha=0.3)
    ax.xaxis.set_major_locator(plt.MaxNLocator(integer=True))
fig.tight_layout()
for name, out in outcomes.items():
    val = out.result.validated
    fails = [v["fails"] for v in val if not v["feasible"]]
    print(f"{name.upper()}: {len(fails)} of {len(val)} validated sets infeasible")
    for f in fails[:3]:
        print(f"  e.g. {f}")
    for v in val:
        if "screen" in v:
            sc = v["screen"]
            worst = max(sc["worst"][j] for j in configs[name].constrained_inputs)
            print(
                f"  screen, generation {v['generation']} ({v['source']}): "
                f"{'passed' if sc['passed'] else 'failed'}, {sc['diverged']} diverged, "
                f"worst per-seed chattering ratio {worst:.2f} {sc['fails']}"
            )

# %% [markdown]
# `result.history` has one entry per generation (`history.csv`): on that generation's
# fresh training draws, the number of feasible sets in the population, the best feasible
# position RMS, and the strategy's own numbers (CMA-ES: its step size σ in log-gain units).
# Training draws change every generation, so the curve is noisy; decisions are made on
# validation.

# %%
fig, axes = plt.subplots(1, 3, figsize=(14, 3.8))
for name, out in outcomes.items():
    h = out.result.history
    g = np.array([x["generation"] for x in h]) + 1
    axes[0].plot(g, [x["feasible"] for x in h], ".-", label=name.upper())
    axes[1].plot(g, [1e3 * x["best_rms"] for x in h], ".-", label=name.upper())
    if h and "sigma" in h[0]:
        axes[2].plot(g, [x["sigma"] for x in h], ".-", label=name.upper())
axes[0].set(xlabel="generation", ylabel="feasible sets in the population")
axes[1].set(xlabel="generation", ylabel="best feasible position RMS, training (mm)")
axes[2].set(xlabel="generation", ylabel="CMA-ES step size σ (log-gain)")
readable_scale(axes[1], [1e3 * x["best_rms"] for o in outcomes.values() for x in o.result.history])
for ax in axes:
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.xaxis.set_major_locator(plt.MaxNLocator(integer=True))
fig.suptitle("training draws, per generation")
fig.tight_layout()

# %% [markdown]
# ## The tuned gains
#
# `gains` and `base` are the controller's gain NamedTuples (`jaxquad tune --out DIR`
# writes the tuned ones as `gains.toml`, which `jaxquad simulate --config` and the sweeps
# accept). Below, tuned / Table 2 per gain field and axis; grey entries were not tuned.

# %%
fig, axes = plt.subplots(1, 2, figsize=(12, 3.6), layout="constrained")
for ax, (name, out) in zip(axes, outcomes.items(), strict=True):
    entries = out.problem.space.entries
    fields = list(dict.fromkeys(f for f, _ in entries))
    ratio = np.full((len(fields), 6), np.nan)
    for f, i in entries:
        ratio[fields.index(f), i] = float(getattr(out.gains, f)[i]) / float(getattr(out.base, f)[i])
    lr = np.log2(ratio)
    lim = max(1.0, float(np.ceil(np.nanmax(np.abs(lr)))))
    cmap = plt.colormaps["coolwarm"]
    cmap.set_bad("0.85")
    im = ax.imshow(np.ma.masked_invalid(lr), cmap=cmap, vmin=-lim, vmax=lim, aspect="auto")
    for (i, j), x in np.ndenumerate(ratio):
        ax.text(j, i, "-" if np.isnan(x) else f"{x:.2g}", ha="center", va="center", fontsize=8)
    ax.set_xticks(range(6), jq.AXES)
    ax.set_yticks(range(len(fields)), fields)
    ax.set(xlabel="axis", ylabel="gain field", title=f"{name.upper()}: tuned / Table 2")
    fig.colorbar(im, ax=ax, label="log2(tuned / Table 2)")

# %% [markdown]
# ## Tuned vs Table 2 on the test seeds
#
# `heldout` is the summary (`heldout.json`): the tracking improvement
# `1 - RMS_tuned / RMS_table2` of the position RMS (over the seeds) with a paired-bootstrap
# confidence interval, the chattering ratios (seed means, tuned / Table 2) and the
# diverged counts, nominal at the top level and per stress scale under `stressed`.
# `heldout_metrics` holds the per-seed metrics behind it, `{scale: (tuned, table2)}`. Each
# dot below is one test seed: below the diagonal the tuned gains track better.


# %%
def position_rms(m):
    """Per-seed position RMS (S,) in mm over the test window (axes z, x, y of jq.AXES)."""
    return 1e3 * np.sqrt(m["ms"][:, 0][:, [0, 4, 5]].sum(-1))


def section(out, scale):
    """The heldout.json section of one amplitude scale."""
    return out.heldout if scale == 1.0 else out.heldout["stressed"][f"x{scale:g}"]


scales = list(outcomes["ptcm"].heldout_metrics)
fig, axes = plt.subplots(2, len(scales), figsize=(4.6 * len(scales), 8.6), squeeze=False)
for row, (name, out) in zip(axes, outcomes.items(), strict=True):
    for ax, s in zip(row, scales, strict=True):
        pair = out.heldout_metrics[s]
        tuned, base = (position_rms(m) for m in pair)
        bad = pair[0]["diverged"].astype(bool) | pair[1]["diverged"].astype(bool)
        bad |= ~np.isfinite(tuned) | ~np.isfinite(base)
        both = np.concatenate([tuned[~bad], base[~bad]]) if (~bad).any() else np.ones(1)
        lim = [0.95 * both.min(), 1.05 * both.max()]
        ax.plot(base[~bad], tuned[~bad], "o", ms=4, label="test seed")
        if bad.any():  # shown at the edge of the axes
            ax.plot(
                np.clip(np.nan_to_num(base[bad], posinf=lim[1]), *lim),
                np.clip(np.nan_to_num(tuned[bad], posinf=lim[1]), *lim),
                "x", color="C3", label=f"{int(bad.sum())} diverged (either), clipped",
            )  # fmt: skip
            ax.legend(fontsize=7)
        ax.plot(lim, lim, "k--", lw=0.8)
        readable_scale(ax, lim, "x")
        readable_scale(ax, lim, "y")
        ax.set(xlim=lim, ylim=lim)
        ax.set_aspect("equal", adjustable="box")
        sec = section(out, s)
        ti, ci = sec["tracking_improvement"], sec["tracking_improvement_ci"]
        ax.set(
            xlabel="Table 2: position RMS (mm)",
            ylabel="tuned: position RMS (mm)",
            title=f"{name.upper()}, amplitudes x{s:g}: {ti:.1%} [{ci[0]:.1%}, {ci[1]:.1%}]",
        )
        ax.title.set_fontsize(10)
        ax.grid(alpha=0.3)
fig.tight_layout()

head = ("", "improvement [CI]", "RMS tuned/T2 (mm)", "chattering u1..u4", "diverged tuned/T2")
print(f"{head[0]:14} {head[1]:^26} {head[2]:^17}  {head[3]:^23}  {head[4]}")
for name, out in outcomes.items():
    for s in scales:
        sec = section(out, s)
        ti, ci = sec["tracking_improvement"], sec["tracking_improvement_ci"]
        pr, dv = sec["position_rms"], sec["diverged"]
        ch = " ".join(f"{sec['chattering_ratio'][f'u{j + 1}']:.3f}" for j in range(4))
        print(
            f"{name.upper():5} {'nominal' if s == 1.0 else f'x{s:g}':8} "
            f"{ti:>7.1%} [{ci[0]:>7.1%}, {ci[1]:>7.1%}] "
            f"{1e3 * pr['tuned']:>8.3f}/{1e3 * pr['table2']:<8.3f}  {ch}  "
            f"{dv['tuned']}/{dv['table2']}"
        )

# %% [markdown]
# ## Tuned PTCM vs tuned CMTC
#
# Both tunings had the same strategy, the same budget and the same test seeds, so the four
# variants can be compared seed by seed: the empirical distribution (ECDF) of the nominal
# position RMS over the test seeds.

# %%
fig, ax = plt.subplots(figsize=(7, 4))
values = []
for name, out in outcomes.items():
    styles = (("tuned", "-"), ("Table 2", ":"))
    for m, (label, ls) in zip(out.heldout_metrics[1.0], styles, strict=True):
        v = np.sort(position_rms(m))
        v = v[np.isfinite(v)]
        values.append(v)
        frac = np.arange(len(v) + 1) / len(v)  # the ECDF from 0 to 1
        ax.step(np.r_[v[0], v], frac, ls, where="post", label=f"{name.upper()} {label}")
readable_scale(ax, np.concatenate(values), "x")
t0, t1 = outcomes["ptcm"].heldout["window"]
ax.set(
    xlabel=f"position RMS over [{t0:g}, {t1:g}] s (mm)",
    ylabel="fraction of test seeds",
    title="test seeds, nominal: ECDF of the position RMS",
)
ax.grid(alpha=0.3, which="both")
ax.legend()
fig.tight_layout()

# %% [markdown]
# ## Missions: tune on lemniscates, test on the helix and on waypoints
#
# Gains are only as good as the missions they were tuned on. `[reference]` in a tune
# config sets the training mission (here a family of lemniscates, a size and a period
# drawn per seed), and `[heldout.missions.<label>]` more test missions
# (`sweeps/tune_lemniscate.toml`: the paper's helix and random waypoint paths). Then we fly
# Table 2, the PTCM gains tuned above on the helix and the gains tuned on lemniscates on
# each mission, on the same test seeds, with `jq.evaluate`.

# %%
if FAST:
    lem_cfg = jt.load_tune_config(
        "../sweeps/tune_smoke.toml",
        {
            "budget": "2g",
            "reference": jt.load_tune_config("../sweeps/tune_lemniscate.toml").reference,
            "heldout": {**ptcm_cfg.heldout.model_dump(), "missions": {"helix": {"kind": "helix"}}},
        },
    )
else:
    lem_cfg = jt.load_tune_config("../sweeps/tune_lemniscate.toml", {"budget": BUDGET})
lem = jt.tune(lem_cfg)
test_missions = {"lemniscate": lem_cfg.reference, **(lem_cfg.heldout.missions or {})}
for label, sec in [("lemniscate", lem.heldout), *lem.heldout.get("missions", {}).items()]:
    ci = sec["tracking_improvement_ci"]
    print(
        f"tuned on lemniscates, tested on {label}: improvement {sec['tracking_improvement']:.3f} "
        f"[{ci[0]:.3f}, {ci[1]:.3f}], chattering u2/u3/u4 "
        + "/".join(f"{sec['chattering_ratio'][u]:.3f}" for u in ("u2", "u3", "u4"))
    )

# %%
h = lem_cfg.heldout
seeds = jnp.arange(h.seed_start, h.seed_start + h.seeds)
sim = jq.SimConfig(dt=lem_cfg.train.dt, duration=h.duration, windows=(tuple(h.window),))
ctrl, params, _ = jq.make("ptcm")
sets = {
    "Table 2": params.gains,
    "tuned on helix": outcomes["ptcm"].gains,
    "tuned on lemniscates": lem.gains,
}
stacked = jax.tree.map(lambda *g: jnp.stack(g), *sets.values())
rows = {}
for label, ref in test_missions.items():
    scenario = jq.load_config(None, {"reference": ref, "sim.dtype": "float32"}).scenario()
    m = jq.evaluate(ctrl, params, scenario, seeds, stacked, cfg=sim)
    ms = np.asarray(m.ms[:, :, 0][..., [0, 4, 5]], np.float64).sum(-1)  # (sets, seeds)
    ch = np.nanmean(np.asarray(m.chattering[:, :, 0], np.float64), 1)  # (sets, 4) seed means
    dv = np.asarray(m.diverged).sum(1)
    rows[label] = (1e3 * np.sqrt(np.nanmean(ms, 1)), ch[:, 1:3] / ch[0, 1:3], dv)
print(f"{'mission':<12}" + "".join(f"{n:>32}" for n in sets))
for label, (rms, ratio, dv) in rows.items():
    cells = [
        f"{r:7.2f} mm u2/u3 {a:.2f}/{b:.2f} d{d}"
        for r, (a, b), d in zip(rms, ratio, dv, strict=True)
    ]
    print(f"{label:<12}" + "".join(f"{c:>32}" for c in cells))

# %% [markdown]
# Each cell is the position RMS over the test window (root of the seed-mean square), the
# seed-mean chattering of u2 / u3 against Table 2's on the same mission, and the number
# of diverged seeds. Gains tuned on one mission and tested on another show how far a
# tuning generalises; at the fast size of the test suite the numbers mean nothing.

# %% [markdown]
# Reading the result: the constraints are what keep the tuner honest, since better
# tracking is easy to buy with more input activity. A set that fails a limit on validation
# is never picked, whatever its RMS, and `fails` says which limit it broke. The improvement
# is a measurement on test seeds with its interval, not a guarantee; the stressed sections
# (x1.2, x1.5) show whether it holds beyond the training amplitudes.
#
# From the command line, the same with checkpoints, `--resume` and all the outputs
# (`gains.toml`, `history.csv`, `validation.csv`, `heldout.json`, figures):
#
# ```sh
# jaxquad tune --controller ptcm --out out/tune_ptcm               # the default problem, 80g
# jaxquad tune sweeps/tune_cmtc.toml --out out/tune_cmtc            # CMTC, same problem
# jaxquad simulate --config out/tune_ptcm/gains.toml --out out/paper_tuned
# ```
