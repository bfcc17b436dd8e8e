"""Plotting helpers shared by the figures of every command and the notebooks (matplotlib
objects only: no pyplot, no backend selected).

:func:`log_axis` puts an axis on a log scale where its values span more than a decade and
keeps it readable when they span little: the major ticks (powers of ten) are labelled as
plain numbers (``0.01``, not ``10^-2``), and where fewer than two of them fall inside the
data, the minor ticks at 2, 3 and 5 times a power of ten are labelled too (2, 3, 5 and 7
under 0.6 decades), so an axis from 3 to 9 mm still reads ``3, 5, 7``.
"""

from __future__ import annotations

import math

import numpy as np
from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

__all__ = ["log_axis", "number"]


def number(x: float, _pos=None) -> str:
    """A tick label: ``%g`` (``0.005``, ``20``, ``1e-05``)."""
    return f"{x:g}"


def log_axis(ax, values, which: str = "x", *, force: bool = False) -> bool:
    """Log-scale axis ``which`` (``"x"`` or ``"y"``) of ``ax`` where the finite positive
    ``values`` span more than a decade (with ``force``: more than a factor 3), with tick
    labels whatever the span (module docstring). Returns whether the axis is now
    logarithmic; otherwise the axis is left as it is (linear, every tick labelled)."""
    v = np.asarray(values, np.float64).ravel()
    v = v[np.isfinite(v) & (v > 0)]
    if v.size == 0:
        return False
    lo, hi = v.min(), v.max()
    span = math.log10(hi / lo)  # decades
    if span < (math.log10(3) if force else 1.0):  # forced: still linear under a factor 3
        return False
    getattr(ax, f"set_{which}scale")("log")
    axis = ax.xaxis if which == "x" else ax.yaxis
    majors = math.floor(math.log10(hi) + 1e-12) - math.ceil(math.log10(lo) - 1e-12) + 1
    axis.set_major_locator(LogLocator(base=10))
    axis.set_major_formatter(FuncFormatter(number))
    if majors >= 2:
        axis.set_minor_formatter(NullFormatter())
        return True
    subs = (2.0, 3.0, 5.0) if span > 0.6 else (2.0, 3.0, 5.0, 7.0)
    axis.set_minor_locator(LogLocator(base=10, subs=subs))
    axis.set_minor_formatter(FuncFormatter(number))
    return True
