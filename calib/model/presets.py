"""Built-in studies: `small` (a pile a minute, for trying things) and `paper` (the full-scale apparatus)."""

from __future__ import annotations

import json
from pathlib import Path

from calib.errors import UserError
from calib.model import physics
from calib.model.study import load
from calib.templating import environment

PRESETS = {
    "small": {
        "factor": 6.0,
        # real mm; x6 in the simulation: platform 66 mm (20 grains), outlet 30 mm (9 grains), drop 42 mm
        "app": {
            "platform_diameter_mm": 11.0,
            "platform_thickness_mm": 1.0,
            "funnel_top_diameter_mm": 12.0,
            "funnel_outlet_diameter_mm": 5.0,
            "funnel_height_mm": 8.0,
            "outlet_height_mm": 7.0,
        },
        "n_grains": '"auto"',
        "timeout_s": 900.0,
        "fill_time_s": 0.3,
        "min_time_s": 0.6,
        "max_time_s": 3.0,
        # high end 1.8e5: the highest X0 at which the funnel did not clog with every friction high and
        # restitution low (how it was chosen: docs/history.md)
        "x0": {"value": 1.2e5, "low": 9.0e4, "high": 1.8e5},
        # a target for this toy apparatus, inside the range its piles reach smoothly: the paper's 40.75 deg
        # (a 50 mm platform, about 110 grains across) lies here on the cohesion cliff, at the edge of
        # clogging, where piles scatter by 4-7 deg (docs/calibration.md); the paper preset keeps 40.75
        "target": {
            "angle_deg": 35.0,
            "sd_deg": 2.5,
            "note": "a target for this toy apparatus (the paper's 40.75 deg "
            "lies on its cohesion cliff: docs/calibration.md)",
        },
    },
    "tiny": {
        "factor": 6.0,
        # for tests and CI only: 13 grains across, ~500 grains, seconds per pile; angles are toys
        "app": {
            "platform_diameter_mm": 7.0,
            "platform_thickness_mm": 1.0,
            "funnel_top_diameter_mm": 8.0,
            "funnel_outlet_diameter_mm": 4.5,
            "funnel_height_mm": 5.0,
            "outlet_height_mm": 4.0,
        },
        "n_grains": '"auto"',
        "timeout_s": 600.0,
        "fill_time_s": 0.2,
        "min_time_s": 0.4,
        "max_time_s": 2.0,
        "x0": {"value": 1.0e5, "low": 6.0e4, "high": 1.4e5},
    },
    "paper": {
        "factor": 6.0,
        # the paper's D = 50 mm, H = 100 mm; funnel dimensions are not given in the paper: chosen here
        "app": {
            "platform_diameter_mm": 50.0,
            "platform_thickness_mm": 3.0,
            "funnel_top_diameter_mm": 60.0,
            "funnel_outlet_diameter_mm": 10.0,
            "funnel_height_mm": 40.0,
            "outlet_height_mm": 100.0,
        },
        "n_grains": '"auto"',
        "timeout_s": 86400.0,
        "fill_time_s": 0.8,
        "min_time_s": 2.0,
        "max_time_s": 12.0,
        "x0": {"value": 1.2e5, "low": 9.0e4, "high": 1.5e5},
    },
}


# what every preset shares unless it says otherwise
DEFAULTS = {
    "x2": {"value": 0.5, "low": 0.3, "high": 0.7},
    "x3": {"value": 0.125, "low": 0.05, "high": 0.2},
    "target": {
        "angle_deg": 40.75,
        "sd_deg": 2.5,
        "note": "Eidevaag et al. (2022), -10 C, 455 um grains: mean of 40, 40, 42, 41",
    },
}


def study_text(preset: str, name: str | None = None) -> str:
    """The commented study.toml of a preset."""
    if preset not in PRESETS:
        raise UserError(f"--preset {preset}: unknown preset (known: {', '.join(PRESETS)})")
    p = {**DEFAULTS, **PRESETS[preset]}
    f = p["factor"]
    d = 0.55 * f
    app = p["app"]
    sim = {
        "platform": app["platform_diameter_mm"] * f,
        "platform_d": app["platform_diameter_mm"] * f / d,
        "outlet": app["funnel_outlet_diameter_mm"] * f,
        "outlet_d": app["funnel_outlet_diameter_mm"] * f / d,
        "drop": app["outlet_height_mm"] * f,
    }
    rho = physics.equivalent_density(145.0, 920.0, 0.45)
    return (
        environment()
        .get_template("study.toml.j2")
        .render(
            preset=preset,
            # a JSON string is a TOML basic string: quotes, backslashes and control characters escaped
            name=json.dumps(name or preset, ensure_ascii=False),
            factor=f,
            app=app,
            sim=sim,
            n_grains=p["n_grains"],
            timeout_s=p["timeout_s"],
            fill_time_s=p["fill_time_s"],
            min_time_s=p["min_time_s"],
            max_time_s=p["max_time_s"],
            x0=p["x0"],
            x2=p["x2"],
            x3=p["x3"],
            target=p["target"],
            rho_eq=rho,
            implied_porosity=physics.implied_porosity(145.0, 920.0),
            dt_rayleigh=physics.rayleigh_timestep(d / 2000.0, 10e6, 0.3, rho),
        )
    )


def init_study(folder, preset: str = "small", force: bool = False) -> Path:
    """Write folder/study.toml from a preset (refuses to overwrite without force) and validate it."""
    folder = Path(folder)
    path = folder / "study.toml"
    if path.exists() and not force:
        raise UserError(f"{path}: already exists; pass --force to overwrite or choose another folder")
    text = study_text(preset, name=folder.resolve().name or preset)
    folder.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    load(path)
    return path
