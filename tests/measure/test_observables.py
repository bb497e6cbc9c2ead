"""Observables on recorded real piles (tests/data, tiny preset) and on synthetic grain cones of known angle.

Recorded piles (LIGGGHTS 3.8, tiny preset, -np 1, seed 15485863 unless noted):
  pile_x0_1.3e5   X0 = 1.3e5 J/m3, status ok, 314 of 480 grains kept
  pile_x0_1e5     X0 = 1.0e5 J/m3, status ok, 283 kept
  pile_x0_2e5     X0 = 2.0e5 J/m3, seed 15485927 (replicate 1), status ok, 436 kept
  clogged_x0_2e5  X0 = 2.0e5 J/m3, status clogged: all 480 grains stayed in the funnel

  large_piles/    `small`-preset piles scaled up to 40 (and 30, 60) grains across, final.npz only

Image versus coordinates (bench/dem_outline.md): the paper's angle on the silhouette against the same
method on the exact outline of the same spheres, per flank and per pile; figures are by the tests below.
"""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest
from helpers import DATA

from calib.datasets.synthgrains import grain_cone
from calib.measure import observables as ob
from calib.sim import runner
from calib.sim.spec import RunSpec

OK_PILES = ["pile_x0_1.3e5", "pile_x0_1e5", "pile_x0_2e5"]


def _load(name):
    folder = DATA / name
    spec = RunSpec.from_dict(json.loads((folder / "spec.json").read_text()))
    result = json.loads((folder / "result.json").read_text())
    return folder, spec, result


def _kept(name):
    folder, spec, _ = _load(name)
    r_plat = spec.apparatus["platform_diameter"] / 2
    return ob.on_platform(ob.read_vtk(folder / "final.vtk"), r_plat), spec


# ---- a straight-line estimate from the coordinates: line fit to the exact projected outline ---------


def projected_angles(grains: ob.Grains, half_width: float, band=(0.15, 0.92)) -> tuple[float, float]:
    """Left/right flank angles: straight lines through the projected outline within `band` of its height."""
    xs, h = ob.projected_outline(grains, 0.0, half_width / 2000, half_width)
    hm = h.max()
    apex = float(np.median(xs[h >= 0.99 * hm]))
    out = []
    for side in (xs <= apex, xs >= apex):
        sel = side & (h >= band[0] * hm) & (h <= band[1] * hm)
        out.append(math.degrees(math.atan(abs(np.polyfit(xs[sel], h[sel], 1)[0]))))
    return out[0], out[1]


def image_angles(grains: ob.Grains, r_plat: float, thickness: float = 1e-3) -> dict:
    img, mm_per_px, row0 = ob.silhouette(grains, r_plat, thickness)
    return runner.measure_silhouette(img, mm_per_px, row0)


# ---- synthetic grain cones of known angle ---------------------------------------------------------


@pytest.mark.parametrize("angle", [25.0, 35.0, 45.0, 55.0])
def test_synthetic_cone_image_angle(angle):
    g, Rb = grain_cone(angle, 40)
    a = image_angles(g, Rb)
    assert a["left_deg"] == pytest.approx(angle, abs=0.5)
    assert a["right_deg"] == pytest.approx(angle, abs=0.5)
    assert a["mean_deg"] == pytest.approx(angle, abs=0.3)


@pytest.mark.parametrize("angle", [25.0, 35.0, 45.0, 55.0])
def test_synthetic_cone_sector_angle(angle):
    g, Rb = grain_cone(angle, 40)
    s = ob.sector_angles(g, Rb)
    assert len(s.angles_deg) == ob.N_SECTORS
    assert all(math.isfinite(a) for a in s.angles_deg)
    assert s.mean_deg == pytest.approx(angle, abs=1.0)
    assert s.sd_deg < 0.5


