"""Stand-in worlds with a known answer for the diagnosis statistics (NOT piles; for tests and benches).

Both have the structure of real measurement sets: one model prediction per condition (the mean of K
replicate model piles), n measured replicate piles per condition, two correlated observables (angle,
height) from the same pile, noisy probe-pair signatures on seeds of their own, and a base response the
calibration has slightly wrong.
  "cliff":     a tanh cliff in the base parameter (secants over a quarter range are far from tangents),
               Gaussian noise with the DEM figures measured on the recorded worlds (angle SD 2.8 deg,
               height 5 %, correlation 0.18 between a pile's angle and height;
               tests/data/hidden_polydisperse).
  "resampled": a saturating exponential response, a different layout, and noise drawn from the recorded
               LIGGGHTS piles' own residual vectors (pile minus its spec's mean), heavy-tailed reading noise.
Effects: catalogued ones the diagnosis is told about ("sintering" bounded, "offset" collinear with the
base, "membrane" two-sided), and two it is not ("u_shape" in temperature, "humid_friction" on a
covariate no candidate reads).
"""

from __future__ import annotations

import glob
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from calib.stats import gls as G

OBS = ("angle_deg", "height_mm")
RECORDED = Path(__file__).resolve().parents[2] / "tests" / "data" / "hidden_polydisperse" / "st" / "runs"


def recorded_residuals(folder: Path = RECORDED) -> np.ndarray:
    """(n, 2) residual vectors (sector_mean_deg, height relative to its spec mean) of recorded piles,
    scaled by sqrt(n/(n-1)) so that they have the piles' own variance."""
    groups: dict = {}
    for d in sorted(glob.glob(str(folder / "*"))):
        try:
            r = json.load(open(Path(d) / "result.json"))
            s = json.load(open(Path(d) / "spec.json"))
        except OSError:
            continue
        if r.get("status") != "ok":
            continue
        o = r["observables"]
        key = json.dumps({k: v for k, v in s.items() if k != "seed"}, sort_keys=True, default=str)
        groups.setdefault(key, []).append([o.get("sector_mean_deg", np.nan), o.get("height_mm", np.nan)])
    out = []
    for v in groups.values():
        a = np.array(v, float)
        a = a[np.all(np.isfinite(a), axis=1)]
        if len(a) >= 2:
            mu = a.mean(0)
            e = (a - mu) * np.sqrt(len(a) / (len(a) - 1))
            e[:, 1] /= mu[1]  # height as a relative residual
            out.append(e)
    if not out:
        raise FileNotFoundError(f"no recorded replicate piles under {folder}")
    return np.vstack(out)


@dataclass
class World:
    kind: str
    temps: np.ndarray
    plat: np.ndarray
    humid: np.ndarray
    n: int  # measured piles per condition
    K: int  # model piles per condition
    theta_true: float
    theta_model: float
    h: float  # base probe step (a quarter of the range)


def world(kind: str = "cliff") -> World:
    if kind == "cliff":
        t = np.array([-18.0, -12, -6, -2, -10, -10])
        p = np.array([7.0, 7, 7, 7, 5.5, 9])
        hu = np.array([40.0, 75, 55, 30, 65, 50])
        return World(kind, t, p, hu, n=4, K=2, theta_true=1.04, theta_model=1.0, h=0.25)
    if kind == "resampled":
        t = np.array([-20.0, -15, -10, -5, -1, -8, -8])
        p = np.array([6.0, 6, 6, 6, 6, 8, 10])
        hu = np.array([60.0, 35, 80, 50, 45, 70, 30])
        return World(kind, t, p, hu, n=3, K=3, theta_true=0.55, theta_model=0.5, h=0.25)
    raise ValueError(kind)


def base_response(w: World, theta, T, P):
    """(..., 2) angle_deg, height_mm of the base model."""
    T, P = np.broadcast_arrays(np.asarray(T, float), np.asarray(P, float))
    if w.kind == "cliff":
        ang = 28.0 + 10.0 * np.tanh((theta - (1.0 - 0.08 * (P - 7.0))) / 0.25)
        hgt = 2.6 + 0.05 * (ang - 30.0) + 0.15 * (P - 7.0)
    else:
        ang = 20.0 + 25.0 * (1.0 - np.exp(-2.0 * theta * P / 7.0))
        hgt = 1.5 + 0.05 * ang * P / 7.0
    return np.stack([ang, hgt], axis=-1)


def effect_change(w: World, name: str, a: float, T, P, H):
    """(..., 2) change of angle and height from an effect at strength a."""
    T, P, H = (np.asarray(x, float) for x in (T, P, H))
    z = np.zeros(T.shape + (2,))
    if a == 0 or name is None:
        return z
    if name == "sintering":
        z[..., 0] = 25.0 * a * (T + 10.0) / 4.0
        z[..., 1] = 0.8 * a * (T + 10.0) / 4.0
    elif name == "offset":
        z[..., 0] = 8.0 * a
        z[..., 1] = 0.4 * a
    elif name == "membrane":
        z[..., 0] = 3.0 * a * (P - 7.0)
        z[..., 1] = -0.5 * a
    elif name == "u_shape":
        u = ((T + 10.0) ** 2 - 36.0) / 36.0
        z[..., 0] = a * u
        z[..., 1] = 0.02 * a * u
    elif name == "humid_friction":
        z[..., 0] = a * (H - 55.0) / 20.0
        z[..., 1] = 0.03 * a * (H - 55.0) / 20.0
    else:
        raise ValueError(name)
    return z


