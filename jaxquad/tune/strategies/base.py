"""The interface every strategy implements, in the shape of evosax / optax: explicit state
in, new state out, the strategy object itself holds only settings.

``state = s.init()``; each generation ``ask = s.ask(state, progress)`` names the gain sets
to evaluate (log-gains, (P, n)) and whether the gradient of the augmented Lagrangian at
``ask.at`` (default ``ask.thetas[0]``) is wanted (with its multipliers); the driver
evaluates them on that generation's training draws and hands back a :class:`Told`;
``state = s.tell(state, ask, told)``. ``s.favourite(state)`` is the set the strategy would
return now (validated by the driver). States are plain Python / NumPy objects the driver
pickles into its checkpoint: a resumed run continues bit for bit."""

from __future__ import annotations

from typing import NamedTuple, Protocol

import numpy as np

from jaxquad.tune.objective import Assessment

__all__ = ["Ask", "Strategy", "Told"]


class Ask(NamedTuple):
    thetas: np.ndarray  # (P, n) log-gains to evaluate
    grad: bool = False  # also the Lagrangian's gradient (at `at`)
    lam: np.ndarray | None = None  # (4,) its multipliers
    mu: float = 0.0  # its penalty
    at: np.ndarray | None = None  # (n,) where the gradient is wanted (None: thetas[0])


class Told(NamedTuple):
    assessment: Assessment  # per asked set, on this generation's draws
    loss: float | None = None  # with Ask.grad: the Lagrangian there
    g: np.ndarray | None = None  # (4,) its constraint values
    grad: np.ndarray | None = None  # (n,) its gradient


class Strategy(Protocol):
    name: str
    popsize: int  # the most sets one ask returns

    def init(self): ...

    def ask(self, state, progress: float) -> Ask:
        """``progress`` in [0, 1]: the share of the budget spent (the hybrid switches on it)."""
        ...

    def tell(self, state, ask: Ask, told: Told): ...

    def favourite(self, state) -> np.ndarray: ...

    def describe(self, state) -> dict:
        """A few numbers for history.csv (step size, phase)."""
        ...