@pytest.mark.parametrize("angle", [25.0, 45.0])
def test_synthetic_cone_projected_estimator(angle):
    """The coordinate estimator used below is itself exact on a cone."""
    g, Rb = grain_cone(angle, 40)
    left, right = projected_angles(g, Rb + 0.01)
    assert left == pytest.approx(angle, abs=0.5) and right == pytest.approx(angle, abs=0.5)


def test_small_cones_are_underestimated():
    """Known limitation: a 25 deg cone 13 grains across is only 3 grains tall; both estimators read low.

    Measured: image ~18 deg, sectors ~16 deg. Real tiny-preset piles are of this size: their angles are toys.
    """
    g, Rb = grain_cone(25.0, 13)
    a, s = image_angles(g, Rb), ob.sector_angles(g, Rb)
    assert a["mean_deg"] < 22 and s.mean_deg < 22


# ---- recorded real piles -------------------------------------------------------------------------


def test_recorded_pile_counts_mass_height():
    g, spec = _kept("pile_x0_1.3e5")
    R = spec.material["radius"]
    assert len(g) == 314  # re-recorded on the fixed deck (#11); 317 kept on the deck of f3d2263
    assert np.allclose(g.radius, R)
    mass_g = len(g) * spec.material["density"] * math.pi * (2 * R) ** 3 / 6 * 1000
    assert mass_g == pytest.approx(3.3752, abs=1e-3)
    height_mm = float(np.max(g.xyz[:, 2] + g.radius)) * 1000
    assert height_mm == pytest.approx(16.66, abs=0.01)
    assert height_mm / (2 * R * 1000) == pytest.approx(5.05, abs=0.01)  # five grains tall


def test_measure_on_recorded_pile(tmp_path):
    """runner.measure on the recorded dump reproduces what the run recorded."""
    for name in OK_PILES:
        src, spec, rec = _load(name)
        folder = tmp_path / name
        shutil.copytree(src, folder)
        obs = runner.measure(spec, folder, rec["observables"]["n_inserted"])
        d = obs.to_dict()
        for k in (
            "n_kept",
            "height_mm",
            "mass_kept_g",
            "bulk_density_kg_m3",
            "left_deg",
            "right_deg",
            "sector_mean_deg",
            "discharge_s",
        ):
            assert d[k] == pytest.approx(rec["observables"][k], rel=1e-9), (name, k)
        assert (folder / "silhouette.png").is_file() and (folder / "final.npz").is_file()
        back = ob.load_npz(folder / "final.npz")
        assert len(back) == rec["observables"]["n_inserted"] or len(back) >= d["n_kept"]


def test_bulk_density_against_convex_hull():
    """Bulk density = kept mass / envelope volume; check the volume against the convex hull of the grains."""
    from scipy.spatial import ConvexHull

    for name in OK_PILES:
        g, spec = _kept(name)
        r_plat = spec.apparatus["platform_diameter"] / 2
        vol = ob.pile_volume(g, r_plat)
        # hull of the grain surfaces (centres +- R on six axes) down to the platform
        R = g.radius[:, None]
        shell = np.concatenate([g.xyz + R * e for e in np.vstack([np.eye(3), -np.eye(3)])])
        shell[:, 2] = np.maximum(shell[:, 2], 0.0)
        base = shell.copy()
        base[:, 2] = 0.0
        hull = ConvexHull(np.concatenate([shell, base])).volume
        # the sector envelope follows the rough surface, the hull bridges it: same order, envelope smaller
        assert 0.35 * hull < vol < 1.05 * hull, (name, vol, hull)
        solid = len(g) * math.pi * (2 * spec.material["radius"]) ** 3 / 6
        assert 0.25 < solid / vol < 0.74, (name, solid / vol)  # a packing fraction spheres can have


