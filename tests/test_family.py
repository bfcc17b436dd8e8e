"""Scenario families: seeds reproduce, structure is fixed, draws respect the documented bounds."""

import math

import hypothesis.strategies as st
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings

from jaxquad.plant.disturbance import gust_signal
from jaxquad.plant.family import (
    DisturbanceFamily,
    check_family,
    dryden,
    keys_from_seeds,
    sample_scenario,
)
from jaxquad.plant.scenario import paper_scenario

NOISY = DisturbanceFamily(
    x0_pos=0.2, x0_ang=0.1, noise_pos=0.01, noise_ang=0.002, noise_vel=0.02, noise_rate=0.01
)
N_DRAWS = 256


def _sampler(family, base):
    return jax.jit(jax.vmap(lambda k: sample_scenario(k, base, family)))


def _row(tree, i):
    return jax.tree.map(lambda a: a[i], tree)


def _assert_trees_equal(a, b):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for (path, x), y in zip(
        jax.tree_util.tree_flatten_with_path(a)[0], jax.tree.leaves(b), strict=True
    ):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=str(path))


@pytest.fixture(scope="module")
def draws():
    base = paper_scenario(jnp.float32)
    return base, _sampler(NOISY, base)(keys_from_seeds(np.arange(N_DRAWS)))


def test_keys_from_seeds_are_jax_random_keys():
    seeds = [0, 7, 3, 7, 2**31 - 1]
    got = jax.random.key_data(keys_from_seeds(seeds))
    for s, k in zip(seeds, got, strict=True):
        np.testing.assert_array_equal(k, jax.random.key_data(jax.random.key(s)), err_msg=str(s))


@pytest.mark.optimized  # one draw and a batch of draws, bit for bit
def test_seed_gives_the_same_scenario_in_any_batch(draws):
    base, batch = draws
    alone = jax.jit(lambda k: sample_scenario(k, base, NOISY))(jax.random.key(5))
    _assert_trees_equal(alone, _row(batch, 5))
    other = _sampler(NOISY, base)(keys_from_seeds([9, 5, 1]))
    _assert_trees_equal(_row(other, 1), _row(batch, 5))
    _assert_trees_equal(_row(other, 0), _row(batch, 9))
    assert not np.array_equal(batch.disturbance.sin_phase[0], batch.disturbance.sin_phase[1])


@pytest.mark.parametrize("n_sines, n_gusts", [(8, 4), (3, 0), (0, 2)])
def test_tree_structure_is_fixed_by_the_family(n_sines, n_gusts):
    base = paper_scenario(jnp.float32)
    fam = DisturbanceFamily(n_sines=n_sines, n_gusts=n_gusts)
    outs = [sample_scenario(jax.random.key(s), base, fam) for s in (0, 1)]
    spec = [jax.tree.map(lambda a: (a.shape, a.dtype), o) for o in outs]
    assert spec[0] == spec[1]
    assert jax.tree.structure(outs[0]) == jax.tree.structure(base)
    d = outs[0].disturbance
    assert d.sin_amp.shape == d.sin_freq.shape == d.sin_phase.shape == (n_sines,)
    assert d.gust_t0.shape == d.gust_dur.shape == d.gust_amp.shape == (n_gusts,)


def test_deterministic_member_reproduces_paper_scenario():
    paper = paper_scenario(jnp.float32)
    det = DisturbanceFamily(deterministic=True)
    for s in (0, 3):
        _assert_trees_equal(sample_scenario(jax.random.key(s), paper, det), paper)
    noisy = DisturbanceFamily(deterministic=True, noise_pos=0.01)
    out = sample_scenario(jax.random.key(3), paper, noisy)
    _assert_trees_equal(out._replace(noise_std=paper.noise_std, noise_key=paper.noise_key), paper)
    assert float(out.noise_std[0]) == pytest.approx(0.01)
    assert det.d_bound == pytest.approx(1.5)


