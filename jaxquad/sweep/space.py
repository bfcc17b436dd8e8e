"""Swept parameters: dotted names -> targets, and the points of the sweep (P, D).

Names (``mode = "set"`` replaces the value, ``"scale"`` multiplies the base):

* ``gains.<field>`` (all six axes) or ``gains.<field>.<axis>`` (axis in :data:`jaxquad.AXES`);
  the field must be a gain of every swept controller;
* ``design.<field>[.<axis>]``: ``edot_scale``, ``s_scale`` (six axes), ``att_scale`` (phi,
  theta), ``sigma_lo``, ``sigma_hi``, ``filter_omega``, ``filter_zeta`` (the ``[design]``
  section of a simulate config: membership spreads and the command filter);
* ``family.<field>`` (:data:`jaxquad.plant.family.RANGE_FIELDS`); a ``(low, high)`` pair set
  to ``v`` becomes ``(v, v)``, scaled both ends scale, ``family.<field>.low|high`` is one end;
* ``plant.<field>``: the true plant's ``m, Ix, Iy, Iz, kx, ky, kz, g`` (the controller's
  nominal model, e.g. ``theta_g0 = 1/m``, keeps the base values: a model mismatch);
* ``reference.<key>``: a number of the base's ``[reference]`` table (``period``, ``a``,
  ``radius``, ``speed``, ``center.x``, ...; :func:`jaxquad.config.reference.numeric_keys`);
  in a family (``family = true``) a range set to ``v`` becomes ``(v, v)``, scaled both
  ends scale, ``reference.<key>.low|high`` is one end. Each point's table is validated and
  built on the host (:func:`jaxquad.sweep.sets.point_sets`);
* ``reference`` with ``tables``: whole ``[reference]`` tables, one point each (its value
  is the table's index): missions of any kinds in one program (padded to common shapes),
  or families of one kind and structure.

Points: Cartesian product of every parameter's ``values`` or ``grid`` (first parameter
outermost), or ``[sample]`` over the box ``low..high`` (log-uniform with ``log = true``):
``random`` (numpy), ``lhs`` (Latin hypercube, numpy) or ``sobol`` (scrambled,
``scipy.stats.qmc``).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np

from jaxquad.config.schema import ConfigError
from jaxquad.control import registry
from jaxquad.control.params import AXES
from jaxquad.plant.family import RANGE_FIELDS, DisturbanceFamily

__all__ = ["Target", "Space", "target", "points"]

DESIGN_FIELDS = {
    "edot_scale": AXES,
    "s_scale": AXES,
    "att_scale": ("phi", "theta"),
    "sigma_lo": None,
    "sigma_hi": None,
    "filter_omega": None,
    "filter_zeta": None,
}
PLANT_FIELDS = ("m", "Ix", "Iy", "Iz", "kx", "ky", "kz", "g")
_PAIR = {f for f in RANGE_FIELDS if isinstance(getattr(DisturbanceFamily(), f), tuple)}


class Target(NamedTuple):
    """Where a parameter lands: ``kind`` gains/design/family/plant/reference, ``field``,
    ``index`` (an int into the field's vector, or None for all of it); ``tables``: the
    ``[reference]`` tables of ``name = "reference"`` (the point's value indexes them)."""

    kind: str
    field: str
    index: int | None
    tables: tuple | None = None


class Space(NamedTuple):
    """The sweep's points: ``names`` (D,), ``values`` (P, D) float64, ``kind`` grid /
    sample, ``shape`` of the grid (one entry per parameter; ``(P,)`` for samples)."""

    names: tuple[str, ...]
    values: np.ndarray
    kind: str
    shape: tuple[int, ...]


def _bad(where: str, msg: str):
    return ConfigError(f"config field '{where}': {msg}")


def target(name: str, controllers, where: str, tables=None) -> Target:
    """Resolve a dotted parameter name; :class:`jaxquad.ConfigError` naming ``where``.
    ``tables``: the parameter's ``tables`` (``name = "reference"``)."""
    if name == "reference":
        return Target("reference", "", None, tuple(tables or ()))
    kind, _, rest = name.partition(".")
    field, _, sub = rest.partition(".")
    if kind == "gains":
        for c in controllers:
            fields = _gains_fields(c)
            if field not in fields:
                raise _bad(where, f"{name!r}: {field!r} is not a {c} gain {fields}")
        return Target(kind, field, _axis(sub, AXES, name, where))
    if kind == "design":
        if field not in DESIGN_FIELDS:
            raise _bad(where, f"{name!r}: not a design field {tuple(DESIGN_FIELDS)}")
        return Target(kind, field, _axis(sub, DESIGN_FIELDS[field], name, where))
    if kind == "family":
        if field not in RANGE_FIELDS:
            raise _bad(where, f"{name!r}: not a family range {RANGE_FIELDS}")
        return Target(
            kind, field, _axis(sub, ("low", "high") if field in _PAIR else (), name, where)
        )
    if kind == "plant":
        if field not in PLANT_FIELDS or sub:
            raise _bad(where, f"{name!r}: not a plant parameter {PLANT_FIELDS}")
        return Target(kind, field, None)
    if kind == "reference":
        parts = rest.split(".")
        end = ("low", "high").index(parts.pop()) if parts[-1] in ("low", "high") else None
        key = ".".join(parts)
        if not key or not (len(parts) == 1 or (key in ("center.x", "center.y"))):
            raise _bad(where, f"{name!r}: not reference.<key>[.low|.high] (e.g. reference.period)")
        return Target(kind, key, end)  # the key is checked against the base (sets.point_sets)
    raise _bad(
        where, f"{name!r}: unknown parameter (gains.*, design.*, family.*, plant.*, reference.*)"
    )


def _gains_fields(controller: str) -> tuple[str, ...]:
    return registry.GAINS[controller]._fields


def _axis(sub: str, labels, name: str, where: str) -> int | None:
    if not sub:
        return None
    if labels is None or sub not in labels:
        raise _bad(where, f"{name!r}: {sub!r} is not one of {tuple(labels or ())}")
    return tuple(labels).index(sub)


def _grid(g) -> np.ndarray:
    if g.log:
        return np.geomspace(g.start, g.stop, g.num)
    return np.linspace(g.start, g.stop, g.num)


def _unit_sample(method: str, n: int, d: int, seed: int) -> np.ndarray:
    """(n, d) points in [0, 1)."""
    rng = np.random.default_rng(seed)
    if method == "random":
        return rng.random((n, d))
    if method == "lhs":  # one point per stratum and dimension, strata shuffled per dimension
        strata = np.stack([rng.permutation(n) for _ in range(d)], axis=1)
        return (strata + rng.random((n, d))) / n
    import warnings

    from scipy.stats import qmc

    with warnings.catch_warnings():  # n not a power of two: balance is lost, not validity
        warnings.simplefilter("ignore", UserWarning)
        try:
            sob = qmc.Sobol(d, scramble=True, rng=rng)
        except TypeError:  # scipy < 1.15
            sob = qmc.Sobol(d, scramble=True, seed=rng)
        return sob.random(n)


def points(cfg) -> Space:
    """The points of a :class:`~jaxquad.sweep.config.SweepConfig` (names checked)."""
    for i, p in enumerate(cfg.parameters):
        target(p.name, cfg.controllers, f"parameters[{i}].name", p.tables)
    names = tuple(p.name for p in cfg.parameters)
    if not names:
        return Space((), np.zeros((1, 0)), "grid", ())
    if cfg.sample is not None:
        s = cfg.sample
        u = _unit_sample(s.method, s.n, len(names), s.seed)
        cols = []
        for j, p in enumerate(cfg.parameters):
            if p.log:
                lo, hi = np.log(p.low), np.log(p.high)
                cols.append(np.exp(lo + (hi - lo) * u[:, j]))
            else:
                cols.append(p.low + (p.high - p.low) * u[:, j])
        return Space(names, np.stack(cols, axis=1), "sample", (s.n,))
    axes = [
        np.asarray(p.values, float)
        if p.values is not None
        else np.arange(len(p.tables), dtype=float)
        if p.tables is not None
        else _grid(p.grid)
        for p in cfg.parameters
    ]
    mesh = np.meshgrid(*axes, indexing="ij")
    values = np.stack([m.reshape(-1) for m in mesh], axis=1)
    return Space(names, values, "grid", tuple(len(a) for a in axes))


def check_family_points(family: DisturbanceFamily, ranges: dict, plant: dict, where: str):
    """Every point's family must be valid (pairs ordered, >= 0) and keep m(t), I(t) > 0;
    ``ranges`` {field: (P, ...)} and ``plant`` {field: (P,)} per point."""
    n = len(next(iter(plant.values())))
    for i in range(n):
        kw = {f: _py(ranges[f][i]) for f in RANGE_FIELDS}
        try:
            fam = dataclasses.replace(family, **kw)
        except ValueError as err:
            raise _bad(where, f"point {i}: {err}") from None
        if fam.deterministic:
            continue
        for name, nominal, hi in (
            ("dm_amp", plant["m"][i], fam.dm_amp[1]),
            ("dIxy_amp", min(plant["Ix"][i], plant["Iy"][i]), fam.dIxy_amp[1]),
            ("dIz_amp", plant["Iz"][i], fam.dIz_amp[1]),
        ):
            if hi >= nominal:
                raise _bad(where, f"point {i}: family {name} high {hi:g} >= plant {nominal:g}")


def _py(a):
    a = np.asarray(a, float)
    return float(a) if a.ndim == 0 else tuple(float(x) for x in a)
