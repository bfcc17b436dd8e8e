"""Decision variables: the log of chosen gain entries, positive by construction.

A :class:`GainSpace` maps a flat vector ``theta`` (n,) of log-gains to a gains pytree
(``PTCMGains`` / ``CMTCGains``): entry j is ``exp(theta_j)`` at (field, axis) of
:attr:`GainSpace.entries`, every other entry keeps its base value. Box bounds are clipped in
log space (:meth:`GainSpace.clip`); PTCM's ``N`` is capped at 1 (Eq. 19 needs 0 < N <= 1).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxquad.control.params import AXES

__all__ = ["GainSpace", "gain_space"]


class GainSpace(NamedTuple):
    entries: tuple[tuple[str, int], ...]  # (field, axis index) per decision variable
    log_lo: np.ndarray  # (n,) lower bounds of theta (-inf: none)
    log_hi: np.ndarray  # (n,)

    @property
    def names(self) -> tuple[str, ...]:
        """Column names ``field_axis``, e.g. ``lam_z``."""
        return tuple(f"{f}_{AXES[i]}" for f, i in self.entries)

    @property
    def size(self) -> int:
        return len(self.entries)

    def to_log(self, gains) -> np.ndarray:
        """theta (n,) of a gains pytree (float64 NumPy)."""
        return np.array([np.log(float(getattr(gains, f)[i])) for f, i in self.entries])

    def clip(self, theta):
        return jnp.clip(theta, self.log_lo.astype(theta.dtype), self.log_hi.astype(theta.dtype))

    def from_log(self, theta, base):
        """Gains pytree: ``base`` with the chosen entries set to ``exp(clip(theta))``.
        ``theta`` (n,) or (..., n): leading axes become leading axes of every leaf."""
        theta = self.clip(theta)
        if theta.ndim > 1:
            return jax.vmap(lambda t: self.from_log(t, base))(theta)
        out = {}
        for j, (f, i) in enumerate(self.entries):
            leaf = out.get(f, getattr(base, f))
            out[f] = leaf.at[i].set(jnp.exp(theta[j]).astype(leaf.dtype))
        return base._replace(**out)


def gain_space(cfg, base) -> GainSpace:
    """The :class:`GainSpace` of a :class:`~jaxquad.tune.config.TuneConfig` around ``base``:
    each entry within ``box`` x its base value and the field's absolute ``bounds``."""
    entries, lo, hi = [], [], []
    for f, axes in cfg.variables.items():
        idx = range(6) if axes == "all" else [AXES.index(a) for a in axes]
        b = cfg.bounds.get(f, (0.0, np.inf))
        cap = 1.0 if (cfg.controller == "ptcm" and f == "N") else np.inf
        for i in idx:
            g = float(getattr(base, f)[i])
            entries.append((f, i))
            lo.append(np.log(max(b[0], g * cfg.box[0])))
            hi.append(np.log(min(b[1], g * cfg.box[1], cap)))
    return GainSpace(tuple(entries), np.array(lo), np.array(hi))
