"""GrainLearning 2.0.5's iterative Bayesian filter over X0 driving snowcal piles (bench/sample_efficiency).

Runs in GrainLearning's own venv (it needs numpy < 2); every pile goes through bench/gl_piles.py in the
project's venv. One observation (the target angle): GrainLearning's error diagnostic divides by
max(obs) - min(obs) = 0, so it is replaced by |obs| normalisation; a failed pile is given an angle far from
the target (near-zero likelihood) and counted.

GrainLearning 2.0.5 bug worked around here (`guarded_regenerate`): `GaussianMixtureModel.regenerate_params`
finds how many Gaussian-mixture draws give `num_samples` inside the bounds by a secant search on a step
function (with a -1e3 penalty below the root); when the posterior sits near a bound (tiny preset, target
30 deg: X0 near the top of the box) the secant diverges and stores a negative `system.num_samples_max`,
and the next resampling calls `gmm.sample(100 * num_samples_max)` -> scikit-learn's "Invalid value for
'n_samples': 1" (it prints n_components). The guard restores `num_samples_max >= num_samples` before each
resampling and tops up with in-bounds draws from the same trained mixture if fewer came back: the proposal
density and the filter are GrainLearning's own, unchanged.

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
from grainlearning.sampling import GaussianMixtureModel

FAR_DEG = 1e3  # the angle given to a failed pile: its likelihood is ~0
REPLICATE0 = 3000  # GrainLearning's piles: replicate indices of their own
# the mixture is trained on floor(EXPAND * num_samples * weight) copies of each sample; GrainLearning's
# default 10 gives no copy to a weight below 1/80 on 8 samples, and one surviving sample makes the
# normalisation 0/0 (NaN into scikit-learn); 100 keeps every sample of weight >= 1/800
EXPAND = 100
_regenerate = GaussianMixtureModel.regenerate_params


def guarded_regenerate(self, weight, system):
    """GrainLearning's resampling with its sample-count bookkeeping kept valid (see the module docstring)."""
    system.num_samples_max = max(int(system.num_samples_max), int(system.num_samples))
    new = _regenerate(self, weight, system)
    system.num_samples_max = max(int(system.num_samples_max), int(system.num_samples))
    for _ in range(100):
        if len(new) >= system.num_samples:
            break
        more = self.draw_samples_within_bounds(system, 10 * system.num_samples)
        new = np.vstack([new, more])
    return new[: system.num_samples]


def calibrate(study: str, iterations: int, samples: int, jobs: int, piles_python: str) -> dict:
    """Run GrainLearning's filter over X0; its posterior mean, its most probable sample, the piles spent."""
    cfg = tomllib.loads(Path(study).read_text())
    target = float(cfg["target"]["angle_deg"])
    sd = float(cfg["target"]["sd_deg"])
    x0 = cfg["parameters"]["X0"]
    piles = {"n": 0, "failed": 0, "guard_used": 0}
    here = Path(__file__).resolve().parent

    def run_piles(calib):
        xs = np.asarray(calib.system.param_data)[:, 0]
        todo = [{"X0": float(x), "replicate": REPLICATE0 + piles["n"] + i} for i, x in enumerate(xs)]
        with tempfile.TemporaryDirectory() as tmp:
            inp, out = Path(tmp) / "in.json", Path(tmp) / "out.json"
            inp.write_text(json.dumps(todo))
            cmd = [piles_python, str(here / "gl_piles.py"), study, str(inp), str(out), str(jobs)]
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

    def counted(self, weight, system):
        piles["guard_used"] += int(system.num_samples_max) < int(system.num_samples)
        return guarded_regenerate(self, weight, system)

    BayesianCalibration.compute_errors = compute_errors
    GaussianMixtureModel.regenerate_params = counted
    cal = BayesianCalibration.from_dict(
        {
            "num_iter": iterations,
            "callback": run_piles,
            "system": {
                "system_type": DynamicSystem,
                "param_names": ["X0"],
                "param_min": [float(x0["low_J_m3"])],
                "param_max": [float(x0["high_J_m3"])],
                "num_samples": samples,
                "obs_data": [[target]],
                "ctrl_data": [0.0],
                "obs_names": ["angle"],
                "sigma_max": 1.0,
                "sigma_tol": 1e-4,
                "inv_obs_weight": [(sd / target) ** 2],
            },
            "inference": {
                "Bayes_filter": {"ess_target": 0.3},
                "sampling": {"max_num_components": 1, "expand_factor": EXPAND},
            },
            "save_fig": -1,
        }
    )
    cal.run()
    mean = float(np.ravel(cal.system.estimated_params[-1])[0])
    cv = float(np.ravel(cal.system.estimated_params_cv[-1])[0])
    most = float(np.ravel(cal.get_most_prob_params())[0])
    return {"X0_mean": mean, "X0_cv": cv, "X0_most_probable": most, "piles": piles["n"], **piles}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("study")
    ap.add_argument("out")
    ap.add_argument("--iterations", type=int, default=3)
    ap.add_argument("--samples", type=int, default=8)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--piles-python", required=True)
    a = ap.parse_args()
    res = calibrate(a.study, a.iterations, a.samples, a.jobs, a.piles_python)
    Path(a.out).write_text(json.dumps(res))


if __name__ == "__main__":
    main()
