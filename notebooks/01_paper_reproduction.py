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
# # 01 · Paper reproduction: PTCM vs CMTC on the Section 5 scenario
#
# Nafia et al. (2018), Section 5: a quadrotor with unknown, time-varying mass and inertia,
# disturbed by sinusoids and wind gusts D(t), tracks a rising helix. The proposed
# controller (**PTCM**: interval type-2 adaptive fuzzy systems + an IT2 fuzzy reaching law)
# is compared with **CMTC** (type-1 adaptive fuzzy systems + super-twisting, Eq. 38), both
# with the Table 2 gains.
#
# This notebook runs both controllers on that scenario, draws the paper's figures
# (Figs. 15-28) with the same builders as `jaxquad simulate`, tabulates the metrics, and
# shows where this implementation had to choose something the paper leaves open.
#
# **Size knob.** `JAXQUAD_FAST=1` shortens the run to 3 s (what the test suite executes);
# without it the run is the paper's 80 s (one to two minutes on a 2-core machine).
#
# **Precision.** Everything here stays float32, JAX's default: no global JAX setting is
# changed. The rollout carries the state relative to the reference and uses compensated sums,
# so float32 reproduces float64 to four digits on this scenario (docs/design.md). For
# float64 you would call `jax.config.update("jax_enable_x64", True)` yourself, in a visible
# cell, and load the configuration with `{"sim.dtype": "float64"}`.

# %%
import os

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
from IPython.display import Markdown, display

import jaxquad as jq
from jaxquad.plant import gust_signal
from jaxquad.report.figures import paper_figures
from jaxquad.report.paper import simulate

FAST = os.environ.get("JAXQUAD_FAST") == "1"
DURATION = 3.0 if FAST else 80.0  # s (the paper: 80 s at dt = 1 ms)

# %% [markdown]
# ## Run both controllers
#
# `jq.load_config(None, overrides)` is the paper's configuration (Table 1 plant, Table 2
# gains, the Section 5 disturbances); `simulate` is the library side of `jaxquad simulate`:
# one jitted rollout, metrics per window (the whole run and, past 10 s, the steady part
# 10-T s) and a trajectory sampled at 100 Hz.

# %%
cfg = jq.load_config(None, {"sim.dtype": "float32", "sim.duration": DURATION})
runs = {name: simulate(name, cfg) for name in ("ptcm", "cmtc")}
for name, (m, _) in runs.items():
    print(f"{name}: diverged = {bool(m['diverged'])}")

# %% [markdown]
# ## Tracking errors, PTCM and CMTC on one plot
#
# The position errors `e = X_d - X` of both controllers (paper Figs. 15 and 16 overlaid).
# The first second is the start-up transient from the initial offset X(0).

# %%
fig, axes = plt.subplots(3, 1, figsize=(8, 6), sharex=True)
t0 = min(1.0, DURATION / 3)  # the y-range shows the errors after the start-up transient
for ax, (i, axis) in zip(axes, [(4, "x"), (5, "y"), (0, "z")], strict=True):
    lim = 0.0
    for name, (_, tr) in runs.items():
        ax.plot(tr["t"], 1e3 * tr["e"][:, i], lw=0.8, label=name.upper())
        lim = max(lim, 1.1e3 * np.abs(tr["e"][tr["t"] > t0, i]).max())
    ax.set(ylabel=f"$e_{axis}$ (mm)", xlim=(0, DURATION), ylim=(-lim, lim))
    ax.grid(alpha=0.3)
axes[0].legend(loc="upper right")
axes[0].set_title(f"position errors (y-range: t > {t0:g} s)")
axes[-1].set_xlabel("t (s)")
fig.tight_layout()

# %% [markdown]
# ## The paper's figures
#
# `paper_figures(name, trajectory)` returns the figures `jaxquad simulate` saves, as
# matplotlib `Figure` objects (no pyplot, no backend chosen): position errors (Figs. 15/16),
# position tracking (19/20), the 3-D path (23/24) and the control laws (27/28). The
# attitude figures (17/18, 21/22) and the 3-D path over [0, 4] s (25/26) are in the same
# dictionary.

