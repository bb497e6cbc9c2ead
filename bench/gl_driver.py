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
    python bench/gl_driver.py --replay      # the bug on recorded piles, without and with the guard (no DEM)
"""

from __future__ import annotations

import argparse
import contextlib
import io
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
GUARD_CAUGHT: list[bool] = []  # per resampling: did GrainLearning store an invalid num_samples_max


def guarded_regenerate(self, weight, system):
    """GrainLearning's resampling with its sample-count bookkeeping kept valid (see the module docstring)."""
    system.num_samples_max = max(int(system.num_samples_max), int(system.num_samples))
    new = _regenerate(self, weight, system)
    GUARD_CAUGHT.append(int(system.num_samples_max) < int(system.num_samples))
    system.num_samples_max = max(int(system.num_samples_max), int(system.num_samples))
    for _ in range(100):
        if len(new) >= system.num_samples:
            break
        more = self.draw_samples_within_bounds(system, 10 * system.num_samples)
        new = np.vstack([new, more])
    return new[: system.num_samples]


def settings(callback, iterations: int, samples: int, box, target: float, sd: float, expand=EXPAND) -> dict:
    """The filter as this benchmark runs it: one parameter, one observation, GrainLearning's defaults else."""
    return {
        "num_iter": iterations,
        "callback": callback,
        "system": {
            "system_type": DynamicSystem,
            "param_names": ["X0"],
            "param_min": [box[0]],
            "param_max": [box[1]],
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
            "sampling": {"max_num_components": 1, "expand_factor": expand},
        },
        "save_fig": -1,
    }


def diagnostic(target: float):
    """GrainLearning's error diagnostic, normalised by |target| (its own divides by max - min = 0)."""

    def compute_errors(self):
        self.error_array = np.abs(self.system.sim_data[:, 0, 0] - target) / abs(target)
        self.gl_errors.append(float(np.dot(self.error_array, self.inference.posterior)))

    return compute_errors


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

    def counted(self, weight, system):
        new = guarded_regenerate(self, weight, system)
        piles["guard_used"] += GUARD_CAUGHT[-1]
        return new

    BayesianCalibration.compute_errors = diagnostic(target)
    GaussianMixtureModel.regenerate_params = counted
    cal = BayesianCalibration.from_dict(
        settings(run_piles, iterations, samples, (float(x0["low_J_m3"]), float(x0["high_J_m3"])), target, sd)
    )
    cal.run()
    mean = float(np.ravel(cal.system.estimated_params[-1])[0])
    cv = float(np.ravel(cal.system.estimated_params_cv[-1])[0])
    most = float(np.ravel(cal.get_most_prob_params())[0])
    return {"X0_mean": mean, "X0_cv": cv, "X0_most_probable": most, "piles": piles["n"], **piles}


# a failed repeat's piles (tiny preset, target 30 deg, Halton start then one resampling): X0 -> angle deg
REPLAY_1 = {
    6e4: 20.32,
    7e4: 23.57,
    8e4: 26.85,
    9e4: 25.41,
    1e5: 25.88,
    1.1e5: 33.21,
    1.2e5: 30.66,
    1.3e5: 32.53,
}
REPLAY_2 = {100141: 27.98, 113316: 26.63, 114972: 27.79, 115223: 28.45, 119746: 31.78, 134275: 31.13}
REPLAY_2 |= {89039: 25.15, 97706: 24.93}


def replay(guard: bool) -> str:
    """GrainLearning's filter fed the recorded angles (iteration 2 gets the recorded samples back)."""
    calls = []

    def feed(calib):
        table = REPLAY_1 if not calls else REPLAY_2
        if calls:
            calib.system.param_data = np.array(list(table), float).reshape(-1, 1)
            calib.inference.param_data_list[-1] = calib.system.param_data
        calls.append(1)
        y = [table[min(table, key=lambda k: abs(k - x))] for x in calib.system.param_data[:, 0]]
        calib.system.set_sim_data(np.array(y, float).reshape(-1, 1, 1))

    BayesianCalibration.compute_errors = diagnostic(30.0)
    GaussianMixtureModel.regenerate_params = guarded_regenerate if guard else _regenerate
    cal = BayesianCalibration.from_dict(settings(feed, 3, 8, (6e4, 1.4e5), 30.0, 2.5, expand=10))
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            cal.run()
    except ValueError as exc:
        return str(exc)[:60]
    return ""


def synthetic(repeats: int) -> str:
    """Which answer to verify: posterior mean or most probable sample, on a line with tiny-like noise.

    The world: angle = 20.3 + 12 (X0 - 6e4) / 7e4 deg (30 deg at X0 = 116600, near the box's top, as on
    the tiny preset) plus N(0, 1.6) per pile (the tiny preset's 8-view pile SD); 3 iterations x 8 samples.
    """
    world = lambda x: 20.3 + 12.0 * (x - 6e4) / 7e4  # noqa: E731
    errs = []
    for seed in range(repeats):
        rng = np.random.default_rng(seed)

        def piles(calib, rng=rng):
            x = np.asarray(calib.system.param_data)[:, 0]
            y = world(x) + rng.normal(0.0, 1.6, len(x))
            calib.system.set_sim_data(y.reshape(-1, 1, 1))

        BayesianCalibration.compute_errors = diagnostic(30.0)
        GaussianMixtureModel.regenerate_params = guarded_regenerate
        cal = BayesianCalibration.from_dict(settings(piles, 3, 8, (6e4, 1.4e5), 30.0, 2.5))
        with contextlib.redirect_stdout(io.StringIO()):
            cal.run()
        mean, most = cal.system.estimated_params[-1][0], cal.get_most_prob_params()[0]
        errs.append((abs(world(mean) - 30.0), abs(world(most) - 30.0)))
    e = np.array(errs)
    return (
        "  ".join(
            f"{name}: |error| median {np.median(e[:, i]):.2f} deg, RMS {np.sqrt((e[:, i] ** 2).mean()):.2f}"
            for i, name in enumerate(("posterior mean", "most probable"))
        )
        + f"  ({repeats} repeats)"
    )


def main():
    import sys

    if "--synthetic" in sys.argv:
        print(synthetic(int(sys.argv[sys.argv.index("--synthetic") + 1])))
        return
    if "--replay" in sys.argv:  # the mixture's draws are random: count failures over 20 replays
        for guard in (False, True):
            errors = [e for e in (replay(guard) for _ in range(20)) if e]
            print(f"{'guarded' if guard else 'as shipped'}: {len(errors)} of 20 failed", *set(errors))
        return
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
