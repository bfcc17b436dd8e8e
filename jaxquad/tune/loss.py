"""The tuning loss, term by term, from :func:`jaxquad.evaluate` metrics over one window.

For start k, with means over the S training seeds of window w::

    position  = mean_s sum_{i in z,x,y}       q_i ms_i
    attitude  = mean_s sum_{i in phi,theta,psi} q_i ms_i
    effort    = mean_s sum_j rho_u_j effort_j        (integral of u_j^2 over the window)
    chatter   = mean_s sum_j rho_c_j du_ms_j         (mean squared input increment, smooth)
              + sum_j rho_tv_j max(0, mean_s chattering_j - tv_free_j)
                                                     (the chattering index, TV / duration,
                                                      above an allowance: a soft constraint;
                                                      loss.tv_per_seed: mean_s max(0,
                                                      log(chattering_sj / tv_free_sj)))
    divergence= rho_d mean_s divergence_penalty      (smooth, finite; 1 per s after divergence)
    total     = the sum of the five

Every term is finite with finite gradients, also for lanes that diverge (frozen lanes
contribute nothing but the penalty; :mod:`jaxquad.sim`).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

__all__ = ["TERMS", "CHANNEL_OF_AXIS", "channel_losses", "entry_channels", "loss_terms", "weights"]

TERMS = ("position", "attitude", "effort", "chatter", "divergence")
POS, ATT = np.array([0, 4, 5]), np.array([1, 2, 3])
#: the input channel u1..u4 (0..3) that acts on each axis z, phi, theta, psi, x, y: z by the
#: thrust u1, (phi, y) by the roll torque u2 (y through phi_d of Eq. 10), (theta, x) by u3
CHANNEL_OF_AXIS = (0, 1, 2, 3, 2, 1)


def entry_channels(entries) -> np.ndarray:
    """(n,) the input channel of each (field, axis) decision variable."""
    return np.array([CHANNEL_OF_AXIS[i] for _, i in entries], dtype=np.int32)


def weights(loss_cfg, dtype) -> dict:
    """The loss weights as arrays: ``q`` (6,), ``rho_u``/``rho_c``/``rho_tv``/``tv_free`` (4,),
    ``rho_d``."""
    vec4 = lambda v: jnp.broadcast_to(jnp.asarray(v, dtype), (4,))  # noqa: E731
    return dict(
        q=jnp.asarray(loss_cfg.q, dtype),
        rho_u=vec4(loss_cfg.rho_u),
        rho_c=vec4(loss_cfg.rho_c),
        rho_tv=vec4(loss_cfg.rho_tv),
        tv_free=vec4(loss_cfg.tv_free),
        rho_d=jnp.asarray(loss_cfg.rho_d, dtype),
    )


def _hinge(c, tv_free):
    """(G, 4) the chattering hinge before ``rho_tv``: ``max(0, mean_s c - tv_free)`` for an
    allowance ``tv_free`` (4,) in TV / s; for a per-seed allowance (S, 4)
    (``loss.tv_per_seed``) ``mean_s max(0, log(c_s / tv_free_s))``, the log ratio above the
    allowance seed by seed. ``c`` (G, S, 4): each seed's chattering index."""
    if tv_free.ndim == 1:
        return jnp.maximum(jnp.mean(c, 1) - tv_free, 0.0)
    tiny = jnp.asarray(1e-12, c.dtype)  # a lane frozen at t = 0 has index 0
    log_ratio = jnp.log(jnp.maximum(c, tiny)) - jnp.log(jnp.maximum(tv_free, tiny))
    return jnp.mean(jnp.maximum(log_ratio, 0.0), 1)


def _weighted(metrics: dict, w: dict, window: int) -> dict:
    """The weighted pieces both splits of the loss are sums of: ``wq`` (G, S, 6) and
    ``effort``, ``du`` (G, S, 4) per seed; ``hinge`` (G, 4) and ``divergence`` (G,)."""
    return dict(
        wq=metrics["ms"][:, :, window] * w["q"],
        effort=metrics["effort"][:, :, window] * w["rho_u"],
        du=metrics["du_ms"][:, :, window] * w["rho_c"],
        hinge=w["rho_tv"] * _hinge(metrics["chattering"][:, :, window], w["tv_free"]),
        divergence=w["rho_d"] * jnp.mean(metrics["divergence_penalty"][:, :, window], 1),
    )


def loss_terms(metrics: dict, w: dict, window: int = 0) -> dict:
    """Terms (each shape (G,)) and ``total`` of metrics with leading axes (G, S)."""
    pc = _weighted(metrics, w, window)
    terms = dict(
        position=jnp.mean(jnp.sum(pc["wq"][..., POS], -1), 1),
        attitude=jnp.mean(jnp.sum(pc["wq"][..., ATT], -1), 1),
        effort=jnp.mean(jnp.sum(pc["effort"], -1), 1),
        chatter=jnp.mean(jnp.sum(pc["du"], -1), 1) + jnp.sum(pc["hinge"], -1),
        divergence=pc["divergence"],
    )
    terms["total"] = sum(terms[t] for t in TERMS)
    return terms


def channel_losses(metrics: dict, w: dict, window: int = 0) -> jnp.ndarray:
    """(G, 4): the loss of :func:`loss_terms` split by input channel u1..u4: channel j has
    the weighted mean squares of its axes (:data:`CHANNEL_OF_AXIS`), its own ``rho_c`` and
    ``rho_tv`` terms (``rho_u`` likewise) and a quarter of the divergence term (a set that
    diverges anywhere carries it on every channel). Summed over j, equal to ``total``."""
    pc = _weighted(metrics, w, window)
    wq = jnp.mean(pc["wq"], 1)  # (G, 6)
    onehot = jnp.asarray(np.eye(4)[list(CHANNEL_OF_AXIS)], wq.dtype)  # (6, 4)
    per_input = jnp.mean(pc["effort"], 1) + jnp.mean(pc["du"], 1) + pc["hinge"]
    return wq @ onehot + per_input + pc["divergence"][:, None] / 4
