"""Simulate one parameter set (with replicates), summarise the piles, report derived numbers, export."""

from __future__ import annotations

import json
import math

import numpy as np

from calib.model import physics
from calib.model.study import PARAMETERS, Study, runs_dir
from calib.sim.batch import run_batch
from calib.sim.cache import run_lock, set_aside
from calib.sim.runner import RunResult, load_cached
from calib.sim.spec import make_spec


def simulate(
    study: Study, overrides: dict | None = None, seed: int | None = None, replicates: int = 1, **batch
) -> list[RunResult]:
    """Piles for one parameter set; replicate r uses its own seeds (see study.replicate_seed)."""
    specs = [
        make_spec(study, overrides, seed=seed, replicate=r, seed_rule="replicate") for r in range(replicates)
    ]
    return run_batch(specs, runs_dir(study), **batch)


def summary_row(r: RunResult) -> dict:
    """The fields `snowcal simulate` prints for a run."""
    o = r.observables
    return {
        "seed": r.seed,
        "status": r.status,
        "reason": r.reason,
        "left_deg": o.get("left_deg", math.nan),
        "right_deg": o.get("right_deg", math.nan),
        "mean_deg": o.get("mean_deg", math.nan),
        "sector_mean_deg": o.get("sector_mean_deg", math.nan),
        "sector_sd_deg": o.get("sector_sd_deg", math.nan),
        "traditional_deg": o.get("traditional_deg", math.nan),
        "height_mm": o.get("height_mm", math.nan),
        "bulk_density_kg_m3": o.get("bulk_density_kg_m3", math.nan),
        "mass_kept_g": o.get("mass_kept_g", math.nan),
        "n_kept": o.get("n_kept"),
        "n_inserted": o.get("n_inserted"),
        "discharge_s": o.get("discharge_s", math.nan),
        "values": r.values,
        "warnings": r.notices + r.warnings,
        "cached": r.cached,
        "run_dir": r.run_dir,
        "wall_s": r.wall_s,
        "liggghts_s": r.liggghts_s,
    }


def replicate_stats(results: list[RunResult], column: str = "mean_deg") -> dict:
    """Mean, SD and standard error of the mean over the ok replicates."""
    vals = np.array([r.observables.get(column, math.nan) for r in results if r.status == "ok"], float)
    vals = vals[np.isfinite(vals)]
    n = len(vals)
    return {
        "n_ok": n,
        "n_failed": sum(r.status != "ok" for r in results),
        "mean_deg": float(vals.mean()) if n else math.nan,
        "sd_deg": float(vals.std(ddof=1)) if n > 1 else math.nan,
        "sem_deg": float(vals.std(ddof=1) / math.sqrt(n)) if n > 1 else math.nan,
    }


def equivalent_surface_energy(study: Study, k: float) -> dict:
    """The surface energy gamma (J/m2) equivalent to an SJKR k by the pull-off rule, per type pair."""
    R = study.grain_diameter / 2
    s, m = study.snow, study.membrane
    E = study.snow_youngs_modulus
    e_ss = physics.effective_modulus(E, s["poisson"], E, s["poisson"])
    e_sm = physics.effective_modulus(E, s["poisson"], m["youngs_modulus"], m["poisson"])
    ratio = m["cohesion_ratio"]
    out = {
        "gamma_snow_snow_J_m2": physics.surface_energy_from_sjkr_k(k, R / 2, e_ss),
        "gamma_snow_membrane_J_m2": physics.surface_energy_from_sjkr_k(k * ratio, R, e_sm)
        if ratio > 0
        else 0.0,
        "rule": "pulloff: max Hertz+SJKR attraction = JKR pull-off 1.5 pi W R*, W = 2 gamma "
        "(docs/physics.md)",
    }
    if study.scaling["convention"] == "bond":
        h = study.scaling["factor"]
        out["gamma_snow_snow_real_scale_J_m2"] = out["gamma_snow_snow_J_m2"] / h**2
    return out


def derived_report(study: Study) -> dict:
    """Derived quantities a user checks before running (shown by `snowcal check`)."""
    d = study.grain_diameter
    porosity = physics.implied_porosity(study.snow["bulk_density"], study.snow["ice_density"])
    rep = {
        "equivalent density (kg/m3)": f"{study.particle_density:.2f}",
        "porosity implied by bulk/ice": f"{porosity:.3f}",
        "simulated grain diameter (mm)": f"{d * 1000:.3f}",
        "Young's modulus of snow (MPa)": f"{study.snow_youngs_modulus / 1e6:.2f}",
        "Rayleigh time step (s)": f"{study.rayleigh_timestep:.4g}",
        "time step (s)": f"{study.timestep:.4g}",
        "grains": str(study.n_grains),
        "platform / grain diameter": f"{study.sim_length('platform_diameter') / d:.1f}",
        "outlet / grain diameter": f"{study.sim_length('funnel_outlet_diameter') / d:.1f}",
    }
    gam = equivalent_surface_energy(study, study.values()["X0"])
    # paper's convention: the surface energy is the same at both scales
    sc = physics.scale_system(
        study.snow["grain_diameter"],
        study.scaling["factor"],
        study.particle_density,
        9.81,
        gam["gamma_snow_snow_J_m2"],
        study.snow_youngs_modulus,
        study.apparatus["outlet_height"],
        convention="paper",
        cohesion="gamma",
        nu=study.snow["poisson"],
    )
    rep["Froude real / paper-scaled / actual"] = (
        f"{sc.froude_real:.3g} / {sc.froude_scaled:.3g} / {sc.froude_scaled_actual:.3g}  (docs/physics.md)"
    )
    rep["cohesive Bond number real / scaled"] = f"{sc.bond_real:.3g} / {sc.bond_scaled:.3g}"
    rep["equivalent gamma snow-snow (J/m2)"] = f"{gam['gamma_snow_snow_J_m2']:.4g}"
    return rep