# %%
figs = {name: paper_figures(name, tr) for name, (_, tr) in runs.items()}
for stem in ("position_errors", "position_tracking", f"path3d_0-{DURATION:g}", "controls"):
    for name in runs:
        display(figs[name][stem])

# %% [markdown]
# ## Metrics
#
# RMS and maximum position errors and the chattering index (total variation of an input
# divided by the window length, N·m/s for u2, u3) over the last window: 10-80 s at full
# size, as in the README. The bar chart puts the RMS errors on a log scale.

# %%
win = tuple(runs["ptcm"][1]["windows"][-1])
w = len(runs["ptcm"][1]["windows"]) - 1
rows = ["| | RMS x | RMS y | RMS z | max x / y / z | chattering u2 | chattering u3 |"]
rows.append("|---|---|---|---|---|---|---|")
for name, (m, _) in runs.items():
    rms, mx, ch = 1e3 * m["rmse"][w], 1e3 * m["max_abs"][w], m["chattering"][w]
    rows.append(
        f"| {name.upper()} | {rms[4]:.3g} mm | {rms[5]:.3g} mm | {rms[0]:.3g} mm "
        f"| {mx[4]:.3g} / {mx[5]:.3g} / {mx[0]:.3g} mm | {ch[1]:.3g} | {ch[2]:.3g} |"
    )
display(Markdown(f"Window {win[0]:g}-{win[1]:g} s\n\n" + "\n".join(rows)))

fig, ax = plt.subplots(figsize=(7, 3))
labels = ["x (m)", "y (m)", "z (m)", r"$\phi$ (rad)", r"$\theta$ (rad)", r"$\psi$ (rad)"]
idx = [4, 5, 0, 1, 2, 3]  # jaxquad's axis order is z, phi, theta, psi, x, y (jq.AXES)
for k, (name, (m, _)) in enumerate(runs.items()):
    ax.bar(np.arange(6) + 0.4 * k - 0.2, m["rmse"][w][idx], width=0.4, label=name.upper())
ax.set_xticks(range(6), labels)
ax.set_yscale("log")
ax.set_ylabel(f"RMS error over [{win[0]:g}, {win[1]:g}] s")
ax.legend()
ax.grid(alpha=0.3, axis="y")
fig.tight_layout()

# %% [markdown]
# At full size this reproduces the paper's conclusion: PTCM tracks x, y to a few millimetres
# with smooth inputs, CMTC's errors are about ten times larger and its inputs chatter
# (README table: RMS x 6.7 vs 38 mm, chattering u2 0.018 vs 0.54).

# %% [markdown]
# ## Where this implementation had to choose
#
# The paper gives the equations and the Table 2 gains, but several things only as figures
# or not at all. docs/design.md has every detail; in short:
#
# | paper | here | why |
# |---|---|---|
# | membership functions only drawn (Figs. 4-14) | three IT2 Gaussians per input at -c, 0, +c, uncertain sigma in [0.5c, 0.7c], inputs clipped to [-2c, 2c]; reaching-system sets scaled to N_i | the outer sets act as shoulders, so no rule base stops firing; scaling to N_i separated the +s and -s rules (x/y RMS from 2.4/1.9 cm to below 1 cm) |
# | D(t) only a curve (Fig. 3) | three sinusoids + four 1-cosine gusts, \|D\| <= 1.4 | D is data (a pytree), so families of disturbances are drawn from seeds (notebook 03) |
# | phi_d', phi_d'' of Eq. 10 not specified | critically damped 2nd-order command filter, 40 rad/s | its state is the attitude reference and its acceleration the feed-forward, no finite differences; lower bandwidths make the attitude loops busier (u3 chattering 0.031 at 40 rad/s, 0.17 at 20) |
# | Eq. 38 super-twisting as printed has no sign(s) on the proportional term | standard super-twisting `-alpha int sign(s) - beta \|s\|^0.5 sign(s)`; `cmtc.st_form = "literal"` keeps the printed form | the printed form diverges (below) |
# | t^r of Eq. 19 "the time s_i reached the vicinity" | latch armed once \|s_i\| > vartheta_i, frozen at the first step back inside (or a sign change); vartheta = N_i / 10 | roll and pitch start with s = 0; a latch that could fire at t = 0 froze their t^r at 0 and switched off u_alpha for the whole run |
#
# Two of these drawn: the D(t) this scenario uses, and the membership functions of one
# input (e5' = the x-velocity error) and of the reaching system of x.

