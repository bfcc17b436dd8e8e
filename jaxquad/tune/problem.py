"""The tuning problem: controller, base gains, family, training rollout, loss, as jitted
functions of the log-gains ``theta`` (K, n) of K starts (one compiled program, K x S lanes)."""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

import jaxquad as jq
from jaxquad.tune.loss import channel_losses, loss_terms, weights
from jaxquad.tune.params import GainSpace, gain_space

__all__ = [
    "Problem",
    "base_chattering",
    "chattering_allowance",
    "make_problem",
    "objective",
    "search_problem",
    "with_loss",
]


class Problem(NamedTuple):
    controller: object
    params: object  # gains (the base, Table 2 unless base_config) + design
    scenario: object
    space: GainSpace
    family: jq.DisturbanceFamily
    sim: jq.SimConfig  # training rollout (one window: the loss window)
    weights: dict
    dtype: object
    val_sim: jq.SimConfig  # validation rollout (forward only)
    tv_relative: bool = False  # tv_free is a ratio to the base gains' chattering index
    tv_per_seed: bool = False  # ... on each seed: the allowance is (S, 4), the hinge per seed


def make_problem(cfg) -> Problem:
    """Build the :class:`Problem` of a :class:`~jaxquad.tune.config.TuneConfig`."""
    if cfg.dtype == "float64" and not jax.config.jax_enable_x64:
        jax.config.update("jax_enable_x64", True)  # entry-point choice, before any array
    ctrl, params, scenario = jq.make(cfg.controller, config=cfg.base_config, dtype=cfg.dtype)
    t = cfg.train
    n = int(round(t.duration / t.dt))
    block = t.remat_block if t.remat_block is not None else max(1, int(math.sqrt(n)))
    sim = jq.SimConfig(
        dt=t.dt,
        duration=t.duration,
        windows=(cfg.train_window,),
        remat=True,
        remat_block=block if 1 < block < n else 0,
    )
    dtype = jnp.float64 if cfg.dtype == "float64" else jnp.float32
    val_sim = jq.SimConfig(
        dt=t.dt, duration=cfg.validation_duration, windows=(cfg.validation_window,)
    )
    space, family = gain_space(cfg, params.gains), cfg.disturbance_family()
    problem = Problem(ctrl, params, scenario, space, family, sim, None, dtype, val_sim)
    return with_loss(problem, cfg.loss)


def with_loss(problem: Problem, loss_cfg) -> Problem:
    """``problem`` with the weights and chattering-hinge flags of a ``[loss]`` section."""
    w = weights(loss_cfg, problem.dtype)
    return problem._replace(
        weights=w, tv_relative=loss_cfg.tv_relative, tv_per_seed=loss_cfg.tv_per_seed
    )


def search_problem(cfg, problem: Problem) -> Problem:
    """``problem`` with the loss of ``random.loss`` (the loss random search ranks its sets
    by), or ``problem`` itself when that is not set."""
    return problem if cfg.random.loss is None else with_loss(problem, cfg.random.loss)


def base_chattering(problem: Problem, params, scenario, seeds, sim=None, per_seed=False):
    """(4,) the base gains' seed-mean chattering index of u1..u4 on ``seeds`` over the first
    window of ``sim`` (default the training rollout); forward only, no gradient.
    ``per_seed``: the index of each seed instead, (S, 4)."""
    base = jax.tree.map(lambda a: a[None], params.gains)
    m0 = jq.evaluate(
        problem.controller, params, scenario, seeds, base, family=problem.family,
        cfg=problem.sim if sim is None else sim,
    )  # fmt: skip
    c = jax.lax.stop_gradient(m0["chattering"][0, :, 0])
    return c if per_seed else jnp.mean(c, 0)


def chattering_allowance(problem: Problem, params, scenario, seeds, sim=None):
    """(4,) the chattering index allowed per input before ``rho_tv`` applies: ``tv_free``,
    or with ``problem.tv_relative`` ``tv_free`` x :func:`base_chattering` on ``seeds`` (one
    forward rollout of the base gains); with ``problem.tv_per_seed`` that per seed, (S, 4)
    (:func:`~jaxquad.tune.loss.loss_terms` then applies the hinge seed by seed)."""
    tv_free = problem.weights["tv_free"]
    if not problem.tv_relative:
        return tv_free
    return tv_free * base_chattering(
        problem, params, scenario, seeds, sim, per_seed=problem.tv_per_seed
    )


def objective(
    problem: Problem, params, scenario, theta, seeds, channels=False, sim=None, tv_free=None
):
    """``(sum_k total_k, terms)``: the loss terms (each (K,)) of the K starts ``theta``
    (K, n) on the training ``seeds`` (S,); differentiable in ``theta``. ``channels``: also
    ``terms["channels"]`` (K, 4), the loss split by input channel
    (:func:`~jaxquad.tune.loss.channel_losses`). ``sim``: another rollout than
    ``problem.sim`` (validation). ``tv_free``: :func:`chattering_allowance` of these seeds
    when the caller already has it (computed here otherwise)."""
    sim = problem.sim if sim is None else sim
    if tv_free is None:
        tv_free = chattering_allowance(problem, params, scenario, seeds, sim)
    gains = problem.space.from_log(theta, params.gains)
    m = jq.evaluate(
        problem.controller, params, scenario, seeds, gains, family=problem.family, cfg=sim
    )
    w = dict(problem.weights, tv_free=tv_free)
    terms = loss_terms(m, w)
    terms["diverged"] = jnp.sum(m["diverged"], 1)
    terms["chattering_seed"] = m["chattering"][:, :, 0]  # (K, S, 4) each seed's index
    if channels:
        terms["channels"] = channel_losses(m, w)
    return jnp.sum(terms["total"]), terms
