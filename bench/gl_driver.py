"""GrainLearning 2.0.5's iterative Bayesian filter over X0 driving snowcal piles (bench/sample_efficiency).

Runs in GrainLearning's own venv (it needs numpy < 2); every pile goes through bench/gl_piles.py in the
project's venv. One observation (the target angle): GrainLearning's error diagnostic divides by
max(obs) - min(obs) = 0, so it is replaced by |obs| normalisation; a failed pile is given an angle far from
the target (near-zero likelihood) and counted.

    python bench/gl_driver.py STUDY.toml OUT.json --iterations 3 --samples 8 --piles-python PY
"""

from __future__ import annotations

import argparse
import json
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import tomllib
from grainlearning import BayesianCalibration
from grainlearning.dynamic_systems import DynamicSystem

FAR_DEG = 1e3  # the angle given to a failed pile: its likelihood is ~0
REPLICATE0 = 3000  # GrainLearning's piles: replicate indices of their own


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("study")
    ap.add_argument("out")
    ap.add_argument("--iterations", type=int, default=3)
    ap.add_argument("--samples", type=int, default=8)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--piles-python", required=True)
    a = ap.parse_args()
    cfg = tomllib.loads(Path(a.study).read_text())
    target = float(cfg["target"]["angle_deg"])
    sd = float(cfg["target"]["sd_deg"])
    x0 = cfg["parameters"]["X0"]
    piles = {"n": 0, "failed": 0}
    here = Path(__file__).resolve().parent

    def run_piles(calib):
        xs = np.asarray(calib.system.param_data)[:, 0]
        todo = [{"X0": float(x), "replicate": REPLICATE0 + piles["n"] + i} for i, x in enumerate(xs)]
        with tempfile.TemporaryDirectory() as tmp:
            inp, out = Path(tmp) / "in.json", Path(tmp) / "out.json"
            inp.write_text(json.dumps(todo))
            cmd = [a.piles_python, str(here / "gl_piles.py"), a.study, str(inp), str(out), str(a.jobs)]
            subprocess.run(cmd, check=True)
            rows = json.loads(out.read_text())
        piles["n"] += len(rows)
        y = []
        for r in rows:
            ok = r["status"] == "ok" and np.isfinite(r["mean_deg"])
            piles["failed"] += not ok
            y.append(r["mean_deg"] if ok else FAR_DEG)
        calib.system.set_sim_data(np.array(y, float).reshape(len(y), 1, 1))

    def compute_errors(self):
        self.error_array = np.abs(self.system.sim_data[:, 0, 0] - target) / abs(target)
        self.gl_errors.append(float(np.dot(self.error_array, self.inference.posterior)))

    BayesianCalibration.compute_errors = compute_errors
    cal = BayesianCalibration.from_dict(
        {
            "num_iter": a.iterations,
            "callback": run_piles,
            "system": {
                "system_type": DynamicSystem,
                "param_names": ["X0"],
                "param_min": [float(x0["low_J_m3"])],
                "param_max": [float(x0["high_J_m3"])],
                "num_samples": a.samples,
                "obs_data": [[target]],
                "ctrl_data": [0.0],
                "obs_names": ["angle"],
                "sigma_max": 1.0,
                "sigma_tol": 1e-4,
                "inv_obs_weight": [(sd / target) ** 2],
            },
            "inference": {"Bayes_filter": {"ess_target": 0.3}, "sampling": {"max_num_components": 1}},
            "save_fig": -1,
        }
    )
    cal.run()
    best = cal.get_most_prob_params()
    Path(a.out).write_text(json.dumps({"X0": float(np.ravel(best)[0]), "piles": piles["n"], **piles}))


if __name__ == "__main__":
    main()
