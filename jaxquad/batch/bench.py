"""``jaxquad bench``: closed-loop throughput (env-steps/s), compile time and peak RSS.

One *env-step* is one closed-loop step of one quadrotor: one controller evaluation (PTCM: 7
IT2 adaptive fuzzy systems and 18 reaching-law estimators, i.e. 25 exact Karnik-Mendel type
reductions (y_l and y_r each), 21 bases of 3 rules and 4 of 9; CMTC: the type-1 counterparts
and super-twisting), Eq. 10 and the command filter, one RK4 step of the plant (4 evaluations
of Eq. 6 with the time-varying parameters and disturbances), and the in-scan metrics update,
dt = 1 ms. The batch is a Monte Carlo over seeds of the default disturbance family
(:mod:`jaxquad.plant.family`) run by the batch engine (:func:`jaxquad.batch.run`: chunks, blocks of
``lanes`` runs per device in the lanes layout, all devices at once).
Compile and run are timed separately (``lower(...).compile()``); run times are medians over
``repeats`` warm calls. ``reference``: the trajectory tracked (:data:`REFERENCES`; the
Section 5 helix by default), so the cost of another reference kind can be compared.
"""

from __future__ import annotations

import itertools
import json
import os
import platform
import resource
import statistics
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["bench_one", "run", "per_device_count", "table", "header", "setup", "REFERENCES"]

#: the references of ``jaxquad bench --reference``: ``[reference]`` tables
#: (:mod:`jaxquad.config.reference`), missions of the paper's size and speed
REFERENCES = {
    "helix": {},  # Section 5, closed form (jaxquad.plant.references.helix)
    "hover": {"kind": "hover"},
    "steps": {
        "kind": "steps",
        "points": [[0, 0, 1, 0], [1, 0, 1.5, 0], [1, 1, 2, 0.5], [0, 1, 1.5, 0], [0, 0, 1, 0]],
        "times": [0, 10, 25, 40, 60],
        "blend": 4.0,
    },  # 13 segments of degree 5
    "circle": {"kind": "circle", "climb": 1 / 7},  # the helix as the general form
    "lemniscate": {"kind": "lemniscate", "z0": 1.0},  # 2 harmonics
    "waypoints": {
        "kind": "waypoints",
        "points": [[0, 0, 1, 0], [2, 0, 1.5, 0], [2, 2, 2, 0.5], [0, 2, 2.5, 1.0],
                   [-2, 2, 2, 0.5], [-2, 0, 1.5, 0], [0, -1, 1, 0], [0, 0, 1, 0]],
        "speed": 0.5,
    },  # minimum jerk: 9 segments of degree 5
    # reference families: a mission per run, drawn from its seed (per-run tables)
    "helix_family": {"kind": "helix", "family": True, "radius": [1.5, 2.5]},
    "lemniscate_family": {"kind": "lemniscate", "family": True, "z0": 1.0, "a": [1.5, 2.5],
                          "b": [1.5, 2.5], "period": [30.0, 50.0]},  # 2 harmonics
    "waypoints_family": {"kind": "waypoints", "family": True, "n_points": 5,
                         "speed": 0.5},  # rest-to-rest legs: 9 segments of degree 5
}  # fmt: skip


def _peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def setup(controller: str, dtype, reference: str = "helix"):
    """``(controller, params, scenario)``; the scenario is None (the engine's default, the
    paper's) for the helix."""
    from jaxquad.config import parse_config
    from jaxquad.control.registry import build

    if reference not in REFERENCES:
        raise ValueError(f"reference must be one of {tuple(REFERENCES)}, got {reference!r}")
    dt = "float64" if dtype == jnp.float64 else "float32"
    cfg = parse_config({"sim": {"dtype": dt}, "reference": REFERENCES[reference]})
    return *build(controller, cfg), (None if reference == "helix" else cfg.scenario())


