"""The same PTCM runs through every command: ``jaxquad sweep``, ``jaxquad report`` and
``jaxquad.batch.run``, each printing its env-steps/s (docs/performance.md, "The same runs
through every command"). One job at a time; the compilation cache is the CLI's.

    .venv/bin/python -m benchmarks.same_runs [--runs 4096] [--duration 20] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SWEEP = """controllers = ["ptcm"]
seeds = {{start = 0, count = {seeds}}}
chunk = 1

[sim]
duration = {duration}
dtype = "float32"

[[parameters]]
name = "gains.lam.x"
grid = {{start = 4.9, stop = 5.1, num = 8}}
"""

BATCH = """
import sys, time, numpy as np, jaxquad as jq
runs, duration = int(sys.argv[1]), float(sys.argv[2])
ctrl, params, _ = jq.make("ptcm", dtype="float32")
cfg = jq.SimConfig(duration=duration)
for rep in range(2):  # the second call: the compiled program
    t = time.perf_counter()
    jq.batch.run(ctrl, params, seeds=np.arange(runs), cfg=cfg, progress=False)
    dt = time.perf_counter() - t
print(runs * cfg.n_steps / dt)
"""


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=4096, help="a multiple of 8 (the sweep's points)")
    p.add_argument("--duration", type=float, default=20.0)
    p.add_argument("--out", help="keep the outputs here (default: a temporary folder)")
    a = p.parse_args()
    out = Path(a.out or tempfile.mkdtemp(prefix="jaxquad-same-runs-"))
    out.mkdir(parents=True, exist_ok=True)
    cli = [sys.executable, "-m", "jaxquad.cli"]
    (out / "sweep.toml").write_text(SWEEP.format(seeds=a.runs // 8, duration=a.duration))
    rates = {}
    subprocess.run([*cli, "sweep", out / "sweep.toml", "--out", out / "sweep", "--quiet"],
                   check=True, stdout=subprocess.DEVNULL)  # fmt: skip
    rates["jaxquad sweep"] = json.loads((out / "sweep/manifest.json").read_text())
    rates["jaxquad sweep"] = rates["jaxquad sweep"]["env_steps_per_s"]
    subprocess.run([*cli, "report", "--controller", "ptcm", "--seeds", str(a.runs),
                    "--duration", str(a.duration), "--out", out / "report", "--quiet"],
                   check=True, stdout=subprocess.DEVNULL)  # fmt: skip
    rates["jaxquad report"] = json.loads((out / "report/report.json").read_text())["run"][
        "env_steps_per_s"
    ]
    n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={n}")
    t = time.perf_counter()
    r = subprocess.run([sys.executable, "-c", BATCH, str(a.runs), str(a.duration)], env=env,
                       check=True, capture_output=True, text=True)  # fmt: skip
    rates["batch.run"] = float(r.stdout.strip().splitlines()[-1])
    print(f"{a.runs} PTCM runs x {a.duration:g} s ({time.perf_counter() - t:.0f} s for batch.run)")
    for k, v in rates.items():
        print(f"  {k:15s} {v / 1e6:.2f} M env-steps/s")
    print(f"outputs in {out}")


if __name__ == "__main__":
    main()