def test_sector_angles_properties():
    g, spec = _kept("pile_x0_1.3e5")
    r_plat = spec.apparatus["platform_diameter"] / 2
    s = ob.sector_angles(g, r_plat)
    arr = np.array(s.angles_deg)
    good = arr[np.isfinite(arr)]
    assert len(arr) == 8 and len(good) >= 5
    assert s.mean_deg == pytest.approx(good.mean())
    assert s.sd_deg == pytest.approx(good.std(ddof=1))
    # the recorded run's values (regression) of the paper's method on 4 exact views of a 13-grain pile
    rec = _load("pile_x0_1.3e5")[2]["observables"]
    assert s.mean_deg == pytest.approx(rec["sector_mean_deg"], abs=0.01)
    assert s.sd_deg == pytest.approx(rec["sector_sd_deg"], abs=0.01)
    # rotating the pile by one sector (45 deg, plus a little so no grain sits on a boundary) shifts the list
    c, sn = math.cos(math.pi / 4 + 1e-9), math.sin(math.pi / 4 + 1e-9)
    rot = np.array([[c, -sn, 0], [sn, c, 0], [0, 0, 1]])
    g2 = ob.Grains(g.xyz @ rot.T, g.radius, g.type)
    s2 = ob.sector_angles(g2, r_plat)
    assert np.allclose(np.roll(arr, 1), np.array(s2.angles_deg), equal_nan=True, atol=1e-6)


def test_empty_and_on_platform():
    empty = ob.Grains(np.zeros((0, 3)), np.zeros(0), np.zeros(0, int))
    s = ob.sector_angles(empty, 0.02)
    assert all(math.isnan(a) for a in s.angles_deg) and math.isnan(s.mean_deg)
    assert ob.pile_volume(empty, 0.02) == 0.0
    xyz = np.array([[0, 0, 0.001], [0.0205, 0, 0.001], [0.03, 0, 0.001], [0, 0, -0.002], [0, 0, 0.001]])
    g = ob.Grains(xyz, np.full(5, 0.001), np.array([1, 1, 1, 1, 2]))
    kept = ob.on_platform(g, 0.02)
    assert len(kept) == 2  # centre; on the rim within a radius. Not: beyond it, below the top, wrong type


def test_clogged_funnel_grains_are_not_on_the_platform(tmp_path):
    """Grains stuck in the funnel are not part of the pile (mass, height, angles, bulk density)."""
    src, spec, rec = _load("clogged_x0_2e5")
    folder = tmp_path / "clogged"
    shutil.copytree(src, folder)
    obs = runner.measure(spec, folder, 480)
    assert obs.n_in_funnel == 480
    assert obs.n_kept + obs.n_in_funnel <= obs.n_inserted, (obs.n_kept, obs.n_in_funnel)
    assert obs.height_mm < spec.apparatus["outlet_height"] * 1000


def test_read_series_and_discharge():
    folder, spec, rec = _load("pile_x0_1.3e5")
    s = ob.read_series(folder / "series.txt")
    assert s.shape[1] == 7 and len(s) > 50
    assert np.all(np.diff(s[:, 0]) > 0)
    assert s[0, 1] == 480  # all grains inserted at once
    release = runner.release_time(folder)  # printed by the run (#11), not fill_steps * dt
    assert release == pytest.approx(0.2, abs=1e-4)  # the tiny preset's fill_time_s
    t = ob.discharge_time(s, release, 480)
    assert 0 < t < s[-1, 0] - release
    assert t == pytest.approx(rec["observables"]["discharge_s"])
    assert math.isnan(ob.discharge_time(np.zeros((0, 7)), release, 480))


# ---- image against coordinates on real piles ------------------------------------------------------