def bench_one(
    controller="ptcm",
    batch=1024,
    steps=200,
    dtype=jnp.float32,
    repeats=3,
    chunk=None,
    dt=1e-3,
    lanes=None,
    reference="helix",
) -> dict:
    """Time one configuration of :func:`jaxquad.batch.run` (a Monte Carlo over ``batch`` seeds
    of the default disturbance family, one gain set, tracking ``reference``, a key of
    :data:`REFERENCES`); compile and run reported separately."""
    from jaxquad import batch as engine
    from jaxquad.plant.family import DisturbanceFamily
    from jaxquad.sim.closed_loop import SimConfig

    ctrl, params, scenario = setup(controller, dtype, reference)
    cfg = SimConfig(dt=dt, duration=steps * dt, windows=((0.0, steps * dt),), decimate=0)
    family = DisturbanceFamily()
    kw = dict(
        cfg=cfg, scenario=scenario, chunk_size=chunk, lanes=lanes, progress=False, dtype=dtype
    )
    seeds = np.arange(batch)
    first = engine.run(ctrl, params, None, seeds, family=family, **kw)
    times = [
        engine.run(ctrl, params, None, seeds, family=family, **kw).info["run_s"]
        for _ in range(repeats)
    ]
    run_s = statistics.median(times)
    info = first.info
    return dict(
        controller=controller,
        reference=reference,
        batch=batch,
        chunk=info["chunk_size"],
        lanes=info["lanes"],
        steps=steps,
        dtype=jnp.dtype(dtype).name,
        devices=info["n_devices"],
        compile_s=round(info["compile_s"], 2),
        run_s=round(run_s, 4),
        env_steps_per_s=batch * steps / run_s,
        peak_rss_mib=round(_peak_rss_mib(), 1),
    )


def table(rows: list[dict]) -> str:
    """The rows as the fixed-width table ``jaxquad bench`` prints."""
    head = (
        f"{'ctrl':5} {'reference':10} {'dtype':7} {'dev':>3} {'batch':>6} {'chunk':>6} "
        f"{'lanes':>5} {'steps':>5} {'compile s':>9} {'run s':>8} {'M env-steps/s':>13} "
        f"{'peak RSS MiB':>12}"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(
            f"{r['controller']:5} {r.get('reference', 'helix'):10} {r['dtype']:7} "
            f"{r['devices']:>3} {r['batch']:>6} "
            f"{r['chunk']:>6} {r['lanes']:>5} {r['steps']:>5} "
            f"{r['compile_s']:>9.2f} {r['run_s']:>8.3f} "
            f"{r['env_steps_per_s'] / 1e6:>13.3f} {r['peak_rss_mib']:>12.0f}"
        )
    return "\n".join(lines)


def run(
    controllers, batches, chunks, dtypes, steps, repeats, lanes=None, references=("helix",)
) -> list[dict]:
    rows = []
    for c, ref in itertools.product(controllers, references):
        for dt in dtypes:
            for b in batches:
                for ch, ln in itertools.product(chunks or [None], lanes or [None]):
                    if ch is not None and ch > b:
                        continue
                    r = bench_one(c, b, steps, dt, repeats, ch, lanes=ln, reference=ref)
                    print(table([r]).splitlines()[-1], flush=True)
                    rows.append(r)
    return rows


def per_device_count(devices, **opts) -> list[dict]:
    """:func:`run` once per device count in ``devices`` (each in a subprocess with the XLA
    host-device flag, since the device count is fixed when JAX starts); ``opts``: the
    keyword arguments of :func:`run` (``dtypes`` as names, ``"float32"`` / ``"float64"``)."""
    rows = []
    for n in devices:
        env = dict(os.environ)
        if jax.default_backend() == "cpu":
            env["XLA_FLAGS"] = (
                env.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={n}"
            ).strip()
        cmd = [sys.executable, "-m", "jaxquad.batch.bench", json.dumps(opts)]
        out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
        if out.returncode != 0:
            raise RuntimeError(
                out.stderr.strip().splitlines()[-1] if out.stderr else "bench failed"
            )
        rows.extend(json.loads(out.stdout.strip().splitlines()[-1]))
    return rows


def header() -> str:
    return (
        f"jaxquad bench on {platform.machine()} {os.cpu_count()} cores, JAX {jax.__version__}, "
        f"backend {jax.default_backend()}\n" + __doc__.split("\n\n")[1].replace("\n", " ")
    )


if __name__ == "__main__":  # worker: one device count, rows as JSON on the last line
    a = json.loads(sys.argv[1])
    if "float64" in a["dtypes"]:
        jax.config.update("jax_enable_x64", True)
    dts = [jnp.float64 if d == "float64" else jnp.float32 for d in a["dtypes"]]
    print(json.dumps(run(**{**a, "dtypes": dts})))