def test_draws_stay_within_documented_ranges(draws):
    base, sc = draws
    f, d, v = NOISY, draws[1].disturbance, draws[1].variation
    eps = 1e-5
    # turbulence: band, phases, peak bound
    assert np.all(
        (d.sin_freq >= f.turb_band[0] * (1 - eps)) & (d.sin_freq <= f.turb_band[1] * (1 + eps))
    )
    assert np.all((d.sin_phase >= 0) & (d.sin_phase <= 2 * math.pi))
    assert np.all(np.sum(np.abs(d.sin_amp), -1) <= f.turb_max * (1 + eps))
    # gusts: each inside its own slot of the horizon, amplitudes in range, both signs
    slot = f.horizon / f.n_gusts
    start = np.arange(f.n_gusts) * slot
    assert np.all(d.gust_t0 >= start - eps) and np.all(d.gust_t0 + d.gust_dur <= start + slot + eps)
    assert np.all((d.gust_dur >= f.gust_dur[0]) & (d.gust_dur <= f.gust_dur[1]))
    amp = np.abs(d.gust_amp)
    assert np.all((amp >= f.gust_amp[0]) & (amp <= f.gust_amp[1]))
    assert 0.3 < np.mean(d.gust_amp > 0) < 0.7
    # d1, d4 sinusoids; damping kept from the base
    for name in ("d14_amp", "d14_freq", "d14_phase"):
        lo, hi = getattr(f, name)
        x = np.asarray(getattr(d, name))
        assert np.all((x >= lo) & (x <= hi)), name
    np.testing.assert_array_equal(
        d.damping, np.broadcast_to(base.disturbance.damping, d.damping.shape)
    )
    # mass / inertia stay positive
    assert np.all((v.dm_amp >= f.dm_amp[0]) & (v.dm_amp <= f.dm_amp[1]))
    assert np.all(float(base.plant.m) - np.abs(v.dm_amp) > 0)
    nominal = np.asarray([base.plant.Ix, base.plant.Iy, base.plant.Iz])
    assert np.all(nominal - np.abs(v.dI_amp) > 0)
    assert np.all((v.freq >= f.var_freq[0]) & (v.freq <= f.var_freq[1]))
    # X(0) offsets, rates untouched; noise std and per-seed noise keys
    dx = np.asarray(sc.x0 - base.x0)
    assert np.all(np.abs(dx[:, [0, 4, 5]]) <= f.x0_pos * (1 + eps))
    assert np.all(np.abs(dx[:, 1:4]) <= f.x0_ang * (1 + eps))
    assert np.all(dx[:, 6:] == 0) and np.any(dx[:, :6] != 0)
    np.testing.assert_allclose(
        sc.noise_std[0],
        [0.01, 0.002, 0.002, 0.002, 0.01, 0.01, 0.02, 0.01, 0.01, 0.01, 0.02, 0.02],
        rtol=1e-6,
    )
    assert len({tuple(k) for k in np.asarray(sc.noise_key)}) == N_DRAWS


def test_D_is_bounded_over_the_horizon(draws):
    d = draws[1].disturbance
    t = jnp.linspace(0.0, NOISY.horizon, 8001, dtype=jnp.float32)
    D = jax.jit(jax.vmap(jax.vmap(gust_signal, (None, 0)), (0, None)))(d, t)
    assert np.all(np.isfinite(D))
    assert float(jnp.max(jnp.abs(D))) <= NOISY.d_bound * (1 + 1e-5)
    assert float(jnp.max(jnp.abs(D))) > 0.5 * NOISY.d_bound  # the bound is not vacuous


def test_turbulence_amplitudes_follow_the_dryden_form(draws):
    d, f = draws[1].disturbance, NOISY
    edges = np.geomspace(*f.turb_band, f.n_sines + 1)
    w = np.asarray(d.sin_freq, np.float64)
    assert np.all((w >= edges[:-1] * (1 - 1e-5)) & (w <= edges[1:] * (1 + 1e-5)))
    ratio = np.asarray(d.sin_amp) / np.sqrt(2 * dryden(w, f.turb_tau) * np.diff(edges))
    np.testing.assert_allclose(ratio, ratio[:, :1] * np.ones_like(ratio), rtol=1e-4)
    assert np.all(ratio[:, 0] <= f.turb_sigma[1] * (1 + 1e-5))


def test_float64_draws_the_same_realisation():
    out = sample_scenario(jax.random.key(1), paper_scenario(jnp.float64), NOISY)
    out32 = sample_scenario(jax.random.key(1), paper_scenario(jnp.float32), NOISY)
    floats = [a for a in jax.tree.leaves(out) if jnp.issubdtype(a.dtype, jnp.floating)]
    assert floats and all(a.dtype == jnp.float64 for a in floats)
    for (path, a), b in zip(
        jax.tree_util.tree_flatten_with_path(out)[0], jax.tree.leaves(out32), strict=True
    ):
        np.testing.assert_allclose(a, b, rtol=2e-6, atol=1e-6, err_msg=str(path))


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(gust_amp=(0.6, 0.2)), "gust_amp"),
        (dict(gust_dur=(1.0, 30.0)), "gust_dur"),
        (dict(turb_band=(0.0, 1.0)), "turb_band"),
        (dict(x0_ang=2.0), "x0_ang"),
        (dict(turb_max=-1.0), "turb_max"),
    ],
)
def test_invalid_family_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        DisturbanceFamily(**kwargs)


def test_check_family_keeps_mass_positive():
    base = paper_scenario(jnp.float32)
    check_family(DisturbanceFamily(), base)
    with pytest.raises(ValueError, match="dm_amp"):
        check_family(DisturbanceFamily(dm_amp=(1.0, 3.0)), base)
    check_family(DisturbanceFamily(deterministic=True, dm_amp=(1.0, 3.0)), base)


@settings(max_examples=8, deadline=None)
@given(
    turb_max=st.floats(0.0, 3.0),
    gust_hi=st.floats(0.0, 2.0),
    n_sines=st.integers(0, 12),
    seed=st.integers(0, 2**31 - 1),
)
def test_D_bound_holds_for_any_family(turb_max, gust_hi, n_sines, seed):
    fam = DisturbanceFamily(
        turb_max=turb_max, gust_amp=(0.0, gust_hi), n_sines=n_sines, turb_sigma=(0.5, 2.0)
    )
    d = sample_scenario(jax.random.key(seed), paper_scenario(jnp.float32), fam).disturbance
    t = jnp.linspace(0.0, fam.horizon, 4001, dtype=jnp.float32)
    D = jax.vmap(gust_signal, (None, 0))(d, t)
    assert float(jnp.max(jnp.abs(D))) <= fam.d_bound * (1 + 1e-5) + 1e-6