# bench/dem_outline.md has the figures. Per flank, the paper's angle on the silhouette against the same
# method on the exact outline of the same spheres:
#   tiny recorded piles (13 grains across, 24 flanks):   median 0.43, max 13.4 deg, 62 % within 1 deg
#   large recorded piles (30 and 40 grains across):      LARGE_GOALS below
# The angle itself is not defined to 1 deg per flank: the exact outline sampled half a step to the right
# moves it by up to 2.9 deg on the tiny piles and 2.7 deg at 40 grains (order and interval choices flip
# on a grain-rough outline). The per-flank goal on tiny piles is a strict xfail that documents the
# limit. Straight-line fits agree within 0.3 deg on large piles; on tiny ones see the cone/frustum bounds.
VIEWS = 4
LARGE = DATA / "large_piles"
LARGE_PILES = {30: 2, 40: 6, 60: 1}  # grains across: recorded piles
# |image - exact| goals from the measured figures (bench/dem_outline.md), deg: per flank (median, share
# within 1 deg, worst), and the worst pile mean of 8 flanks
LARGE_GOALS = {
    # measured with the interval slope as a line through the interval's points (#14); before, as mean y':
    # both 30-grain piles re-recorded on the fixed deck (#11, session 5): worst flank 2.14 -> 2.95 deg on
    # d30_s15485863 (pile mean 0.52; line fits within 0.18 deg): bound 2.5 -> 3.5 deg
    30: (0.3, 0.8, 3.5, 0.7),  # measured 0.25, 94 %, 2.95; 0.52 (old deck: 0.16, 94 %, 2.14; 0.16)
    # 40: all six piles re-recorded on the fixed deck (#11, sessions 4-6): worst flank 0.41 -> 3.55 deg
    # on d40_s15485959, 0.92 -> 3.73 on d40_X0_150000 (pile means 0.39, 0.49; line fits within 0.25 deg):
    # bound 3.5 -> 4.0 deg; d40_X2_0.3_X3_0.05 3.47 -> 1.72 (image and exact keep different intervals);
    # d40_s15485927 (session 6) 0.25 -> 0.54
    40: (0.2, 0.85, 4.0, 0.6),  # measured 0.13, 92 %, 3.73; 0.49 (old deck, mean y': 0.13, 92 %, 2.55; 0.28)
    # 60: re-recorded on the fixed deck (#11, session 7, -np 2): worst flank 0.91 -> 0.19 deg
    60: (0.2, 0.85, 3.5, 0.4),  # measured 0.04, 8 of 8, 0.19; 0.01 (old deck: 0.12, 8 of 8, 0.91; 0.01)
}


def _rotated(g: ob.Grains, theta: float) -> ob.Grains:
    c, s = math.cos(theta), math.sin(theta)
    x, y, z = g.xyz.T
    return ob.Grains(np.stack([x * c + y * s, -x * s + y * c, z], axis=1), g.radius, g.type)


def _flank_differences(g0: ob.Grains, spec: RunSpec, rule: str = "cv", shapes: list | None = None):
    """Per flank of VIEWS view directions: (paper's angle, line fit), camera route minus exact outline.
    `shapes`, if given, receives each flank's (camera, outline) pile-shape classes."""
    from calib.measure import repose

    r_plat = spec.apparatus["platform_diameter"] / 2
    out = []
    for k in range(VIEWS):
        g = _rotated(g0, 2 * math.pi * k / (2 * VIEWS))
        img, mm_per_px, row0 = ob.silhouette(g, r_plat, spec.apparatus["platform_thickness"])
        a = repose.measure_mask(img > 127, mm_per_px=mm_per_px, platform_row=row0, order_rule=rule)
        step = mm_per_px / 1000.0
        b = repose.measure_outline(
            *ob.projected_outline(g, 0.0, step, r_plat + 6 * float(np.median(g.radius))),
            resolution=step,
            order_rule=rule,
        )
        for side in ("left", "right"):
            if shapes is not None:
                shapes.append((a.shape, b.shape))
            out.append(
                (
                    getattr(a, f"{side}_deg") - getattr(b, f"{side}_deg"),
                    getattr(a, f"line_{side}_deg") - getattr(b, f"line_{side}_deg"),
                )
            )
    return out


def _tiny_differences(shapes: list | None = None):
    return [d for name in OK_PILES for d in _flank_differences(*_kept(name), shapes=shapes)]


