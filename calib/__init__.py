"""snowcal: calibrate DEM contact parameters of cohesive granular materials with LIGGGHTS.

The public API, imported on first use (PEP 562) so that `import calib` stays instant:

    study = calib.load_study("study.toml")
    spec = calib.make_spec(study, {"X0": 1.2e5})
    results = calib.run_batch([spec], study.root / "runs")
    meas = calib.load_measurements("measurements.csv", study=study)
    calib.run_pb(study, calib.make_runner(study)) … calib.optimize(…), or calib.run_route(…)
    calib.diagnose(study, meas), calib.extend(study, meas, "sintering")
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

# public name -> (module, attribute)
_API = {
    "load_study": ("calib.model.study", "load"),
    "Study": ("calib.model.study", "Study"),
    "make_spec": ("calib.sim.spec", "make_spec"),
    "run_batch": ("calib.sim.batch", "run_batch"),
    "load_measurements": ("calib.measure.measurements", "load"),
    "make_runner": ("calib.route", "make_runner"),
    "scan_cohesion": ("calib.route", "scan_cohesion"),
    "run_pb": ("calib.route", "run_pb"),
    "run_ascent": ("calib.route", "run_ascent"),
    "run_ccd": ("calib.route", "run_ccd"),
    "optimize": ("calib.route", "optimize"),
    "run_route": ("calib.route", "run_route"),
    "diagnose": ("calib.validate.diagnose", "run_diagnosis"),
    "extend": ("calib.validate.extend", "extend"),
    "UserError": ("calib.errors", "UserError"),
}

__all__ = sorted(_API)


def __getattr__(name: str):
    if name in _API:
        module, attr = _API[name]
        value = getattr(importlib.import_module(module), attr)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'calib' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_API))