# %%
sc = jq.paper_scenario(jnp.float32)
t = jnp.linspace(0.0, 80.0, 4001)
D = jax.vmap(lambda s: gust_signal(sc.disturbance, s))(t)
_, params, _ = jq.make("ptcm")
fig, (a0, a1, a2) = plt.subplots(1, 3, figsize=(13, 3.2), width_ratios=[2, 1, 1])
a0.plot(t, D, lw=0.9)
for g0, gd in zip(sc.disturbance.gust_t0, sc.disturbance.gust_dur, strict=True):
    a0.axvspan(float(g0), float(g0 + gd), color="tab:orange", alpha=0.2)
a0.set(xlabel="t (s)", ylabel="D(t)", title="D(t): sinusoids + 1-cosine gusts (shaded)")
for ax, sets, rng, label in (
    (a1, params.design.edot, params.design.edot_range, "$\\dot e_5$ (m/s), x axis"),
    (a2, params.design.s, params.design.s_range, "$s_5$, x-axis reaching system"),
):
    r = float(rng[4])
    xs = jnp.linspace(-1.3 * r, 1.3 * r, 401)
    one = jax.tree.map(lambda a: a[4], sets)  # the three sets of the x axis
    lo, up = jax.vmap(jq.fuzzy.it2_gaussian, in_axes=(0, None))(jnp.clip(xs, -r, r), one)
    for j, c in enumerate(("tab:blue", "tab:green", "tab:red")):
        ax.fill_between(xs, lo[:, j], up[:, j], color=c, alpha=0.35)
        ax.plot(xs, up[:, j], color=c, lw=0.8)
    ax.axvspan(-1.3 * r, -r, color="0.9")
    ax.axvspan(r, 1.3 * r, color="0.9")
    ax.set(xlabel=label, ylabel="membership", title="IT2 sets (grey: clipped)")
for ax in (a0, a1, a2):
    ax.grid(alpha=0.3)
fig.tight_layout()

# %% [markdown]
# ### The super-twisting sign
#
# CMTC with the printed Eq. 38 (`cmtc.st_form = "literal"`) against the standard
# super-twisting term this implementation uses by default. At full size the printed form
# diverges after about 23 s; the rollout flags the divergence and freezes the run.

# %%
literal = jq.load_config(
    None, {"sim.dtype": "float32", "sim.duration": DURATION, "cmtc.st_form": "literal"}
)
m_lit, tr_lit = simulate("cmtc", literal)
fig, ax = plt.subplots(figsize=(8, 3))
for label, tr in (("standard (default)", runs["cmtc"][1]), ("literal Eq. 38", tr_lit)):
    ax.plot(tr["t"], np.hypot(tr["e"][:, 4], tr["e"][:, 5]), lw=0.9, label=label)
if bool(m_lit["diverged"]):
    ax.axvline(float(m_lit["t_diverged"]), color="red", ls=":", label="diverged")
ax.set_yscale("log")
ax.set(xlabel="t (s)", ylabel="horizontal error $|(e_x, e_y)|$ (m)", title="CMTC")
ax.legend()
ax.grid(alpha=0.3)
fig.tight_layout()
print("literal CMTC diverged:", bool(m_lit["diverged"]), "at t =", float(m_lit["t_diverged"]))

# %% [markdown]
# The same run from the command line: `jaxquad simulate --controller both --out out/demo`
# writes all fourteen figures and `metrics.json`; `--config FILE.toml` changes any of the
# choices above (docs/configuration.md). Next: notebook 02 tunes the gains, notebook 03
# asks how robust these numbers are over a family of disturbances.