def export_text(study: Study, fmt: str = "liggghts") -> str:
    """The calibrated contact properties as a LIGGGHTS fragment or JSON, with the conventions stated."""
    v = study.values()
    m = study.membrane
    gam = equivalent_surface_energy(study, v["X0"])
    if fmt == "json":
        return (
            json.dumps(
                {
                    "parameters": {PARAMETERS[k][0]: v[k] for k in v},
                    "calibrated": bool(study.calibrated),
                    "cohesion_snow_membrane_J_m3": v["X0"] * m["cohesion_ratio"],
                    "equivalent_surface_energy": gam,
                    "conventions": _CONVENTIONS,
                },
                indent=1,
            )
            + "\n"
        )
    k_sm = v["X0"] * m["cohesion_ratio"]
    source = "calibrated" if study.calibrated else "study values (not yet calibrated)"
    lines = [
        f"# snowcal export of study '{study.name}': {source}",
        "# Types: 1 = snow grains, 2 = membrane (PVC). Contact law:",
        "#   pair_style gran model hertz tangential history cohesion sjkr rolling_friction epsd2 "
        "limitForce on",
        "# Conventions: rolling friction coefficients use LIGGGHTS' lever R* (R/2 snow-snow, R snow-wall);",
        "#   a code using the contact-to-centre distance needs half the snow-snow value.",
        f"#   cohesionEnergyDensity k (J/m3) is SJKR's F = k*A; equivalent gamma snow-snow "
        f"{gam['gamma_snow_snow_J_m2']:.4g} J/m2, snow-membrane {gam['gamma_snow_membrane_J_m2']:.4g} J/m2",
        f"#   ({gam['rule']}).",
        f"#   Grains {study.grain_diameter * 1000:.3f} mm (scaled x{study.scaling['factor']:g}), "
        f"density {study.particle_density:.2f} kg/m3.",
        f"fix m1 all property/global youngsModulus peratomtype "
        f"{study.snow_youngs_modulus!r} {m['youngs_modulus']!r}",
        f"fix m2 all property/global poissonsRatio peratomtype {study.snow['poisson']!r} {m['poisson']!r}",
        f"fix m3 all property/global coefficientRestitution peratomtypepair 2 "
        f"{v['X1']!r} {v['X4']!r} {v['X4']!r} {v['X4']!r}",
        f"fix m4 all property/global coefficientFriction peratomtypepair 2 "
        f"{v['X2']!r} {v['X5']!r} {v['X5']!r} {v['X5']!r}",
        f"fix m5 all property/global coefficientRollingFriction peratomtypepair 2 "
        f"{v['X3']!r} {v['X6']!r} {v['X6']!r} {v['X6']!r}",
        f"fix m6 all property/global cohesionEnergyDensity peratomtypepair 2 "
        f"{v['X0']!r} {k_sm!r} {k_sm!r} 0.0",
    ]
    return "\n".join(lines) + "\n"


_CONVENTIONS = {
    "rolling_friction": "LIGGGHTS epsd2, lever R* (R/2 snow-snow, R snow-wall)",
    "cohesion": "SJKR cohesionEnergyDensity k in J/m3, F = k*A",
    "types": {"1": "snow", "2": "membrane"},
}


def cached_runs(study: Study) -> list[RunResult]:
    """Every finished run in the study's cache (newest last), failed ones included; a run whose record or
    files fail their checksum is set aside (listed with status 'set-aside' and where it went)."""
    folder = runs_dir(study)
    out = []
    for run in sorted((p.parent for p in folder.glob("*/result.json")), key=_mtime):
        res, problem = load_cached(run, retry_failed=False)
        if res is None and problem:
            res = _set_aside(run)
        if res is not None:
            out.append(res)
    return out


def _mtime(run) -> float:
    try:
        return (run / "result.json").stat().st_mtime
    except OSError:
        return math.inf


def _set_aside(run) -> RunResult | None:
    """Set a failing run aside under its lock (a run being re-measured is not judged half-written)."""
    with run_lock(run.parent / f".{run.name}.lock"):
        res, problem = load_cached(run, retry_failed=False)
        if not problem:
            return res
        where, line = set_aside(run, problem)
    values = {k: math.nan for k in PARAMETERS}
    try:
        values.update(json.loads((where / "spec.json").read_text())["values"])
    except (OSError, ValueError, KeyError, TypeError):
        pass
    return RunResult(
        key=run.name,
        status="set-aside",
        reason=line,
        run_dir=str(where),
        seed=0,
        np=0,
        build="",
        values=values,
    )
