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
# # 03 · Monte Carlo robustness over the disturbance family
#
# The paper shows one disturbance realisation. How do PTCM and CMTC fare over *many*?
# `jq.DisturbanceFamily` draws, from an integer seed, a whole disturbed scenario: Dryden-
# like turbulence and four 1-cosine gusts in D(t), the d1/d4 sinusoids, and the mass and
# inertia variations (docs/api.md). Seed k always gives the same scenario, whatever batch
# it runs in, so every number below is reproducible run by run.
#
# This notebook: distributions (ECDFs) of the tracking error and chattering over seeds,
# error envelopes over time, the worst seeds and what hit them, a λ_x x λ_y heat map, a
# stress curve over the gust amplitude, and how to scale the same study out to more
# devices, machines and processes.
#
# **Size knob.** `JAXQUAD_FAST=1` (the test suite) uses 2-s rollouts and 8 seeds; the
# full size is 20-s rollouts, 512 Monte Carlo seeds per controller, a 5 x 5 λ grid x 32
# seeds and 6 gust amplitudes x 128 seeds per controller. Float32 throughout: no global
# JAX setting is changed.

# %%
import os

import jax
import matplotlib.pyplot as plt
import numpy as np
from IPython.display import display

import jaxquad as jq
import jaxquad.sweep as js
from jaxquad.plant import gust_signal
from jaxquad.plotting import log_axis

FAST = os.environ.get("JAXQUAD_FAST") == "1"
T = 2.0 if FAST else 20.0  # s, rollout length
N_MC = 8 if FAST else 512  # Monte Carlo seeds per controller
N_ENV = 4 if FAST else 32  # seeds whose trajectories make the envelopes
LAM = [2.5, 5.0, 10.0] if FAST else [1.25, 2.5, 5.0, 10.0, 20.0]  # lambda_x, lambda_y grid
N_LAM = 8 if FAST else 32  # seeds per lambda cell
N_STRESS = 8 if FAST else 128  # seeds per gust amplitude
LANES = 8 if FAST else 512  # runs per block: one compiled program for the MC and lambda runs

# the gusts are stratified over the horizon: four slots of T/4, gusts of 5-20 % of T
family = jq.DisturbanceFamily(horizon=T, gust_dur=(0.05 * T, 0.2 * T))
cfg = jq.SimConfig(duration=T, windows=((0.0, T), (T / 2, T)))
steady = f"{T / 2:g}-{T:g}"  # the metric columns' window label: the second half
controllers = {name: jq.make(name)[:2] for name in ("ptcm", "cmtc")}
print(jax.devices())

# %% [markdown]
# ## Monte Carlo: one batch per controller
#
# `jq.batch.run` evaluates every (seed, gain set) pair in blocks of `lanes` closed loops
# that run as one vectorised rollout, and returns a table with one row per pair: the
# seed, the gains, and every metric per window (`rmse_x@10-20`, `chattering_u2@10-20`,
# `diverged`, ...). A run that diverges is flagged and frozen; it never disturbs the
# others.

# %%
mc = {}
for name, (ctrl, params) in controllers.items():
    mc[name] = jq.batch.run(
        ctrl,
        params,
        None,
        range(N_MC),
        family=family,
        cfg=cfg,
        lanes=LANES,
        chunk_size=LANES,
        progress=False,
    )
    info = mc[name].info
    print(
        f"{name}: {len(mc[name])} runs, {mc[name]['diverged'].sum()} diverged, "
        f"compile {info['compile_s']:.1f} s, {info['env_steps_per_s']:.3g} env-steps/s"
    )


def position_rms(res, window=steady):
    """Per-run position RMS over a window: sqrt(ms_x + ms_y + ms_z)."""
    return np.sqrt(sum(res[f"ms_{a}@{window}"] for a in ("x", "y", "z")))


# %% [markdown]
# ## Distributions over seeds
#
# Empirical CDFs over the seeds, steady window (second half of the run). Read off
# medians and tails directly: the curve at 0.5 is the median seed, at 0.95 the 95th
# percentile.


