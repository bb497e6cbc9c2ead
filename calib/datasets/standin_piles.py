"""Stand-in pile evaluators for the whole diagnosis (run_diagnosis), NOT piles: for tests and benches.

A world maps a RunSpec to a mean repose angle through the contact table the spec's effects leave
(snow-snow cohesion after sintering, grain spread, clump aspect, membrane cohesion) and the apparatus,
and draws one pile's scatter from its seed and spec: a share `rho` of the noise variance is fixed by the
seed (common random numbers: two piles with one seed differ less), the rest by the spec itself. The
evaluator writes spec.json and result.json into the run cache like calib.sim.runner, so everything that
reads the cache (the structural signatures) sees these piles as it would see real ones.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from calib.model.effects.changes import apply_table, base_table
from calib.sim.runner import RunResult
from calib.sim.spec import RunSpec, effect_changes, grains


@dataclass(frozen=True)
class PileWorld:
    """angle(k_snow_J_m3, platform_mm, drop_mm) -> mean angle (deg) of the base model; sd_deg: one pile's
    scatter; rho: the share of its variance its seed fixes; tail_dof: Student-t noise (0: Gaussian)."""

    name: str
    angle: Callable[[float, float, float], float]
    sd_deg: float
    rho: float = 0.5
    tail_dof: int = 0
    spread_deg: float = 6.0  # angle change per unit relative SD of the radius (polydisperse)
    aspect_deg: float = 8.0  # angle change per unit (aspect - 1) (clumps)
    membrane_deg: float = 0.0  # angle change per unit log ratio of membrane to snow cohesion


def _sigmoid_world(k, platform_mm, drop_mm):
    """The tiny apparatus near its cliff: ~17 deg per e-fold of cohesion at 1.3e5 J/m3."""
    x = math.log(max(k, 1.0) / 1.3e5) / 0.35
    return 20.0 + 24.0 / (1.0 + math.exp(-x)) + 0.6 * (platform_mm - 7.0) - 0.05 * (drop_mm - 30.0)


def _log_world(k, platform_mm, drop_mm):
    """A wider platform and a taller fill: a logarithmic response, softer at high drop heights."""
    return (
        24.0
        + 9.0 * math.log(max(k, 1.0) / 1.0e5) * (platform_mm / 9.0) ** 0.5
        - 0.12 * (drop_mm - 40.0)
        + 0.002 * (drop_mm - 40.0) ** 2
    )


WORLDS = {
    "sigmoid": PileWorld("sigmoid", _sigmoid_world, sd_deg=2.5, rho=0.5),
    "log": PileWorld("log", _log_world, sd_deg=3.0, rho=0.3, tail_dof=5, membrane_deg=2.0),
}


def mean_angle(world: PileWorld, spec: RunSpec) -> float:
    """The world's mean angle of one spec (its effects applied through their named changes)."""
    table = base_table(spec.values, spec.material)
    for _, ch in effect_changes(spec):
        table = apply_table(table, ch)
    factor_mm = 1000.0 / 6.0  # the tiny preset's scaling: simulated m -> real mm
    plat = spec.apparatus.get("platform_diameter", 0.042) * factor_mm
    drop = spec.apparatus.get("outlet_height", 0.18) * factor_mm
    a = world.angle(table["cohesion.snow_snow"], plat, drop)
    g = grains(spec)
    r = np.array([getattr(x, "radius", 0.0) for x in g])
    if len(r) > 1:
        a += world.spread_deg * float(np.std(r) / np.mean(r))
    for x in g:
        sph = getattr(x, "spheres", None)
        if sph:
            length = abs(sph[1][0] - sph[0][0]) + 2 * sph[0][3]
            a += world.aspect_deg * (length / (2 * sph[0][3]) - 1.0)
    ratio = table["cohesion.snow_membrane"] / max(table["cohesion.snow_snow"], 1.0)
    base_ratio = spec.material["membrane_cohesion_ratio"]
    if world.membrane_deg and ratio > 0 and base_ratio > 0:
        a += world.membrane_deg * math.log(ratio / base_ratio)
    return a


def _normal(words) -> float:
    h = hashlib.sha256(json.dumps(words, sort_keys=True, default=float).encode()).digest()
    return float(np.random.default_rng(list(h[:16])).standard_normal())


def _draw(world: PileWorld, words) -> float:
    z = _normal(words)
    if world.tail_dof:
        chi = sum(_normal([words, "t", i]) ** 2 for i in range(world.tail_dof))
        z = z / math.sqrt(chi / world.tail_dof) * math.sqrt((world.tail_dof - 2) / world.tail_dof)
    return z


def pile_angle(world: PileWorld, spec: RunSpec, salt=0) -> float:
    """One pile: mean + sd (sqrt(rho) z(seed) + sqrt(1 - rho) z(spec, seed))."""
    own = spec.key_payload()
    z = math.sqrt(world.rho) * _draw(world, [salt, "seed", spec.seed]) + math.sqrt(1 - world.rho) * _draw(
        world, [salt, own]
    )
    return mean_angle(world, spec) + world.sd_deg * z


def evaluator(world: PileWorld, folder: Path, salt=0) -> Callable[[list], list]:
    """runner(specs) -> RunResults, cached in `folder` like the real run cache (spec.json, result.json).
    Thornton-Ning contacts are not modelled: such piles are recorded as failed, with that reason."""
    folder = Path(folder)

    def run(specs):
        out = []
        for spec in specs:
            key = hashlib.sha256(
                json.dumps(spec.key_payload(), sort_keys=True, default=float).encode()
            ).hexdigest()[:20]
            d = folder / key
            if (d / "result.json").is_file():
                out.append(RunResult.from_dict(json.loads((d / "result.json").read_text()), cached=True))
                continue
            d.mkdir(parents=True, exist_ok=True)
            (d / "spec.json").write_text(json.dumps(spec.to_dict(), default=float))
            law = [c.contact.get("normal_model") for _, c in effect_changes(spec)]
            ok = "thornton_ning" not in law
            a = pile_angle(world, spec, salt) if ok else math.nan
            obs = {"sector_mean_deg": a, "mean_deg": a, "left_deg": a, "right_deg": a} if ok else {}
            r = RunResult(
                key=key,
                status="ok" if ok else "crashed",
                reason="" if ok else "stand-in: no Thornton-Ning contact law",
                run_dir=str(d),
                seed=spec.seed,
                np=spec.np,
                build="stand-in",
                values=dict(spec.values),
                observables=obs,
            )
            (d / "result.json").write_text(json.dumps(r.to_dict(), default=float))
            out.append(r)
        return out

    return run