def _large_piles():
    """The recorded piles 30-60 grains across: (name, grains on the platform, spec, recorded result)."""
    for spec_path in sorted(LARGE.glob("*/spec.json")):
        folder = spec_path.parent
        spec = RunSpec.from_dict(json.loads(spec_path.read_text()))
        rec = json.loads((folder / "result.json").read_text())
        g = ob.on_platform(ob.load_npz(folder / "final.npz"), spec.apparatus["platform_diameter"] / 2)
        yield folder.name, g, spec, rec


def test_silhouette_draws_grains_at_their_true_size():
    """OpenCV's anti-aliased disc covers half a pixel too much radius; the renderer draws it smaller."""
    R = 1e-3
    g = ob.Grains(np.array([[3e-4, 0.0, 4e-3]]), np.array([R]), np.array([1]))
    img, mm_per_px, row0 = ob.silhouette(g, 0.01, 1e-3)
    disc = img[: row0 - 1] > 127  # above the platform bar
    assert math.sqrt(disc.sum() / math.pi) * mm_per_px / 1000 == pytest.approx(
        R, rel=0.02
    )  # was 8 % too wide
    top = np.argmax(disc.any(axis=1))
    assert (row0 - top) * mm_per_px / 1000 == pytest.approx(5e-3, abs=mm_per_px / 1000)


def test_a_grain_on_a_flat_top_does_not_take_the_apex():
    """The apex is weighted over the top, not the highest column: one grain on a plateau barely moves it."""
    from calib.measure import repose

    x = np.arange(-300.0, 301.0)
    t = math.tan(math.radians(35))
    h = np.clip((250 - np.abs(x)) * t, 0, 120 * t)
    d = np.abs(x - 60)
    h = np.where(d < 6, np.maximum(h, 120 * t + np.sqrt(np.maximum(36 - d**2, 0))), h)
    r = repose.measure_outline(x, h)
    assert r.left_deg == pytest.approx(35.0, abs=0.01) and r.right_deg == pytest.approx(35.0, abs=0.01)
    assert abs(r.line_left_deg - r.line_right_deg) < 5.0  # 4.5 deg; the highest column's median gave 12.8


def test_projected_outline_is_the_sphere_envelope():
    g = ob.Grains(
        np.array([[0.0, 0.0, 0.001], [0.002, 0.5, 0.003]]), np.array([0.001, 0.001]), np.array([1, 1])
    )
    us, h = ob.projected_outline(g, 0.0, 1e-4, 0.004)
    at = lambda u: h[np.argmin(np.abs(us - u))]  # noqa: E731
    assert at(0.0) == pytest.approx(0.002) and at(0.002) == pytest.approx(0.004)  # depth (y) is ignored
    assert at(0.0005) == pytest.approx(0.001 + math.sqrt(0.001**2 - 0.0005**2))
    assert at(-0.0015) == 0.0 and at(0.0035) == 0.0
    us2, h2 = ob.projected_outline(g, math.pi / 2, 1e-4, 0.6)  # seen along x: the grains are 0.5 m apart
    assert h2.max() == pytest.approx(0.004) and h2[np.argmin(np.abs(us2 - 0.25))] == 0.0


def test_sectors_are_the_paper_method_on_exact_views():
    """Sector k / k + 4 are the right / left flank of the exact outline seen across azimuth 2 pi k / 8."""
    from calib.measure import repose

    g, spec = _kept("pile_x0_1.3e5")
    r_plat = spec.apparatus["platform_diameter"] / 2
    s = ob.sector_angles(g, r_plat)
    step = 2 * float(np.median(g.radius)) / 12
    for k in range(4):
        half = max(r_plat, float(np.max(np.hypot(g.xyz[:, 0], g.xyz[:, 1]) + g.radius))) + 2 * step
        b = repose.measure_outline(*ob.projected_outline(g, 2 * math.pi * k / 8, step, half), resolution=step)
        assert s.angles_deg[k] == pytest.approx(b.right_deg) and s.angles_deg[k + 4] == pytest.approx(
            b.left_deg
        )