# %%
def ecdf(ax, values, label):
    v = np.sort(values[np.isfinite(values)])
    ax.step(v, np.arange(1, len(v) + 1) / len(v), where="post", label=label)
    shown.setdefault(ax, []).append(v)


shown = {}  # the values of each axes, for its scale


fig, axes = plt.subplots(1, 3, figsize=(14, 3.8))
for name, res in mc.items():
    ok = ~res["diverged"]
    ecdf(axes[0], 1e3 * position_rms(res)[ok], name.upper())
    ecdf(axes[1], 1e3 * res[f"max_abs_x@{steady}"][ok], name.upper())
    ecdf(axes[2], res[f"chattering_u2@{steady}"][ok], f"{name.upper()} u2")
    ecdf(axes[2], res[f"chattering_u3@{steady}"][ok], f"{name.upper()} u3")
labels = ["position RMS (mm)", "max |e_x| (mm)", "chattering index (N m / s)"]
for ax, label in zip(axes, labels, strict=True):
    # log, with labelled ticks even where the values span less than a decade
    log_axis(ax, np.concatenate(shown[ax]), "x", force=True)
    ax.set(xlabel=f"{label}, [{T / 2:g}, {T:g}] s", ylabel="fraction of seeds")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
div = ", ".join(f"{n.upper()} {r['diverged'].sum()}" for n, r in mc.items())
fig.suptitle(f"{N_MC} seeds of the disturbance family per controller; diverged: {div}")
fig.tight_layout()

# %% [markdown]
# ## Error envelopes
#
# Full trajectories for a subset of seeds: `jq.batch.trajectories` re-runs them one by
# one with the same arithmetic as their batch lane (one compiled program per controller,
# reused for any seed). The band is the 5-95 % range over those seeds at each time, the
# line the median.

# %%
tcfg = cfg._replace(decimate=20)  # a sample every 20 ms
traj = {
    name: jq.batch.trajectories(ctrl, params, range(N_ENV), family=family, cfg=tcfg)
    for name, (ctrl, params) in controllers.items()
}
fig, axes = plt.subplots(1, 3, figsize=(14, 3.6), sharex=True)
for ax, (i, axis) in zip(axes, [(4, "x"), (5, "y"), (0, "z")], strict=True):
    floor = np.inf
    for name, tr in traj.items():
        err = 1e3 * np.abs(tr["e"][:, :, i])
        lo, med, hi = np.percentile(err, [5, 50, 95], axis=0)
        (line,) = ax.plot(tr["t"][0], med, lw=1, label=f"{name.upper()} median")
        ax.fill_between(tr["t"][0], lo, hi, color=line.get_color(), alpha=0.25, label="5-95 %")
        floor = min(floor, 0.3 * med.min())
    ax.set(xlabel="t (s)", ylabel=f"$|e_{axis}|$ (mm)", yscale="log", ylim=(floor, None))
    ax.grid(alpha=0.3, which="both")
axes[0].legend(fontsize=8)
fig.suptitle(f"tracking-error envelopes over {N_ENV} seeds")
fig.tight_layout()

# %% [markdown]
# ## Worst cases
#
# The three seeds with the largest steady position RMS (diverged runs first), for each
# controller: their horizontal error against the median seed of the envelope above, and
# the D(t) each one drew (`jq.family.sample_scenario` gives the scenario of a seed).

