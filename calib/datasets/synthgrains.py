"""Synthetic grain piles of known angle: spheres packed on a cone surface (tests and benchmarks).

Two independent ways to make a pile with a known answer (a round cone, and a cone whose angle changes
around the axis): the DEM estimators see real sphere
coordinates, the image methods see their rendered silhouette.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from calib.measure.observables import Grains


def grain_cone(
    angle_deg: float, grains_across: int, R: float = 1.65e-3, seed: int = 0, jitter: float = 0.0
) -> tuple[Grains, float]:
    """Spheres on a lattice over a cone surface: centres one radius inside the surface along its normal.

    jitter: random radial displacement of each grain, in radii (surface roughness). Returns (grains,
    base radius in m).
    """
    rng = np.random.default_rng(seed)
    d, th = 2 * R, math.radians(angle_deg)
    Rb = grains_across * R
    slant = Rb / math.cos(th)
    pts = []
    for s in np.arange(d / 2, slant, 0.9 * d):
        rs, zs = Rb - s * math.cos(th), s * math.sin(th)
        if rs < 0:
            break
        n = max(1, int(2 * math.pi * rs / (0.9 * d)))
        ph = rng.uniform(0, 2 * math.pi) + 2 * math.pi * np.arange(n) / n
        cr, cz = rs - R * math.sin(th), max(R, zs - R * math.cos(th))
        dn = jitter * R * rng.uniform(-1, 1, size=n)
        pts += [
            (
                (cr + q * math.sin(th)) * math.cos(p),
                (cr + q * math.sin(th)) * math.sin(p),
                max(R, cz + q * math.cos(th)),
            )
            for p, q in zip(ph, dn)
        ]
    xyz = np.array(pts)
    return Grains(xyz, np.full(len(xyz), R), np.ones(len(xyz), int)), Rb


def uneven_cone(
    base_deg: float,
    amp_deg: float,
    mode: int,
    grains_across: int,
    R: float = 1.65e-3,
    seed: int = 0,
    jitter: float = 0.0,
    phase: float = 0.0,
) -> tuple[Grains, float, Callable[[float], float]]:
    """A pile whose flank angle changes around the axis, with a known angle for every view.

    Surface z = H - r tan(alpha(phi)), alpha(phi) = base + amp cos(mode (phi - phase)): one apex at height
    H, the toe at r = H / tan(alpha(phi)) (at the platform's rim, grains_across radii, where alpha is
    smallest). Spheres sit one radius inside the surface along its normal on rings every 0.9 diameters of
    radius, each ring at a random phase; jitter moves each along the normal by up to that many radii.

    Returns (grains, platform radius in m, true(theta)): the angle of the exact silhouette's flank at
    azimuth theta (radians), atan(min over psi of tan(alpha(theta + psi)) / cos(psi)), which for this
    surface is a straight line from the apex to the toe, so it is the answer for any band.
    """
    rng = np.random.default_rng(seed)
    d = 2 * R

    def alpha(phi):
        return np.radians(base_deg + amp_deg * np.cos(mode * (np.asarray(phi) - phase)))

    Rb = grains_across * R
    H = Rb * math.tan(math.radians(base_deg - abs(amp_deg)))
    pts = []
    for r in np.arange(0.0, Rb, 0.9 * d):
        n = max(1, int(2 * math.pi * r / (0.9 * d)))
        ph = rng.uniform(0, 2 * math.pi) + 2 * math.pi * np.arange(n) / n
        a = alpha(ph)
        zs = H - r * np.tan(a)
        q = R * (1.0 + jitter * rng.uniform(-1, 1, size=n))  # depth of the centre below the surface
        cr, cz = r - q * np.sin(a), zs - q * np.cos(a)
        keep = zs > 0
        for p_, c_, z_ in zip(ph[keep], cr[keep], cz[keep]):
            pts.append((c_ * math.cos(p_), c_ * math.sin(p_), max(R, z_)))
    xyz = np.array(pts)
    psi = np.linspace(-math.pi / 2 + 1e-3, math.pi / 2 - 1e-3, 4001)

    def true(theta: float) -> float:
        return math.degrees(math.atan(float(np.min(np.tan(alpha(theta + psi)) / np.cos(psi)))))

    return Grains(xyz, np.full(len(xyz), R), np.ones(len(xyz), int)), Rb, true
