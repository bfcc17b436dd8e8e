"""Points -> the per-point pytrees of :func:`jaxquad.evaluate` (gains, designs, family ranges,
base scenarios), each leaf with a leading point axis. Values are combined in float64 on the
host and cast to the sweep's dtype once, so ``scale = 1`` or ``set`` to the base value
reproduces the base exactly. Every leaf always has the leading axis P (never 1), so one
compiled program serves every sweep of a controller, family structure and SimConfig.
A swept ``reference.<key>`` gives every point its own ``[reference]`` table, validated as
the configuration is and built on the host (its reference and X(0) per point): the kind
and its shapes stay the base's, so the numbers never recompile.
"""

from __future__ import annotations

import copy
from typing import NamedTuple

import jax
import numpy as np

from jaxquad.api import make
from jaxquad.config import reference as refcfg
from jaxquad.config.schema import Config, ConfigError, parse_config
from jaxquad.fuzzy import IT2Gaussian
from jaxquad.plant import references as R
from jaxquad.plant.family import RANGE_FIELDS, DisturbanceFamily, FamilyRanges
from jaxquad.plant.references import ReferenceFamily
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
    reference: object = None  # the base's validated [reference] section
    dt: float = 1e-3  # the sweep's step (each point's reference is checked against it)


def make_base(
    name: str, base_cfg: Config, family: DisturbanceFamily, dt: float | None = None
) -> Base:
    """``dt``: the sweep's ``sim.dt`` (default the base's)."""
    ctrl, params, scenario = make(name, config=base_cfg)
    design = {f: np.asarray(getattr(base_cfg.design, f), float) for f in DESIGN_FIELDS}
    dt = base_cfg.sim.dt if dt is None else dt
    return Base(
        name, ctrl, params, scenario, family, design, np.dtype(scenario.x0.dtype),
        base_cfg.reference, dt,
    )  # fmt: skip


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
        if t.kind != "reference":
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
    sc = sc._replace(plant=plant)
    if "reference" in kinds:
        ref, x0 = _references(base, targets, modes, rows, where)
        sc = sc._replace(reference=ref, x0=x0)
    return gains, design, ranges, sc


def _set_reference(data: dict, t: Target, mode: str, v: float, family: bool) -> None:
    """In place on a ``[reference]`` mapping: set or scale the number ``t.field`` (a
    family's range: both ends, or end ``t.index``)."""
    if t.field.startswith("center."):
        node, key = data["center"], "xy".index(t.field[-1])
    else:
        node, key = data, t.field
    cur = node[key]
    if family and t.index is not None and not isinstance(cur, list):
        cur = [cur, cur]
    if isinstance(cur, list):
        for e in (0, 1) if t.index is None else (t.index,):
            cur[e] = cur[e] * v if mode == "scale" else v
        node[key] = cur
    else:
        node[key] = cur * v if mode == "scale" else v


def _references(base: Base, targets, modes, rows: np.ndarray, where: str):
    """Per-point references (leaves (P, ...)) and X(0) (P, 12) for the swept
    ``reference`` (whole tables) and ``reference.*`` parameters: each point's table
    (the base's, or the indexed one of ``tables``, then its numbers) validated as
    ``parse_config`` does, against the sweep's ``dt``, and built; equal tables are built
    once. Missions of several kinds are padded to common shapes
    (:func:`~jaxquad.plant.references.stack`; a helix in the general form); families must
    share their kind and structure."""
    dt = base.dtype
    cols = [j for j, t in enumerate(targets) if t.kind == "reference"]
    whole = [j for j in cols if not targets[j].field]
    built: dict = {}
    refs, x0s = [], []
    for i, row in enumerate(rows):
        key = tuple(float(row[j]) for j in cols)
        if key not in built:
            built[key] = _point_reference(base, targets, modes, row, cols, whole, where, i)
        refs.append(built[key][0])
        x0s.append(built[key][1])
    shapes = {(jax.tree.structure(r), tuple(a.shape for a in jax.tree.leaves(r))) for r in refs}
    if len(shapes) == 1:
        ref = jax.tree.map(lambda *a: np.stack(a), *refs)
    elif any(isinstance(r, ReferenceFamily) for r in refs):
        raise ConfigError(
            f"config field '{where}': the points' reference families differ in kind or "
            "structure (n_points, clockwise, x0): one program needs one family structure"
        )
    else:  # missions of several kinds: one general form, padded to common shapes
        ref = jax.tree.map(np.asarray, R.stack([R.as_general(r) for r in refs]))
    return ref, np.asarray(x0s, float).astype(dt)


def _point_reference(base: Base, targets, modes, row, cols, whole, where, i):
    """The reference and X(0) of one point (host NumPy leaves)."""
    if whole:
        j = whole[0]
        data = copy.deepcopy(dict(targets[j].tables[int(row[j])]))
        label = f"point {i} (table {int(row[j])})"
        try:
            sec = parse_config({"sim": {"dt": base.dt}, "reference": data}).reference
        except ConfigError as err:
            raise ConfigError(f"config field '{where}': {label}: {err}") from None
    else:
        sec, label = base.reference, f"point {i}"
    fam = refcfg.is_family(sec)
    keys = refcfg.numeric_keys(sec)
    data = sec.model_dump()
    for j in cols:
        t = targets[j]
        if not t.field:
            continue
        if t.field not in keys:
            raise ConfigError(
                f"config field '{where}': {label}: 'reference.{t.field}' is not a number of "
                f"the {sec.kind} reference {keys}"
            )
        if t.index is not None and not fam:
            raise ConfigError(
                f"config field '{where}': 'reference.{t.field}.{('low', 'high')[t.index]}': "
                "only a family's ranges have ends (family = true)"
            )
        _set_reference(data, t, modes[j], float(row[j]), fam)
    try:
        s = parse_config({"sim": {"dt": base.dt}, "reference": data}).reference
    except ConfigError as err:
        raise ConfigError(f"config field '{where}': {label}: {err}") from None
    r = refcfg.build(s, base.dtype)
    return jax.tree.map(np.asarray, r), refcfg.initial_state(s, r)


def _repeat(tree, n):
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
