"""The DEM-pile angle from the grain coordinates (surface_angles: straight-line fits of each side's exact
outlines over one flank band) on two kinds of synthetic piles with a known answer and on recorded piles.

Figures measured with this code are in the comments; bench/surface.md has the full comparison.
"""

import json
import math

import numpy as np
import pytest
from helpers import DATA

from calib.datasets.synthgrains import grain_cone, uneven_cone
from calib.measure import observables as ob
from calib.sim.spec import RunSpec


def side_truth(true, k, n=8, sub=ob.SUB_VIEWS):
    """Mean true angle over the cameras of side k: flank azimuths pi j / (n / 2 * sub) around 2 pi k / n."""
    m = n // 2 * sub
    return float(
        np.mean([true(math.pi * j / m) for j in range(k * sub - sub // 2, k * sub + (sub + 1) // 2)])
    )


def recorded(folder):
    spec = RunSpec.from_dict(json.loads((folder / "spec.json").read_text()))
    r = spec.apparatus["platform_diameter"] / 2
    return ob.on_platform(ob.load_npz(folder / "final.npz"), r), r


@pytest.mark.parametrize("angle", [25.0, 35.0, 45.0, 55.0])
def test_round_grain_cones_40_grains_across(angle):
    """Expected value: the cone's angle, as the exact views give (measured within 0.16 deg)."""
    g, Rb = grain_cone(angle, 40, jitter=0.3, seed=int(angle))
    s = ob.surface_angles(g, Rb)
    assert s.mean_deg == pytest.approx(angle, abs=0.3)
    assert s.sd_deg < 0.3 and s.se_deg == pytest.approx(s.sd_deg / math.sqrt(8))
    assert len(s.sector_deg) == 8 and all(math.isfinite(a) for a in s.sector_deg)
    assert abs(s.mean_deg - ob.sector_angles(g, Rb).mean_deg) < 0.3


@pytest.mark.parametrize("angle", [25.0, 35.0])
@pytest.mark.parametrize("seed", [0, 1])
def test_round_grain_cones_20_grains_across_scatter_less_than_half(angle, seed):
    """20 grains across (the small preset): within 0.8 deg of the cone (measured -0.5 at worst; the exact
    views read 1.2-4 deg low here) and a side-to-side SD under half of sector_sd_deg (measured 0.2-0.5
    against 1.2-1.9)."""
    g, Rb = grain_cone(angle, 20, jitter=0.3, seed=100 * seed + int(angle) + 20)
    s, sec = ob.surface_angles(g, Rb), ob.sector_angles(g, Rb)
    assert s.mean_deg == pytest.approx(angle, abs=0.8)
    assert s.sd_deg < 0.5 * sec.sd_deg


@pytest.mark.parametrize(
    "base,amp,mode,across,tol",
    [
        (35.0, 4.0, 2, 40, 0.7),  # measured worst side 0.36 deg
        (35.0, 4.0, 3, 40, 0.7),  # 0.34
        (30.0, 3.0, 1, 40, 0.7),  # 0.42
        (35.0, 4.0, 2, 20, 2.0),  # 1.42
        (45.0, 5.0, 2, 20, 2.5),  # 1.79
    ],
)
def test_uneven_cone_each_side_reads_its_own_angle(base, amp, mode, across, tol):
    """A pile whose angle changes around the axis: every side reads the true angle of its own cameras, and
    the side-to-side SD keeps the pile's real asymmetry (ratio to the true SD measured 0.98-1.07): the
    low scatter on round piles is not bought by averaging sides together."""
    g, Rb, true = uneven_cone(base, amp, mode, across, jitter=0.3, seed=across + mode, phase=0.3)
    s = ob.surface_angles(g, Rb)
    want = np.array([side_truth(true, k) for k in range(8)])
    got = np.array(s.sector_deg)
    assert np.max(np.abs(got - want)) < tol
    assert 0.85 < s.sd_deg / np.std(want, ddof=1) < 1.2
    assert np.corrcoef(got, want)[0, 1] > 0.95


def test_one_number_for_every_side_would_fail_the_uneven_cone():
    """The known answer can fail: the pile's mean angle given to every side misses a side by 2.9 deg, where
    the estimator's own sides are within 0.7 deg."""
    g, Rb, true = uneven_cone(35.0, 4.0, 2, 40, jitter=0.3, seed=42, phase=0.3)
    want = np.array([side_truth(true, k) for k in range(8)])
    s = ob.surface_angles(g, Rb)
    assert np.max(np.abs(np.array(s.sector_deg) - want)) < 0.7
    assert np.max(np.abs(np.full(8, s.mean_deg) - want)) > 2.0


def test_surface_angle_turns_with_the_pile():
    """Side k follows azimuth 2 pi k / 8: turning the pile by one side shifts the list by one."""
    g, r = recorded(DATA / "large_piles" / "d40_s15485863")
    s = ob.surface_angles(g, r)
    th = 2 * math.pi / 8
    c, sn = math.cos(th), math.sin(th)
    x, y, z = g.xyz.T
    g2 = ob.Grains(np.stack([x * c - y * sn, x * sn + y * c, z], axis=1), g.radius, g.type)
    s2 = ob.surface_angles(g2, r)
    assert np.allclose(np.roll(s.sector_deg, 1), s2.sector_deg, atol=0.2)
    assert abs(s.mean_deg - s2.mean_deg) < 0.1


def test_small_preset_piles_scatter_halved_against_sector_sd():
    """The 6 recorded small-preset piles (20 grains across, fixed deck): side-to-side SD under half of
    sector_sd_deg on the median pile and under 0.65 of it on every pile (measured, with the interval slope
    as a line through the interval's points: ratios 0.31-0.56, median 0.45; 0.26-0.62, median 0.43 with
    the paper's mean y'), and the pile angle within 3 deg of sector_mean_deg on each and within 1 deg on
    average."""
    ratios, diffs = [], []
    for sp in sorted((DATA / "small_piles").glob("*/spec.json")):
        g, r = recorded(sp.parent)
        s, sec = ob.surface_angles(g, r), ob.sector_angles(g, r)
        assert math.isfinite(s.mean_deg) and math.isfinite(s.se_deg)
        ratios.append(s.sd_deg / sec.sd_deg)
        diffs.append(s.mean_deg - sec.mean_deg)
    assert len(ratios) == 6
    assert np.median(ratios) < 0.5 and max(ratios) < 0.65
    assert max(abs(d) for d in diffs) < 3.0 and abs(np.mean(diffs)) < 1.0


def test_large_piles_near_the_sectors_with_less_scatter():
    """30-60 grains across: within 2.5 deg of sector_mean_deg per pile (measured worst -1.6) and a
    smaller side-to-side SD than the sectors on every pile but at most one."""
    smaller, n = 0, 0
    for sp in sorted((DATA / "large_piles").glob("*/spec.json")):
        g, r = recorded(sp.parent)
        s, sec = ob.surface_angles(g, r), ob.sector_angles(g, r)
        assert abs(s.mean_deg - sec.mean_deg) < 2.5, sp.parent.name
        smaller += s.sd_deg < sec.sd_deg
        n += 1
    assert n == 9 and smaller >= 8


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
    assert len(d["surface_band_mm"]) == 2 and d["surface_band_mm"][0] < d["surface_band_mm"][1]
    empty = ob.surface_angles(ob.Grains(np.zeros((0, 3)), np.zeros(0), np.zeros(0, int)), 0.02)
    assert math.isnan(empty.mean_deg)
