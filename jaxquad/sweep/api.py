"""One call for a whole single-process sweep: :func:`sweep` (what the notebooks run; the
``jaxquad sweep`` command adds resume, shards and processes around the same pieces)."""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import NamedTuple

__all__ = ["SweepOutcome", "sweep"]


class SweepOutcome(NamedTuple):
    space: object  # jaxquad.sweep.Space: parameter names and the (P, D) points
    results: object  # jaxquad.batch.Table: one row per controller x point x seed
    summary: object  # jaxquad.batch.Table: per controller x point (divergence, statistics)
    figure: object  # the sweep's standard matplotlib Figure (heat map, curve or ranking)
    stats: dict  # compile_s, run_s, env_steps, chunks_run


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

    import jaxquad as jq
    from jaxquad.files import atomic_write
    from jaxquad.sweep import outputs, plots
    from jaxquad.sweep import run as runner
    from jaxquad.sweep.sets import make_base, point_sets
    from jaxquad.sweep.space import points, target

    if cfg.sim.dtype == "float64" and not jax.config.jax_enable_x64:
        raise jq.ConfigError(
            "config field 'sim.dtype': 'float64' needs jax_enable_x64: call "
            'jax.config.update("jax_enable_x64", True) first, or use float32'
        )
    space = points(cfg)
    plan = runner.plan(cfg, len(space.values))
    text = outputs.to_toml(outputs.resolved(cfg, base_cfg, plan.chunk))
    family = cfg.disturbance_family()
    for name in cfg.controllers:  # every point valid for every controller, before running
        targets = [
            target(q.name, cfg.controllers, f"parameters[{i}].name")
            for i, q in enumerate(cfg.parameters)
        ]
        point_sets(
            make_base(name, base_cfg, family),
            targets,
            [q.mode for q in cfg.parameters],
            space.values,
        )
    ids = list(range(plan.n_chunks))
    with tempfile.TemporaryDirectory(prefix="jaxquad-sweep-") as tmp:
        if out is None:
            d = Path(tmp)
        else:
            d = Path(out)
            if d.exists() and (not d.is_dir() or any(d.iterdir())):
                raise jq.ConfigError(f"out '{d}': not a new or empty directory")
            d.mkdir(parents=True, exist_ok=True)
            atomic_write(d / "config.toml", text)
        fp = outputs.fingerprint(text)
        stats = runner.run_chunks(cfg, base_cfg, space, d, ids, fp, progress)
        results = outputs.results_table(cfg, space, plan, d, ids)
        summary = outputs.summary_table(results, space.names)
        fig = plots.figure(cfg, space, summary)[1]
        if out is not None:
            rate = stats["env_steps"] / stats["run_s"] if stats["run_s"] else None
            extra = dict(shard="0/1", processes=1, fingerprint=fp, **stats, env_steps_per_s=rate)
            outputs.finish(d, cfg, space, plan, ids, extra)
    return SweepOutcome(space, results, summary, fig, stats)