def test_image_reproduces_the_exact_outline_on_tiny_piles():
    """The camera route against the coordinates on 13-grain piles: line fits within 2 deg where the pile
    is a cone, the paper's angle within 1 deg at the median (its worst flanks are not defined to 1 deg,
    see the xfail below). A frustum's flank runs from the toe to the shoulder of its flat top; on a
    pile five grains tall the shoulder the camera sees can sit a grain away from the exact one, which
    moves that flank's line fit by up to 9.2 deg (pile_x0_2e5, measured): bounded, not hidden."""
    shapes = []
    d = _tiny_differences(shapes)
    paper = np.abs([p for p, _ in d])
    line = np.abs([q for _, q in d])
    assert len(d) == 2 * VIEWS * len(OK_PILES) and np.all(np.isfinite(paper)) and np.all(np.isfinite(line))
    assert all(a == b for a, b in shapes), shapes  # camera and coordinates agree on the pile's shape
    cone = np.array([a == "cone" for a, _ in shapes])
    assert 0 < cone.sum() < len(cone)  # both kinds are exercised
    # measured on the piles re-recorded on the fixed deck (#11), shape-aware measurement (#14): cone
    # flanks 1.17 worst, all flanks median 0.23 (line), paper's median 0.43; frustum flanks 9.18 worst
    assert line[cone].max() <= 2.0 and np.median(line) <= 0.3, d
    assert line[~cone].max() <= 10.0, d
    assert np.median(paper) <= 1.0, d


@pytest.mark.xfail(
    strict=True,
    reason="issue 3's 1 deg per flank cannot hold on 13-grain tiny piles: the exact "
    "outline sampled half a step to the right moves the paper's angle by up "
    "to 1.3 deg (3.5 with order averaging), the image by up to 13.2 deg (bench/dem_outline.md)",
)
def test_paper_method_within_one_degree_on_every_flank_of_tiny_piles():
    assert max(abs(p) for p, _ in _tiny_differences()) <= 1.0


def test_image_agrees_with_exact_outline_on_large_piles():
    """Issue 3's goal on real piles 30-60 grains across: per flank and per pile, camera route vs
    coordinates."""
    flanks, means, lines = {}, {}, []
    for name, g, spec, rec in _large_piles():
        assert len(g) == rec["observables"]["n_kept"], name
        across = round(spec.apparatus["platform_diameter"] / (2 * spec.material["radius"]))
        d = _flank_differences(g, spec)
        paper = [p for p, _ in d]
        assert np.all(np.isfinite(paper)), name
        flanks.setdefault(across, []).extend(np.abs(paper))
        means.setdefault(across, []).append(abs(float(np.mean(paper))))
        lines.extend(abs(q) for _, q in d)
    assert {k: len(v) // (2 * VIEWS) for k, v in flanks.items()} == LARGE_PILES
    for across, (median, share, worst, pile) in LARGE_GOALS.items():
        v = np.array(flanks[across])
        assert np.median(v) <= median and np.mean(v <= 1.0) >= share and v.max() <= worst, (
            across,
            np.round(v, 2),
        )
        assert max(means[across]) <= pile, (across, means[across])
    assert max(lines) <= 0.3, lines


def test_every_flank_within_one_degree_at_60_grains_with_order_averaging():
    """The literal per-flank goal of issue 3 on the 60-grain pile with `--order-rule average`, where no
    single order's flip decides the angle. On the fixed-deck pile both rules meet it (average 0.61, cv
    0.19 deg); the cv rule once left a flank at 2.8 deg there (old deck, mean-y' slope before #14)."""
    ((name, g, spec, _),) = [p for p in _large_piles() if p[0].startswith("d60_")]
    paper = np.abs([p for p, _ in _flank_differences(g, spec, rule="average")])
    assert paper.max() <= 1.0, (name, np.round(paper, 2))  # measured 0.61 (old deck 0.16)
