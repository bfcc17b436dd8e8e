"""Points -> the per-point pytrees of :func:`jaxquad.evaluate` (gains, designs, family ranges,
base scenarios), each leaf with a leading point axis. Values are combined in float64 on the
host and cast to the sweep's dtype once, so ``scale = 1`` or ``set`` to the base value
reproduces the base exactly. Every leaf always has the leading axis P (never 1), so one
compiled program serves every sweep of a controller, family structure and SimConfig.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from jaxquad.api import make
from jaxquad.config.schema import Config, ConfigError
from jaxquad.fuzzy import IT2Gaussian
from jaxquad.plant.family import RANGE_FIELDS, DisturbanceFamily, FamilyRanges
from jaxquad.sweep.space import DESIGN_FIELDS, PLANT_FIELDS, Target, check_family_points

__all__ = ["Base", "make_base", "point_sets"]


class Base(NamedTuple):
    """One controller's base: what every point starts from."""

    name: str
    controller: object
    params: object
    scenario: object
    family: DisturbanceFamily
    design: dict  # the [design] section of the base config (float64 arrays)
    dtype: np.dtype


def make_base(name: str, base_cfg: Config, family: DisturbanceFamily) -> Base:
    ctrl, params, scenario = make(name, config=base_cfg)
    design = {f: np.asarray(getattr(base_cfg.design, f), float) for f in DESIGN_FIELDS}
    return Base(name, ctrl, params, scenario, family, design, np.dtype(scenario.x0.dtype))


def _apply(arr: np.ndarray, t: Target, mode: str, v: np.ndarray) -> None:
    """In place on ``arr`` (P, ...): set or scale entry ``t.index`` (or all entries)."""
    sel = (slice(None),) if t.index is None else (slice(None), t.index)
    vv = v.reshape((-1,) + (1,) * (arr[sel].ndim - 1))
    arr[sel] = arr[sel] * vv if mode == "scale" else vv


def _sets(scale: np.ndarray, lo: np.ndarray, hi: np.ndarray, dt) -> IT2Gaussian:
    """:func:`jaxquad.control.params._sets` per point: scale (P, n), lo/hi (P,)."""
    scale = scale.astype(dt)[..., None]
    centers = scale * np.asarray([-1.0, 0.0, 1.0], dt)
    lo, hi = lo.astype(dt)[:, None, None], hi.astype(dt)[:, None, None]
    return IT2Gaussian(centers, centers, lo * scale + 0 * centers, hi * scale + 0 * centers)


def point_sets(base: Base, targets, modes, rows: np.ndarray, where: str = "parameters"):
    """``(gains, designs, ranges, scenarios)`` for the points ``rows`` (P, D)."""
    n, dt = rows.shape[0], base.dtype
    bcast = lambda a: np.repeat(np.asarray(a, float)[None], n, axis=0)  # noqa: E731
    vals = {
        "gains": {f: bcast(getattr(base.params.gains, f)) for f in base.params.gains._fields},
        "design": {f: bcast(v) for f, v in base.design.items()},
        "family": {f: bcast(getattr(base.family, f)) for f in RANGE_FIELDS},
        "plant": {f: bcast(getattr(base.scenario.plant, f)) for f in PLANT_FIELDS},
    }
    kinds = set()
    for j, (t, mode) in enumerate(zip(targets, modes, strict=True)):
        _apply(vals[t.kind][t.field], t, mode, rows[:, j])
        kinds.add(t.kind)
    _check(vals, base, kinds, where)
    gains = type(base.params.gains)(**{f: a.astype(dt) for f, a in vals["gains"].items()})
    design = (
        _design(base, vals["design"], n) if "design" in kinds else _repeat(base.params.design, n)
    )
    ranges = FamilyRanges(*(vals["family"][f].astype(dt) for f in RANGE_FIELDS))
    sc = _repeat(base.scenario, n)
    plant = sc.plant._replace(**{f: vals["plant"][f].astype(dt) for f in PLANT_FIELDS})
    return gains, design, ranges, sc._replace(plant=plant)


def _repeat(tree, n):
    import jax

    return jax.tree.map(lambda a: np.repeat(np.asarray(a)[None], n, axis=0), tree)


def _design(base: Base, d: dict, n: int):
    dt = base.dtype
    lo, hi = d["sigma_lo"], d["sigma_hi"]
    rep = _repeat(base.params.design, n)
    return rep._replace(
        edot=_sets(d["edot_scale"], lo, hi, dt),
        edot_range=(2 * d["edot_scale"].astype(dt)).astype(dt),
        att=_sets(d["att_scale"], lo, hi, dt),
        att_range=(2 * d["att_scale"].astype(dt)).astype(dt),
        s=_sets(d["s_scale"], lo, hi, dt),
        s_range=(2 * d["s_scale"].astype(dt)).astype(dt),
        filter_omega=d["filter_omega"].astype(dt),
        filter_zeta=d["filter_zeta"].astype(dt),
    )


def _check(vals: dict, base: Base, kinds: set, where: str) -> None:
    """Values the library would reject or that make no physical sense -> ConfigError."""
    bad = lambda msg: ConfigError(f"config field '{where}': {msg}")  # noqa: E731
    for f, a in vals["gains"].items():
        if np.any(~(a > 0)):
            raise bad(f"gains.{f} must stay > 0 at every point")
    if "N" in vals["gains"] and np.any(vals["gains"]["N"] > 1):
        raise bad("gains.N must stay in (0, 1] at every point")
    for f, a in vals["design"].items():
        if np.any(~(a > 0)):
            raise bad(f"design.{f} must stay > 0 at every point")
    if np.any(vals["design"]["sigma_lo"] > vals["design"]["sigma_hi"]):
        raise bad("design.sigma_lo must stay <= design.sigma_hi")
    for f, a in vals["plant"].items():
        if np.any(~(a >= 0) if f in ("kx", "ky", "kz") else ~(a > 0)):
            raise bad(f"plant.{f} must stay {'>= 0' if f[0] == 'k' else '> 0'} at every point")
    if kinds & {"family", "plant"}:
        check_family_points(base.family, vals["family"], vals["plant"], where)
