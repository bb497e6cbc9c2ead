"""Photos made by other code than calib's generators (tests/measure/photo_families.py) and the package's
analytic photo at tilts up to 10 deg: each flank within 0.6 deg, none refused whose straight part is in
frame, no false tilt on level photos, real tilts levelled; a foot running out of the frame is measured."""

from __future__ import annotations

import math

import numpy as np
import photo_families as pf
import pytest

from calib.datasets.synthscene import analytic_photo
from calib.measure.repose import measure_image

# (generator, seed, tilt) chosen to hold the hard cases: toes to the frame, mid-grey bands, 7-9 deg tilts
CASES = [
    (pf.polygon_photo, 0, 0.0),  # level, toe runs out of the left border
    (pf.polygon_photo, 11, None),  # 7.5 deg, both toes to the frame, band merged with a dark pile
    (pf.polygon_photo, 2, 0.0),  # a dark foot in front of a mid-grey band, level
    (pf.grain_photo, 2, None),  # 8.5 deg, band, a rough outline, toe to the frame
    (pf.grain_photo, 11, None),  # -3.8 deg, a shelf to the bottom border
    (pf.grain_photo, 3, 0.0),  # level shelf
]


def _check(img, truth, tilt=True):
    r = measure_image(img)
    assert r.ok, r.warnings
    for side in ("left", "right"):
        m = getattr(r, f"{side}_deg")
        assert math.isfinite(m), (side, r.warnings)  # the straight flank is in frame: never refused
        assert abs(m - truth[f"{side}_deg"]) <= 0.6, (side, m, truth, r.warnings)
    if truth["level"]:
        assert abs(r.tilt_deg) <= 0.3, r.tilt_deg
    elif tilt:
        assert abs(r.tilt_deg - truth["tilt_deg"]) <= 0.3, (r.tilt_deg, truth["tilt_deg"])
    assert not r.doubtful, r.doubtful
    return r


@pytest.mark.parametrize("gen,seed,tilt", CASES, ids=[f"{g.__name__}-{s}" for g, s, _ in CASES])
def test_independent_photo_families(gen, seed, tilt):
    img, truth = gen(seed, tilt_deg=tilt)
    assert truth["straight_in_frame"]
    _check(img, truth)


@pytest.mark.parametrize("seed", [0, 3])
def test_package_analytic_photo_at_large_tilt(seed):
    img, truth = analytic_photo(500 + seed, max_tilt=10.0)
    truth["level"] = False
    _check(img, truth, tilt=False)  # its keystone moves the platform's slope: only the angles are known


def test_toe_to_frame_is_measured_with_a_lower_bound_base():
    img, truth = pf.polygon_photo(0, tilt_deg=0.0)
    r = _check(img, truth)
    assert r.base_width_lower_bound and math.isnan(r.traditional_deg)
    assert any("base width is a lower bound" in w for w in r.warnings)


def test_flank_cut_by_the_border_is_still_refused():
    """Cropping into the straight part of a flank: that flank gives no angle, the other one does."""
    img, truth = pf.grain_photo(3, tilt_deg=0.0)
    whole = measure_image(img)
    apex_col = int(whole.outline[np.argmin(whole.outline[:, 1]), 0])
    r = measure_image(img[:, apex_col - 150 :])
    assert math.isnan(r.left_deg) and abs(r.right_deg - truth["right_deg"]) <= 0.6
    assert any("pile cut by the left image border" in w for w in r.warnings)


def test_base_off_the_bottom_edge_says_so():
    """A pile whose base runs off the bottom edge: the height is flagged as a lower bound and doubtful."""
    img, truth = pf.polygon_photo(0, tilt_deg=0.0)
    r = measure_image(img[:500])
    assert r.ok and r.height_lower_bound and r.height_px < truth["height_px"]
    assert "platform not visible" in r.doubtful
