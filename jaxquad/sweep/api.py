"""One call for a whole single-process sweep: :func:`sweep` (what the notebooks run; the
``jaxquad sweep`` command adds resume, shards and processes around the same pieces)."""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import NamedTuple

__all__ = ["SweepOutcome", "sweep", "preflight", "OWNED"]

#: files a sweep owns in its DIR (``--force`` removes these and the chunks, nothing else)
OWNED = (
    "results.csv",
    "results.parquet",
    "summary.csv",
    "config.toml",
    "manifest.json",
    "heatmap.png",
    "metric_vs_parameter.png",
    "ranking.png",
)


class SweepOutcome(NamedTuple):
    space: object  # jaxquad.sweep.Space: parameter names and the (P, D) points
    results: object  # jaxquad.batch.Table: one row per controller x point x seed
    summary: object  # jaxquad.batch.Table: per controller x point (divergence, statistics)
    figure: object  # the sweep's standard matplotlib Figure (heat map, curve or ranking)
    stats: dict  # compile_s, run_s, env_steps, chunks_run


def preflight(cfg, base_cfg):
    """``(space, plan, text)`` of a sweep: its points, its chunk plan and its resolved
    ``config.toml`` text, after checking every point for every controller (bad points
    raise :class:`jaxquad.ConfigError` naming the field, before anything is written)."""
    from jaxquad.config import ConfigError
    from jaxquad.config.reference import check_step
    from jaxquad.jobs.record import to_toml
    from jaxquad.sweep import outputs
    from jaxquad.sweep import run as runner
    from jaxquad.sweep.sets import make_base, point_sets
    from jaxquad.sweep.space import points, target

    space = points(cfg)
    plan = runner.plan(cfg, len(space.values))
    try:  # the base's reference against the sweep's own step
        check_step(base_cfg.reference, cfg.sim.dt)
    except ValueError as err:
        raise ConfigError(f"base: {err}") from None
    text = to_toml(outputs.resolved(cfg, base_cfg, plan.chunk))
    family = cfg.disturbance_family()
    for name in cfg.controllers:  # every point valid for every controller
        targets = [
            target(q.name, cfg.controllers, f"parameters[{i}].name", q.tables)
            for i, q in enumerate(cfg.parameters)
        ]
        point_sets(
            make_base(name, base_cfg, family, cfg.sim.dt),
            targets,
            [q.mode for q in cfg.parameters],
            space.values,
        )
    return space, plan, text


def sweep(cfg, base_cfg, out: str | Path | None = None, *, progress: bool = False):
    """Run every chunk of a sweep (``cfg, base_cfg`` from
    :func:`~jaxquad.sweep.parse_sweep_config` or :func:`~jaxquad.sweep.load_sweep_config`)
    in this process and return a :class:`SweepOutcome`.

    ``out=None`` keeps the chunk files in a temporary folder, removed on return; with
    ``out`` (a new or empty directory) the outputs of ``jaxquad sweep --out`` are written
    there (``results.csv``, ``summary.csv``, ``config.toml``, ``manifest.json``, the
    figure, ``chunks/``), so ``jaxquad sweep DIR/config.toml --out DIR --resume`` or
    ``jaxquad merge`` can take over. Bad points raise :class:`jaxquad.ConfigError` before
    anything runs. float64 (``sim.dtype``) needs ``jax_enable_x64``, switched on by you.
    """
    import jax

    from jaxquad.config import ConfigError
    from jaxquad.jobs.outdir import prepare_job
    from jaxquad.jobs.record import fingerprint
    from jaxquad.sweep import outputs, plots
    from jaxquad.sweep import run as runner

    if cfg.sim.dtype == "float64" and not jax.config.jax_enable_x64:
        raise ConfigError(
            "config field 'sim.dtype': 'float64' needs jax_enable_x64: call "
            'jax.config.update("jax_enable_x64", True) first, or use float32'
        )
    space, plan, text = preflight(cfg, base_cfg)
    ids = list(range(plan.n_chunks))
    with tempfile.TemporaryDirectory(prefix="jaxquad-sweep-") as tmp:
        if out is None:
            d = Path(tmp)
        else:
            d = Path(out)
            if d.exists() and (not d.is_dir() or any(d.iterdir())):
                raise ConfigError(f"out '{d}': not a new or empty directory")
            prepare_job(d, text, force=False)
        fp = fingerprint(text)
        stats = runner.run_chunks(cfg, base_cfg, space, d, ids, fp, progress)
        results = outputs.results_table(cfg, space, plan, d, ids)
        summary = outputs.summary_table(results, space.names)
        fig = plots.figure(cfg, space, summary)[1]
        if out is not None:
            extra = dict(shard="0/1", processes=1, fingerprint=fp, **stats)
            outputs.finish(d, cfg, space, plan, ids, extra)
    return SweepOutcome(space, results, summary, fig, stats)