# %%
base = jq.paper_scenario()
fig, axes = plt.subplots(2, 2, figsize=(13, 6), sharex=True)
for row, (name, res) in zip(axes, mc.items(), strict=True):
    ctrl, params = controllers[name]
    score = np.where(res["diverged"], np.inf, position_rms(res))
    worst = res["seed"][np.argsort(-score)[:3]]
    tw = jq.batch.trajectories(ctrl, params, worst, family=family, cfg=tcfg)
    med = np.median(np.hypot(traj[name]["e"][:, :, 4], traj[name]["e"][:, :, 5]), axis=0)
    row[0].plot(tw["t"][0], 1e3 * med, "k", lw=1.5, label="median seed")
    for k, seed in enumerate(worst):
        e = np.hypot(tw["e"][k, :, 4], tw["e"][k, :, 5])
        gone = " (diverged: frozen)" if res["diverged"][res["seed"] == seed].any() else ""
        row[0].plot(tw["t"][k], 1e3 * e, lw=1, label=f"seed {seed}{gone}")
        sc = jq.family.sample_scenario(jax.random.key(int(seed)), base, family)
        D = jax.vmap(lambda s, sc=sc: gust_signal(sc.disturbance, s))(tw["t"][k])
        row[1].plot(tw["t"][k], D, lw=1, label=f"seed {seed}")
    row[0].set(ylabel="$|(e_x, e_y)|$ (mm)", yscale="log", title=f"{name.upper()}: worst seeds")
    row[1].set(ylabel="D(t)", title="the D(t) they drew")
    for ax in row:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
for ax in axes[-1]:
    ax.set_xlabel("t (s)")
fig.tight_layout()

# %% [markdown]
# ## λ sweep: a heat map
#
# Nine or twenty-five gain sets of PTCM, λ_x x λ_y around Table 2's (5, 5), each on the
# same seeds. `jq.grid_gains` builds the gain sets; gains are traced inputs of the compiled
# program, and the batch shape (`lanes`, `chunk_size`) is the Monte Carlo run's, so this
# reuses its program: no new compilation (`jq.batch.cache_info()` counts them).

# %%
ctrl, params = controllers["ptcm"]
before = jq.batch.cache_info()["compiles"]
grid = jq.grid_gains(params.gains, {"lam_x": LAM, "lam_y": LAM})
lam = jq.batch.run(
    ctrl,
    params,
    grid,
    range(N_LAM),
    family=family,
    cfg=cfg,
    lanes=LANES,
    chunk_size=LANES,
    progress=False,
)
print("new compilations:", jq.batch.cache_info()["compiles"] - before)
summ = lam.summary([f"rmse_x@{steady}"])
n = len(LAM)
z = summ[f"rmse_x@{steady}:mean"].reshape(n, n)  # gain sets: lam_x outermost
div = summ["diverged_frac"].reshape(n, n)
fig, ax = plt.subplots(figsize=(6, 4.8))
cmap = plt.get_cmap("viridis").with_extremes(bad="0.55")  # grey: every seed diverged
im = ax.imshow(np.log10(1e3 * np.where(np.isfinite(z), z, np.nan)), origin="lower", cmap=cmap)
fig.colorbar(im, ax=ax, label=f"log10 mean RMS $e_x$ (mm), [{T / 2:g}, {T:g}] s")
for (i, j), d in np.ndenumerate(div):
    txt = f"{1e3 * z[i, j]:.3g}" if np.isfinite(z[i, j]) else "all"
    if d > 0:
        txt += f"\n{d:.0%} div"
    ax.text(
        j,
        i,
        txt,
        ha="center",
        va="center",
        fontsize=8,
        color="w",
        fontweight="bold" if d > 0 else "normal",
    )
ax.set_xticks(range(n), [f"{v:g}" for v in LAM])
ax.set_yticks(range(n), [f"{v:g}" for v in LAM])
ax.set(xlabel="λ_y", ylabel="λ_x", title=f"PTCM: {N_LAM} seeds per cell (Table 2: 5, 5)")
ax.text(
    0.0,
    -0.2,
    "cells: mean over the healthy seeds; 'div': the fraction that diverged",
    transform=ax.transAxes,
    fontsize=8,
)
fig.tight_layout()

# %% [markdown]
# ## Stress: where does each controller break?
#
# The gust peaks |A_j| ~ U(0.2, 0.6) are scaled by 1x to 8x for both controllers, the same
# seeds at each scale. The disturbance amplitudes are traced too (only the family's
# structure is compiled in), so this is the sweep library's job: `jaxquad.sweep.sweep`
# runs a sweep configuration (the keys of a `jaxquad sweep` TOML file, docs/sweeps.md) in
# this process and returns the per-run table, the summary (divergence rate with its Wilson
# interval, mean / median / p95 / max per metric) and the standard figure.

