"""Issue 29, seeded missions: reference families (``[reference] family = true``), the
reference as a sweep dimension, and the cursor a rollout keeps in a piecewise reference.

* a draw is a pure function of (family, seed): the same mission in a batch of 1 and of 7,
  and one parameter's draw does not move when another's range changes;
* every drawn parameter lies in its range (recovered from the built reference), the
  waypoint legs respect their speed, acceleration and yaw-rate limits (on a fine grid) and
  are as short as the limits allow;
* PTCM (Table 2) tracks drawn missions on a 2-s horizon without diverging;
* a sweep over ``reference.period`` of a lemniscate family gives, row for row, the metrics
  of independent unbatched rollouts of the missions drawn as documented;
* the cursor (a lane's segment carried, not searched) gives the metrics of the full search
  bit for bit;
* bad tables and bad sweep parameters are one line naming the field, exit 2.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import f64

import jaxquad as jq
import jaxquad.sim.closed_loop as closed_loop
from jaxquad.cli import main
from jaxquad.config import ConfigError, parse_config
from jaxquad.plant import references as R
from jaxquad.plant import sample_scenario
from jaxquad.plant.references import family as F
from jaxquad.sweep import parse_sweep_config, sweep

F32, F64 = jnp.float32, jnp.float64

FAMILIES = {
    "helix": dict(radius=(1.0, 2.5), omega=(0.1, 0.3), climb=(0.0, 0.2), z0=(0.5, 1.0)),
    "hover": dict(x=(-1.0, 1.0), y=(-1.0, 1.0), z=(0.5, 2.0), psi=(-0.3, 0.3)),
    "circle": dict(center_x=(-0.5, 0.5), radius=(1.0, 2.0), period=(8.0, 16.0),
                   z0=(0.5, 1.5), yaw_rate=(-0.1, 0.1), phase=(0.0, 6.0), clockwise=True),
    "lemniscate": dict(a=(1.0, 2.0), b=(1.0, 2.0), period=(10.0, 20.0), z0=1.0,
                       climb=(0.0, 0.05)),
    "waypoints": dict(n_points=5, x=(-1.0, 1.0), y=(-1.0, 1.0), z=(0.5, 1.5),
                      psi=(-0.5, 0.5), speed=(0.5, 1.5), accel=(1.0, 2.0), min_leg=0.5),
}  # fmt: skip


def family(kind, dtype=F64, **extra):
    return R.reference_family(kind, dtype=dtype, **(FAMILIES[kind] | extra))


def mission_key(seed):
    """The key a scenario draws its mission from (``sample_scenario``)."""
    return jax.random.fold_in(jax.random.key(seed), F.REFERENCE_TAG)


@jax.jit
def _draws(fam, seeds):
    return jax.vmap(lambda s: R.draw(fam, mission_key(s)))(seeds)


def draws(fam, seeds):
    return jax.tree.map(f64, _draws(fam, jnp.asarray(seeds, jnp.int32)))


# --------------------------------------------------------------------------------------------
# draws
# --------------------------------------------------------------------------------------------
@pytest.mark.optimized
@pytest.mark.parametrize("kind", list(FAMILIES))
def test_draw_is_the_same_whatever_the_batch(kind):
    """Seed k's mission drawn alone (a batch of 1), in a batch of 7 and through a scenario
    (:func:`jaxquad.plant.family.sample_scenario`, the rollouts' path): bit for bit."""
    fam = family(kind, F32)
    seven = draws(fam, np.arange(10, 17))
    sc = jq.paper_scenario(F32)._replace(reference=fam)
    dist = jq.DisturbanceFamily()
    scen = jax.jit(jax.vmap(lambda s: sample_scenario(jax.random.key(s), sc, dist)))
    drawn = scen(jnp.arange(10, 17, dtype=jnp.int32))
    for i, seed in enumerate(range(10, 17)):
        one = draws(fam, [seed])
        for a, b, c in zip(jax.tree.leaves(one), jax.tree.leaves(seven),
                           jax.tree.leaves(drawn.reference), strict=True):  # fmt: skip
            np.testing.assert_array_equal(a[0], b[i], err_msg=f"{kind} seed {seed}")
            np.testing.assert_array_equal(a[0], f64(c[i]), err_msg=f"{kind} seed {seed}")
        ref = jax.tree.map(lambda a, i=i: a[i], drawn.reference)
        np.testing.assert_array_equal(f64(drawn.x0[i]), f64(R.start_state(ref)))


@pytest.mark.optimized
def test_runs_are_the_same_in_a_batch_of_1_and_of_7():
    """Through the batch engine (the family's ranges traced in the base scenario): seed 3's
    metrics alone and as one lane of 7, bit for bit (CMTC, float32, 0.3 s). The batch of
    one runs 2 lanes (the engine pads it): a lane width of 1 rounds differently in the last
    bits, for the paper's helix too (XLA simplifies the unit axis)."""
    cfg = parse_config({"sim": {"dtype": "float32"},
                        "reference": {"kind": "waypoints", "family": True, "n_points": 4,
                                      "speed": [0.5, 2.0], "min_leg": 0.1}})  # fmt: skip
    ctrl, params, sc = jq.make("cmtc", config=cfg)
    kw = dict(scenario=sc, cfg=jq.SimConfig(duration=0.3), progress=False)
    seven = jq.batch.run(ctrl, params, None, range(7), chunk_size=7, lanes=7, **kw).metrics
    one = jq.batch.run(ctrl, params, None, [3], chunk_size=2, lanes=2, **kw).metrics
    for k in one._fields:  # leading axis: the pairs
        np.testing.assert_array_equal(np.asarray(one[k])[0], np.asarray(seven[k])[3], err_msg=k)


def test_one_range_does_not_move_another_draw():
    """Each parameter has its own key: a new range of b leaves every draw of a (and the
    period) where it was: a sweep over one range keeps common random numbers."""
    a1 = draws(family("lemniscate"), np.arange(32))
    a2 = draws(family("lemniscate", b=(3.0, 4.0)), np.arange(32))
    np.testing.assert_array_equal(a1.sin_amp[:, 2, 0], a2.sin_amp[:, 2, 0])  # a
    np.testing.assert_array_equal(a1.omega, a2.omega)
    assert np.all(a2.sin_amp[:, 3, 1] >= 1.5)  # b / 2 moved to its new range


def parameters(kind, r):
    """The drawn parameters of references ``r`` (leaves (N, ...)), recovered from them."""
    if kind == "helix":
        return {k: getattr(r, k) for k in ("z0", "climb", "radius", "omega", "psi")}
    c = r.coef
    if kind == "hover":
        return dict(z=c[:, 0, 0, 0], psi=c[:, 1, 0, 0], x=c[:, 2, 0, 0], y=c[:, 3, 0, 0])
    out = dict(z0=c[:, 0, 0, 0], climb=c[:, 0, 0, 1], psi=c[:, 1, 0, 0],
               yaw_rate=c[:, 1, 0, 1], center_x=c[:, 2, 0, 0], center_y=c[:, 3, 0, 0],
               period=2 * np.pi / np.abs(r.omega[:, 0]))  # fmt: skip
    if kind == "circle":
        out["radius"] = np.hypot(r.cos_amp[:, 2, 0], r.sin_amp[:, 2, 0])
        out["phase"] = np.arctan2(r.cos_amp[:, 3, 0], r.cos_amp[:, 2, 0]) % (2 * np.pi)
        assert np.all(r.omega[:, 0] < 0)  # clockwise
    else:
        out["a"], out["b"] = r.sin_amp[:, 2, 0], 2 * r.sin_amp[:, 3, 1]
    return out


@pytest.mark.parametrize("kind", ["helix", "hover", "circle", "lemniscate"])
def test_drawn_parameters_lie_in_their_ranges(kind):
    fam = family(kind)
    got = parameters(kind, draws(fam, np.arange(400)))
    for name, (lo, hi) in ((k, tuple(f64(v))) for k, v in fam.ranges.items()):
        v = got[name]
        tol = 1e-12 * max(1.0, abs(hi))
        assert np.all(v >= lo - tol) and np.all(v <= hi + tol), (name, v.min(), v.max(), lo, hi)
        if lo == hi:
            np.testing.assert_allclose(v, lo, atol=tol, err_msg=name)
        else:  # 400 uniform draws cover the range
            assert v.min() < lo + 0.02 * (hi - lo) and v.max() > hi - 0.02 * (hi - lo), name


def test_waypoint_missions_keep_their_box_and_limits():
    """Waypoints in the box; on a fine grid |v| <= speed, |a| <= accel, |psi'| <= yaw_rate
    (all per mission: drawn), every leg >= min_leg, and every leg as short as its limits
    allow (one of them is reached); at rest at every waypoint; C2 at the knots."""
    fam = family("waypoints")
    n = 32
    r = draws(fam, np.arange(n))
    lim = parameters_of_waypoints(fam, np.arange(n))
    ref = jax.jit(jax.vmap(R.reference, in_axes=(None, 0)))
    box = {"z": 0, "psi": 1, "x": 2, "y": 3}
    for i in range(n):
        one = jax.tree.map(lambda a, i=i: jnp.asarray(a[i]), r)
        knots = f64(one.knots)
        pts = f64(one.coef[:, ::2, 0])  # (4, n) axes z, psi, x, y: every leg's start, the end
        for a, j in box.items():
            lo, hi = f64(fam.ranges[a])
            assert np.all((pts[j] >= lo) & (pts[j] <= hi)), (i, a)
        legs = np.diff(knots[::2])
        ts = jnp.asarray(np.linspace(0, knots[-1] + 1, 4001))
        _, vel, acc = (f64(x) for x in ref(one, ts))
        speed = np.linalg.norm(vel[:, [0, 4, 5]], axis=1)
        accel = np.linalg.norm(acc[:, [0, 4, 5]], axis=1)
        v_max, a_max, w_max = lim[i]
        assert speed.max() <= v_max * (1 + 1e-9) and accel.max() <= a_max * (1 + 1e-9), i
        assert np.abs(vel[:, 3]).max() <= w_max * (1 + 1e-9), i
        # the shortest legs the limits allow: each leg reaches one of its limits
        d = np.diff(pts, axis=1)
        dist = np.linalg.norm(d[[0, 2, 3]], axis=0)
        need = np.maximum.reduce([
            F.PEAK_SPEED * dist / v_max, np.sqrt(F.PEAK_ACCEL * dist / a_max),
            F.PEAK_SPEED * np.abs(d[1]) / w_max, np.full_like(dist, 0.5),
        ])  # fmt: skip
        np.testing.assert_allclose(legs, need, rtol=1e-12)
        at_rest = f64(ref(one, jnp.asarray(knots[::2]))[1])
        np.testing.assert_allclose(at_rest, 0, atol=1e-12)
        side = ref(one, jnp.asarray(np.concatenate([knots[1:] - 1e-9, knots[1:] + 1e-9])))
        for x in side:  # C2: position, velocity, acceleration continuous at every knot
            x = f64(x)
            np.testing.assert_allclose(x[: len(knots) - 1], x[len(knots) - 1 :], atol=1e-7)


def parameters_of_waypoints(fam, seeds):
    """The drawn (speed, accel, yaw_rate) of each mission, drawn as :func:`F.draw` does."""
    out = []
    for s in seeds:
        key = mission_key(int(s))
        vals = [f64(F._uniform(jax.random.fold_in(key, F._tag(k)), fam.ranges[k]))
                for k in ("speed", "accel", "yaw_rate")]  # fmt: skip
        out.append(vals)
    return out


# --------------------------------------------------------------------------------------------
# the closed loop on drawn missions
# --------------------------------------------------------------------------------------------
LOOP = jq.SimConfig(duration=2.0, windows=((0.0, 2.0), (1.0, 2.0)))


def assert_tracks(m, what):
    assert not np.asarray(m["diverged"]).any(), what
    rms = f64(m["rmse"])[..., 1, :][..., [0, 4, 5]]  # window 1-2 s, z, x, y
    assert np.all(rms < 0.06), (what, rms)


def test_closed_loop_tracks_a_waypoint_family():
    """The family path itself: the scenario's reference a family, drawn per seed inside
    the program (float32, the batch default)."""
    cfg = parse_config({"sim": {"dtype": "float32"},
                        "reference": {"kind": "waypoints", "family": True, "n_points": 4,
                                      "speed": [0.5, 1.0], "min_leg": 0.3}})  # fmt: skip
    ctrl, params, sc = jq.make("ptcm", config=cfg)
    m = jq.evaluate(ctrl, params, sc, jnp.arange(4), family=jq.DisturbanceFamily(), cfg=LOOP)
    assert_tracks(m, "waypoints family")


def test_closed_loop_tracks_drawn_missions_of_every_general_kind():
    """Missions of the hover, circle and lemniscate families drawn for two seeds each,
    padded and stacked (one batch, one program), each from its own start state."""
    ctrl, params, sc = jq.make("ptcm", dtype="float32")
    refs = [R.draw(family(k, F32), mission_key(s)) for k in ("hover", "circle", "lemniscate")
            for s in (0, 1)]  # fmt: skip
    g = len(refs)
    scs = jax.tree.map(lambda a: jnp.broadcast_to(a, (g, *a.shape)), sc)
    scs = scs._replace(reference=R.stack(refs), x0=jnp.stack([R.start_state(r) for r in refs]))
    gains = jax.tree.map(lambda a: jnp.broadcast_to(a, (g, *a.shape)), params.gains)
    m = jq.evaluate(ctrl, params, sc, jnp.arange(2), gains, scenario_sets=scs,
                    family=jq.DisturbanceFamily(), cfg=LOOP)  # fmt: skip
    assert_tracks(m, "hover, circle, lemniscate")


@pytest.mark.optimized
def test_cursor_gives_the_full_search_bit_for_bit(monkeypatch):
    """A lane's segment carried from step to step (the cursor, taken where each run has
    its own piecewise mission) against the segment searched every step: the same metrics
    bit for bit, on short legs that cross many knots (CMTC, float32, 1 s)."""
    cfg = parse_config({"sim": {"dtype": "float32"},
                        "reference": {"kind": "waypoints", "family": True, "n_points": 6,
                                      "x": [-0.1, 0.1], "y": [-0.1, 0.1], "z": [0.95, 1.05],
                                      "speed": 1.0, "accel": 4.0, "min_leg": 0.2}})  # fmt: skip
    ctrl, params, sc = jq.make("cmtc", config=cfg)
    short = jq.SimConfig(duration=1.0)
    knots = draws(cfg.scenario().reference, np.arange(5)).knots
    assert np.all(knots[:, 4] < 1.0), knots  # four knots crossed in every lane

    def run():
        m = jq.evaluate(ctrl, params, sc, jnp.arange(5), family=jq.DisturbanceFamily(), cfg=short)
        return jax.tree.map(np.asarray, m)

    with_cursor = run()
    assert not with_cursor.diverged.any()
    monkeypatch.setattr(closed_loop, "_use_cursor", lambda ref, lanes: False)
    jax.clear_caches()
    searched = run()
    for k in with_cursor._fields:
        np.testing.assert_array_equal(with_cursor[k], searched[k], err_msg=k)


# --------------------------------------------------------------------------------------------
# the reference as a sweep dimension
# --------------------------------------------------------------------------------------------
SWEEP = {
    "seeds": {"start": 3, "count": 2},
    "sim": {"duration": 1.0, "dtype": "float64", "windows": [[0.0, 1.0], [0.5, 1.0]]},
    "family": {"deterministic": True},
    "base": {"reference": {"kind": "lemniscate", "family": True, "a": [1.5, 2.5], "z0": 1.0}},
    "parameters": [{"name": "reference.period", "values": [8.0, 16.0]},
                   {"name": "reference.b", "mode": "scale", "values": [1.0, 0.5]}],
}  # fmt: skip


def test_sweep_over_a_reference_parameter_matches_independent_rollouts():
    """Each sweep row (point: period, b scaled; seed) has the metrics of an unbatched
    rollout of the configuration with that period and b, on the mission drawn from the
    seed as documented (``fold_in(key(seed), 7)``, X(0) its start state): float64,
    independent programs, to 1e-9."""
    cfg, base = parse_sweep_config(SWEEP)
    out = sweep(cfg, base)
    rows = out.results
    ctrl, params, _ = jq.make("ptcm", dtype="float64")
    sim = cfg.sim_config()
    roll = jax.jit(lambda p, s: jq.rollout(ctrl, p, s, sim)[0])
    seen = 0
    for i in range(len(rows["point"])):
        period, scale, seed = rows["reference.period"][i], rows["reference.b"][i], rows["seed"][i]
        table = SWEEP["base"]["reference"] | {"period": period, "b": 2.0 * scale}
        sc = parse_config({"sim": {"dtype": "float64"}, "reference": table}).scenario()
        ref = R.draw(sc.reference, mission_key(int(seed)))
        m = roll(params, sc._replace(reference=ref, x0=R.start_state(ref)))
        for w, win in enumerate(("0-1", "0.5-1")):
            for j, ax in enumerate(jq.AXES):
                col = f"rmse_{ax}@{win}"
                np.testing.assert_allclose(rows[col][i], f64(m["rmse"][w, j]), rtol=1e-9,
                                           err_msg=f"row {i} {col}")  # fmt: skip
            np.testing.assert_allclose(rows[f"chattering_u2@{win}"][i],
                                       f64(m["chattering"][w, 1]), rtol=1e-9)  # fmt: skip
        assert rows["diverged"][i] == 0
        seen += 1
    assert seen == 8  # 2 x 2 points x 2 seeds


def test_sweep_over_reference_kinds_matches_each_kind_alone():
    """``name = "reference"`` with whole tables: a circle, a lemniscate and the paper's
    helix in one program (padded to the lemniscate's two harmonics, the helix in the
    general form), each row the metrics of an unbatched rollout of that table alone (the
    helix in its closed form): float64, CMTC, 0.5 s, to 1e-9."""
    tables = [{"kind": "circle", "radius": 1.5, "period": 12.0, "z0": 1.0},
              {"kind": "lemniscate", "a": 1.5, "b": 1.0, "period": 12.0, "z0": 1.0},
              {}]  # fmt: skip
    data = {"controllers": ["cmtc"], "seeds": 1, "family": {"deterministic": True},
            "sim": {"duration": 0.5, "dtype": "float64"},
            "parameters": [{"name": "reference", "tables": tables}]}  # fmt: skip
    cfg, base = parse_sweep_config(data)
    out = sweep(cfg, base)
    rows = out.results
    np.testing.assert_array_equal(rows["reference"], [0, 1, 2])
    sim = cfg.sim_config()
    for i, table in enumerate(tables):
        conf = parse_config({"sim": {"dtype": "float64"}, "reference": table})
        ctrl, params, sc = jq.make("cmtc", config=conf)
        m = jq.rollout(ctrl, params, sc, sim)[0]
        for j, ax in enumerate(jq.AXES):
            np.testing.assert_allclose(rows[f"rmse_{ax}@0-0.5"][i], f64(m["rmse"][0, j]),
                                       rtol=1e-9, err_msg=f"table {i} {ax}")  # fmt: skip
    bad = {
        "base": {"reference": {"kind": "lemniscate"}},
        "parameters": [{"name": "reference", "tables": [{"kind": "hover"}, {"kind": "steps"}]}],
    }
    with pytest.raises(ConfigError, match=r"point 1 \(table 1\): config field 'reference.points'"):
        sweep(*parse_sweep_config(bad))
    fams = [{"kind": "hover", "family": True}, {"kind": "circle", "family": True}]
    with pytest.raises(ConfigError, match="families differ in kind or structure"):
        sweep(*parse_sweep_config({"parameters": [{"name": "reference", "tables": fams}]}))
    with pytest.raises(ConfigError, match="tables"):
        parse_sweep_config({"parameters": [{"name": "reference", "values": [1.0]}]})


def test_sweep_reference_points_are_validated():
    base = {"reference": {"kind": "lemniscate"}}
    cases = {
        "reference.radius": ({"values": [1.0]}, "is not a number of the lemniscate reference"),
        "reference.period.low": ({"values": [1.0]}, "only a family's ranges have ends"),
        "reference.period": ({"values": [10.0, -1.0]}, "point 1: config field 'reference.period'"),
        "reference.a.b.c": ({"values": [1.0]}, "not reference.<key>"),
    }
    for name, (extra, words) in cases.items():
        cfg, b = parse_sweep_config({"base": base, "parameters": [{"name": name} | extra]})
        with pytest.raises(ConfigError) as err:
            sweep(cfg, b)
        assert "config field 'parameters" in str(err.value) and words in str(err.value), err
    fam = {"reference": {"kind": "lemniscate", "family": True, "period": [10.0, 20.0]}}
    cfg, b = parse_sweep_config({"base": fam,
                                 "parameters": [{"name": "reference.period.low",
                                                 "values": [30.0]}]})  # fmt: skip
    with pytest.raises(ConfigError, match="point 0: .*'reference.period': empty range"):
        sweep(cfg, b)


# --------------------------------------------------------------------------------------------
# configuration
# --------------------------------------------------------------------------------------------
def test_family_table_builds_the_family():
    cfg = parse_config({"reference": {"kind": "circle", "family": True, "center": [[-1, 1], 0.5],
                                      "radius": [1, 2], "clockwise": True}})  # fmt: skip
    fam = cfg.scenario().reference
    assert isinstance(fam, R.ReferenceFamily) and fam.kind == "circle" and fam.clockwise
    assert fam.flying_start
    np.testing.assert_array_equal(f64(fam.ranges["center_x"]), [-1, 1])
    np.testing.assert_array_equal(f64(fam.ranges["center_y"]), [0.5, 0.5])
    np.testing.assert_array_equal(f64(fam.ranges["period"]), [40, 40])  # the kind's default
    x0 = [1.0, 0, 0, 0, 0, 0]
    sc = parse_config({"reference": {"kind": "hover", "family": True, "x0": x0}}).scenario()
    assert not sc.reference.flying_start
    np.testing.assert_array_equal(f64(sc.x0), x0 + [0.0] * 6)
    with pytest.raises(TypeError, match="draw one first"):
        R.reference(fam, 0.0)


BAD = {
    "no_family_kind": ({"kind": "steps", "family": True}, "reference.family", "no family"),
    "range_without_family": ({"kind": "lemniscate", "a": [1, 2]}, "reference.a",
                             "needs family = true"),
    "empty_range": ({"kind": "lemniscate", "family": True, "a": [3, 1]}, "reference.a",
                    "empty range"),
    "period_low": ({"kind": "circle", "family": True, "period": [0, 10]}, "reference.period",
                   "low must be > 0"),
    "negative_radius": ({"family": True, "radius": [-1, 1]}, "reference.radius",
                        "low must be >= 0"),
    "center_range": ({"kind": "lemniscate", "family": True, "center": [0, [2, 1]]},
                     "reference.center[1]", "empty range"),
    "nan": ({"kind": "hover", "family": True, "z": [1, float("nan")]}, "reference.z[1]",
            "finite"),
    "one_waypoint": ({"kind": "waypoints", "family": True, "n_points": 1},
                     "reference.n_points", "greater than or equal to 2"),
    "min_leg_under_two_steps": ({"kind": "waypoints", "family": True, "min_leg": 0.001},
                                "reference.min_leg", "2 sim.dt"),
    "speed": ({"kind": "waypoints", "family": True, "speed": [0, 1]}, "reference.speed",
              "low must be > 0"),
    "unknown_key": ({"kind": "waypoints", "family": True, "points": [[0, 0, 1, 0]]},
                    "reference.points", "Extra"),
    "family_not_bool": ({"kind": "hover", "family": "yes"}, "reference.family", "true or false"),
}  # fmt: skip


@pytest.mark.parametrize("case", list(BAD))
def test_bad_family_tables_name_the_field(case):
    table, field, words = BAD[case]
    with pytest.raises(ConfigError) as err:
        parse_config({"reference": table})
    msg = str(err.value)
    assert msg.startswith(f"config field '{field}':") and words in msg and "\n" not in msg, msg


def test_cli_bad_family_and_simulate_of_a_family_exit_2(tmp_path, capsys):
    sweep_toml = tmp_path / "s.toml"
    sweep_toml.write_text('[base.reference]\nkind = "lemniscate"\nfamily = true\n'
                          'period = [20.0, -5.0]\n')  # fmt: skip
    sim_toml = tmp_path / "c.toml"
    sim_toml.write_text('[reference]\nkind = "lemniscate"\nfamily = true\na = [1.0, 2.0]\n')
    before = sorted(tmp_path.rglob("*"))
    for argv, field in (
        (["sweep", str(sweep_toml), "--out", str(tmp_path / "o1")], "reference.period"),
        (["simulate", "--config", str(sim_toml), "--out", str(tmp_path / "o2")],
         "reference.family"),
    ):  # fmt: skip
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("jaxquad: error: ") and err.count("\n") == 1 and field in err, err
    assert sorted(tmp_path.rglob("*")) == before  # nothing written
