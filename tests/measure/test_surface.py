"""The free-surface DEM estimator (surface_deg) on grain cones of known angle and on recorded piles.

Figures measured with this code are in the comments; bench/surface.md has the full comparison.
"""

import json
import math

import numpy as np
import pytest
from helpers import DATA

from calib.measure import observables as ob
from calib.measure.synthgrains import grain_cone
from calib.sim.spec import RunSpec


@pytest.mark.parametrize("angle", [25.0, 35.0, 45.0, 55.0])
def test_surface_angle_on_smooth_grain_cones(angle):
    """Expected value: the cone's angle, as the camera route and the exact views give (within 0.2 deg)."""
    g, Rb = grain_cone(angle, 40, jitter=0.3, seed=int(angle))
    s = ob.surface_angles(g, Rb)
    assert s.mean_deg == pytest.approx(angle, abs=0.3)  # measured within 0.17
    assert s.sd_deg < 0.3 and s.se_deg == pytest.approx(s.sd_deg / math.sqrt(8))
    assert len(s.sector_deg) == 8 and all(math.isfinite(a) for a in s.sector_deg)
    sec = ob.sector_angles(g, Rb)
    assert abs(s.mean_deg - sec.mean_deg) < 0.3


def test_surface_angle_turns_with_the_pile():
    """Wedge k follows azimuth 2 pi k / 8: turning the pile by one wedge shifts the list by one."""
    folder = DATA / "large_piles" / "d40_s15485863"
    spec = RunSpec.from_dict(json.loads((folder / "spec.json").read_text()))
    r = spec.apparatus["platform_diameter"] / 2
    g = ob.on_platform(ob.load_npz(folder / "final.npz"), r)
    s = ob.surface_angles(g, r)
    th = 2 * math.pi / 8
    c, sn = math.cos(th), math.sin(th)
    x, y, z = g.xyz.T
    g2 = ob.Grains(np.stack([x * c - y * sn, x * sn + y * c, z], axis=1), g.radius, g.type)
    s2 = ob.surface_angles(g2, r)
    assert np.allclose(np.roll(s.sector_deg, 1), s2.sector_deg, atol=1.0)
    assert abs(s.mean_deg - s2.mean_deg) < 0.3


def test_surface_angle_on_recorded_large_piles_is_near_the_sectors():
    """On the 40-60 grain piles: within 3.5 deg of sector_mean_deg per pile (measured worst 2.8); one
    30-grain pile is 7.0 deg away (its mean profile's linear interval is another stretch: a known limit,
    docs/measurement.md). A smaller SD over the 8 directions than the sectors on most piles (7 of 9)."""
    smaller, n = 0, 0
    for sp in sorted((DATA / "large_piles").glob("*/spec.json")):
        spec = RunSpec.from_dict(json.loads(sp.read_text()))
        r = spec.apparatus["platform_diameter"] / 2
        g = ob.on_platform(ob.load_npz(sp.parent / "final.npz"), r)
        s, sec = ob.surface_angles(g, r), ob.sector_angles(g, r)
        assert math.isfinite(s.mean_deg) and math.isfinite(s.se_deg)
        if not sp.parent.name.startswith("d30_"):
            assert abs(s.mean_deg - sec.mean_deg) < 3.5, sp.parent.name
        smaller += s.sd_deg < sec.sd_deg
        n += 1
    assert n == 9 and smaller >= 6


def test_observables_carry_the_surface_fields():
    g, Rb = grain_cone(35.0, 30)
    obs = ob.PileObservables(
        n_inserted=1,
        n_kept=len(g),
        n_in_funnel=0,
        mass_kept_g=1.0,
        height_mm=1.0,
        bulk_density_kg_m3=1.0,
        sector=ob.sector_angles(g, Rb),
        surface=ob.surface_angles(g, Rb),
    )
    d = obs.to_dict()
    for k in ("surface_deg", "surface_se_deg", "surface_sd_deg", "surface_sector_deg", "sector_mean_deg"):
        assert k in d
    assert d["surface_deg"] == pytest.approx(35.0, abs=0.5)
    empty = ob.surface_angles(ob.Grains(np.zeros((0, 3)), np.zeros(0), np.zeros(0, int)), 0.02)
    assert math.isnan(empty.mean_deg)