# %%
stress_cfg, stress_base = js.parse_sweep_config(
    {
        "controllers": ["ptcm", "cmtc"],
        "seeds": {"start": 0, "count": N_STRESS},
        "sim": {"duration": T, "windows": [[0.0, T], [T / 2, T]]},
        "family": {"horizon": T, "gust_dur": [0.05 * T, 0.2 * T]},
        "parameters": [
            {
                "name": "family.gust_amp",
                "mode": "scale",
                "grid": {"start": 1.0, "stop": 8.0, "num": 3 if FAST else 6, "log": True},
            }
        ],
        "plot": {"metric": "rmse_x"},
    }
)
stress = js.sweep(stress_cfg, stress_base)
display(stress.figure)

# %%
s = stress.summary
for name in ("ptcm", "cmtc"):
    sel = s["controller"] == name
    frac = ", ".join(
        f"{a:.3g}x: {d:.0%}"
        for a, d in zip(s["family.gust_amp"][sel], s["diverged_frac"][sel], strict=True)
    )
    print(f"{name} divergence rate by gust scale: {frac}")

# %% [markdown]
# At full size (measured with 1024 seeds, 2-core CPU): PTCM's steady position RMS is
# 5-18 mm on every seed and none diverges; CMTC's spans 13-200 mm with about 0.2 %
# divergences, and its u2 chatters about 5x more, u3 about 2x. PTCM diverges on most
# seeds once λ_x reaches 10 or λ_y 20 (Table 2: 5, 5), so its slopes are near the edge of
# the stable region. Under stronger gusts CMTC breaks first: about 2 % of the seeds
# diverge at 2.3x the gust amplitudes, 18 % at 3.5x, 57 % at 5.3x and 95 % at 8x, while
# PTCM stays at 1 % or less up to 8x.

# %% [markdown]
# ## Scaling it out
#
# Everything above is one process on one device. The same study grows in three ways,
# none of which changes a number (no operation mixes runs, so a pair's result is the same
# whatever batch, chunk, device or process computes it; tested bit for bit).
#
# **Devices.** `jq.batch.run` spreads each chunk over `jax.devices()` (or `devices=` a
# count or a list). On a GPU machine that is every GPU; on a CPU, one host device per core
# is 1.7x faster on 2 cores, but it must be set before JAX starts:
#
# ```sh
# XLA_FLAGS=--xla_force_host_platform_device_count=2 jupyter lab   # or python script.py
# jaxquad bench --devices 1,2                                      # measures both
# ```
#
# **Shards.** A sweep configuration saved as TOML (the dictionary above, e.g.
# `sweeps/sweep_disturbance_stress.toml`) runs in independent pieces, on as many machines
# as you like, then merges into exactly the unsharded tables:
#
# ```sh
# for i in 0 1 2 3; do
#   jaxquad sweep sweeps/sweep_disturbance_stress.toml --out out/stress/shard_$i --shard $i/4 &
# done; wait
# jaxquad merge out/stress/shard_* --out out/stress/all
# ```
#
# (a SLURM array job: `--shard $SLURM_ARRAY_TASK_ID/$N`; a shard that died reruns with
# `--resume`). `jaxquad.sweep.sweep(cfg, base, out="DIR")` writes the same directory as
# the command, so a study started here can be resumed or merged from the command line.
#
# **Processes (jax.distributed).** One sweep over several processes, e.g. one per GPU or
# per node, sharing one output directory on a shared filesystem:
#
# ```sh
# jaxquad sweep S.toml --out out/s --coordinator node0:12345 --num-processes 2 --process-id 0 &
# jaxquad sweep S.toml --out out/s --coordinator node0:12345 --num-processes 2 --process-id 1
# ```
#
# Process 0 waits for every chunk and writes the outputs (docs/sweeps.md, "Scale-out").
#
# **The command-line version of this notebook** is `jaxquad report` (the Monte Carlo HTML
# report, in progress): the same family, ECDFs and worst cases, written to a self-contained
# page.