CANDIDATES = {
    "sintering": (0.2, True),
    "offset": (1.0, True),
    "membrane": (1.0, False),
}  # probe step, bounded


class Noise:
    """Per-pile noise of measured and model piles for one world."""

    def __init__(self, w: World):
        self.w = w
        if w.kind == "resampled":
            self.pool = recorded_residuals()

    def model(self, rng, mean, size):
        """(size..., 2) model piles around mean (..., 2)."""
        if self.w.kind == "cliff":
            sd = np.array([2.8, 0.05 * 2.6])
            Cm = np.array([[1, 0.18], [0.18, 1]]) * np.outer(sd, sd)
            e = rng.multivariate_normal(np.zeros(2), Cm, size)
        else:
            e = self.pool[rng.integers(len(self.pool), size=size)]
            e = np.stack([e[..., 0], e[..., 1] * mean[..., 1]], axis=-1)
        return mean + e

    def measured(self, rng, mean, size):
        if self.w.kind == "cliff":
            sd = np.array([2.5, 0.25])
            Cm = np.array([[1, 0.3], [0.3, 1]]) * np.outer(sd, sd)
            return mean + rng.multivariate_normal(np.zeros(2), Cm, size)
        e = self.pool[rng.integers(len(self.pool), size=size)]
        e = np.stack(
            [0.9 * e[..., 0] + 0.8 * rng.standard_t(5, size), e[..., 1] * mean[..., 1] * 1.5], axis=-1
        )
        return mean + e


def simulate(
    rng,
    kind: str = "cliff",
    effect: str | None = None,
    strength: float = 0.0,
    curvature: bool = True,
    probe_reps: int = 2,
    w: World | None = None,
    noise: Noise | None = None,
    probe_noise: bool = True,
):
    """One diagnosis dataset: (CondData, candidates, patterns, truth dict).

    Each candidate carries its per-replicate signatures ("s_reps", (C, m, probe_reps)), as
    calib.validate.signatures gives them, unless probe_noise is False (the interval then takes the
    signature as exact: the interval without the errors-in-variables fit)."""
    w = w or world(kind)
    noise = noise or Noise(w)
    C, n, K = len(w.temps), w.n, w.K
    T, P, H = w.temps, w.plat, w.humid
    truth = base_response(w, w.theta_true, T, P) + effect_change(w, effect, strength, T, P, H)
    y = noise.measured(rng, np.repeat(truth, n, axis=0), C * n)  # (C n, 2)
    f0 = base_response(w, w.theta_model, T, P)
    reps = noise.model(rng, np.repeat(f0[:, None, :], K, axis=1), (C, K))  # (C, K, 2)
    f = reps.mean(axis=1)

    zero = lambda: (
        noise.model(rng, np.repeat(f0[:, None, :], probe_reps, axis=1), (C, probe_reps)) - f0[:, None, :]
    )
    ref_own = zero()  # the probe reference runs: shared by every probe pair, as in calib.validate.signatures

    def pairs(mean_change):
        """Probe minus reference per replicate pair (C, probe_reps, 2); the pair shares seeds, so half of
        each pile's scatter cancels."""
        return mean_change[:, None, :] + np.sqrt(0.5) * (zero() - ref_own)

    def probe(mean_change):
        return pairs(mean_change).mean(axis=1)

    hp = w.h
    up = probe(base_response(w, w.theta_model + hp, T, P) - f0) / hp
    J = up[:, :, None]
    J2 = None
    if curvature:
        dn = probe(base_response(w, w.theta_model - hp, T, P) - f0) / (-hp)
        J = (0.5 * (up + dn))[:, :, None]
        J2 = ((up - dn) / hp)[:, :, None]
    cands = {}
    for name, (step, bounded) in CANDIDATES.items():
        sr = pairs(effect_change(w, name, step, T, P, H)) / step  # (C, R, 2)
        cands[name] = {
            "s": sr.mean(axis=1),
            "s_reps": sr.transpose(0, 2, 1) if probe_noise else None,  # (C, 2, R)
            "nested": True,
            "bounded": bounded,
            "shift": None,
        }
    groups = np.repeat(np.arange(C), n)
    rows = lambda a: np.repeat(a, n, axis=0)
    cd, _ = G.from_rows(
        y,
        rows(f),
        groups,
        rows(J),
        dem_reps=rows(reps.transpose(0, 2, 1)),
        relative=(False, True),
        J2_rows=rows(J2) if J2 is not None else None,
    )
    cd.labels = [f"T{t:g}/P{p:g}" for t, p in zip(T, P)]
    pats = G.pattern_columns(
        {"temperature_c": T.tolist(), "platform_diameter_mm": P.tolist(), "humidity_pct": H.tolist()},
        C,
        2,
        OBS,
    )
    return cd, cands, pats, {"effect": effect, "strength": strength}
