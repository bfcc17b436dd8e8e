"""The report's worst-seed re-run, in-process in float32 (the CLI's dtype): its in-scan
metrics equal the Monte Carlo chunk program's for the same seeds bit for bit (an independent
program: other lanes, other recorded fields), and every output has one row per seed."""

import numpy as np

import jaxquad as jq
from jaxquad.report import montecarlo
from jaxquad.report.config import load_report_config


def test_worst_rerun_is_the_monte_carlo_of_its_seeds():
    cfg, base = load_report_config(None, {"controllers": ["cmtc"], "sim.duration": 0.4})
    seeds = [11, 5, 7]
    runs = montecarlo.worst_runs(cfg, base, {"cmtc": seeds})["cmtc"]
    assert runs["seeds"] == seeds
    ctrl, params, scenario = jq.make("cmtc", config=base)
    fn = montecarlo._program(ctrl, cfg.disturbance_family(), cfg.sim_config(), ("e",))
    chunk = np.arange(16, dtype=np.int32)  # the seeds among 13 others, at other lanes
    m, _ = fn(chunk, params, scenario)
    n_t = len(runs["t"])
    assert runs["X"].shape == (3, n_t, 12) and runs["u"].shape == (3, n_t, 4)
    assert runs["d"].shape == (3, n_t, 6) and runs["m"].shape == (3, n_t)
    for k, v in runs["metrics"].items():
        assert v.shape[0] == 3, k
        np.testing.assert_array_equal(v, np.asarray(getattr(m, k))[seeds], err_msg=k)
    # three different seeds: three different realisations
    assert len({float(r[-1, 0]) for r in runs["X"]}) == 3
