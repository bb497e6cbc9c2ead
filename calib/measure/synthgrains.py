"""Synthetic grain piles of known angle: spheres packed on a cone surface (tests and benchmarks).

A second, independent way to make a pile with a known answer: the DEM estimators see real sphere
coordinates, the image methods see their rendered silhouette.
"""

from __future__ import annotations

import math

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
