"""Repose-angle measurement against synthetic piles of known flank angle (calib.repose, calib.synthpile)."""

import json
import math

import cv2
import numpy as np
import pytest

from calib.datasets.synthpile import make_pile, make_silhouette
from calib.errors import UserError
from calib.measure.repose import measure_image, measure_mask, save_debug_overlay

N_IMAGES = 48


@pytest.fixture(scope="module")
def measured():
    """(truth, result) for N_IMAGES seeded piles: random angles 25-55 deg, all perturbations on."""
    out = []
    for seed in range(N_IMAGES):
        img, truth = make_pile(seed)
        out.append((truth, measure_image(img)))
    return out


def test_accuracy_on_synthetic_piles(measured):
    err = np.array([[r.left_deg - t.left_deg, r.right_deg - t.right_deg] for t, r in measured])
    assert np.all(np.isfinite(err))
    assert np.mean(np.abs(err)) <= 0.3
    assert np.max(np.abs(err)) <= 1.0


def test_set_covers_the_perturbations(measured):
    truths = [t for t, _ in measured]
    angles = [a for t in truths for a in (t.left_deg, t.right_deg)]
    assert min(angles) < 30 and max(angles) > 50
    assert {t.bright for t in truths} == {True, False}
    assert {t.platform_bar for t in truths} == {True, False}
    assert max(abs(t.tilt_deg) for t in truths) > 1.0
    assert sum(abs(t.left_deg - t.right_deg) > 2 for t in truths) > 10


def test_traditional_method_reads_low(measured):
    bias = np.array([r.traditional_deg - (t.left_deg + t.right_deg) / 2 for t, r in measured])
    assert np.mean(bias) < -1.0
    assert np.mean(bias < 0) > 0.9
    line_bias = np.array([r.line_left_deg - t.left_deg for t, r in measured])
    assert np.mean(line_bias) < -0.3  # a straight line through cap and toe also reads low (measured -0.48)


def test_tilt_is_recovered(measured):
    err = [abs(r.tilt_deg + t.tilt_deg) for t, r in measured]  # levelling undoes the camera rotation
    assert max(err) < 0.15


def test_order_selection_is_not_always_the_maximum(measured):
    orders = [o for _, r in measured for o in r.poly_order]
    assert len(set(orders)) > 2 and min(orders) < max(orders)
    assert all(0.99 < r.r2 <= 1 for _, r in measured)


def test_polarity_does_not_matter():
    a = measure_image(make_pile(7, bright=True)[0])
    b = measure_image(make_pile(7, bright=False)[0])
    assert abs(a.left_deg - b.left_deg) < 0.3 and abs(a.right_deg - b.right_deg) < 0.3


@pytest.mark.parametrize("bar", [True, False])
def test_silhouette_mask_with_and_without_platform_bar(bar):
    mask, truth = make_silhouette(36.0, 42.0, platform_bar=bar)
    for hint in (None, truth.platform_row):
        r = measure_mask(mask > 0, mm_per_px=0.5, platform_row=hint)
        assert r.ok and r.warnings == []
        assert abs(r.left_deg - 36.0) < 0.3 and abs(r.right_deg - 42.0) < 0.3
        assert r.platform_row == truth.platform_row
        assert abs(r.height_mm - 0.5 * truth.height_px) < 1.5


def test_steep_narrow_flank_fails_30_percent_rule_with_warning():
    mask, _ = make_silhouette(31.0, 47.0)  # the 47 deg flank spans only ~36 % of the base
    r = measure_mask(mask > 0, mm_per_px=None)
    assert abs(r.left_deg - 31.0) < 0.3 and abs(r.right_deg - 47.0) < 0.5
    assert [w for w in r.warnings if w.startswith("right flank: no linear interval spans 30%")]


def test_scale_from_platform_width():
    mask, truth = make_silhouette(40.0, 40.0, platform_bar=True)
    r = measure_mask(mask > 0, mm_per_px=None, platform_width_mm=200.0)
    assert r.mm_per_px == pytest.approx(200.0 / truth.base_width_px, rel=0.01)
    assert r.height_mm == pytest.approx(r.height_px * r.mm_per_px)


def test_unreadable_and_empty_files_raise(tmp_path):
    with pytest.raises(UserError, match="missing.png"):
        measure_image(tmp_path / "missing.png")
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"")
    with pytest.raises(UserError, match="bad.png"):
        measure_image(bad)
    bad.write_text("not an image")
    with pytest.raises(UserError, match="cannot decode"):
        measure_image(bad)


def test_blank_image_gives_no_number():
    for value in (0, 255):
        r = measure_image(np.full((400, 600), value, np.uint8))
        assert not r.ok and math.isnan(r.left_deg) and math.isnan(r.mean_deg)
        assert any("no pile" in w for w in r.warnings)


def test_noise_only_image_gives_no_pile():
    r = measure_mask(np.zeros((300, 300), bool), mm_per_px=None)
    assert not r.ok and any("no pile" in w for w in r.warnings)


def test_pile_cut_by_border_warns():
    img, _ = make_pile(3, tilt_deg=0.0)
    shifted = np.roll(img, -400, axis=1)[:, :1000]  # move the left toe off the frame
    r = measure_image(shifted)
    assert any("border" in w for w in r.warnings)


def test_too_few_outline_points():
    mask = np.zeros((200, 300), bool)
    mask[150:160, 100:130] = True  # a flat sliver: no flanks to fit
    mask[140:150, 112:118] = True
    r = measure_mask(mask, mm_per_px=None)
    assert any("too few outline points" in w for w in r.warnings)


def test_30_percent_rule_fallback_warns():
    img, truth = make_pile(5)
    r = measure_image(img, min_interval_frac=0.9)
    assert r.ok and math.isfinite(r.left_deg)
    assert any("no linear interval spans 90%" in w for w in r.warnings)


def test_eps_zero_falls_back_to_line_fit():
    r = measure_image(make_pile(5)[0], eps=0.0)
    assert any("straight-line fit" in w for w in r.warnings)
    assert math.isfinite(r.left_deg)


def test_to_dict_is_json_and_has_units():
    r = measure_image(np.zeros((50, 50), np.uint8))
    d = json.loads(json.dumps(r.to_dict()))
    assert d["left_deg"] is None and d["ok"] is False
    for key in (
        "file",
        "left_deg",
        "right_deg",
        "mean_deg",
        "r2",
        "traditional_deg",
        "warnings",
        "line_left_deg",
        "line_right_deg",
        "height_px",
        "height_mm",
        "base_width_px",
        "poly_order",
        "eps",
    ):
        assert key in d


def test_debug_overlay_is_written(tmp_path):
    img, _ = make_pile(2)
    r = measure_image(img)
    out = save_debug_overlay(r, img, tmp_path / "o.png")
    over = cv2.imread(str(out))
    assert over.shape[:2] == img.shape
    red = (over[..., 2] > 200) & (over[..., 0] < 60) & (over[..., 1] < 60)
    assert red.sum() > 500  # the linear intervals are highlighted


# ---- the outline API and the order rules ---------------------------------------------------------


def test_order_average_rule_is_as_accurate_on_synthetic_piles():
    err = []
    for seed in range(16):
        img, truth = make_pile(seed)
        r = measure_image(img, order_rule="average")
        err += [r.left_deg - truth.left_deg, r.right_deg - truth.right_deg]
    err = np.abs(err)
    assert np.all(np.isfinite(err)) and err.mean() <= 0.3 and err.max() <= 1.0


def test_order_weights_are_a_continuous_distribution():
    from calib.measure.repose import order_weights

    rng = np.random.default_rng(3)
    t = np.linspace(-1, 1, 160)
    y = 300 - 200 * np.abs(t - 0.1) + rng.normal(0, 2, t.size)
    w = order_weights(t, y, 6)
    assert w.shape == (6,) and np.all(w >= 0) and w.sum() == pytest.approx(1.0)
    w2 = order_weights(t, y + rng.normal(0, 0.01, t.size), 6)  # a hundredth of a pixel
    assert np.abs(w - w2).max() < 0.02
    assert order_weights(t[:8], y[:8], 6)[0] == 1.0  # too few points for cross-validation: a line


def test_measure_outline_is_unit_free():
    """The same outline in pixels and in metres gives the same angles (eps holds at base width 1000)."""
    from calib.measure.repose import measure_outline

    x = np.arange(0, 600.0)
    h = np.clip(
        np.minimum((x - 50) * math.tan(math.radians(35)), (550 - x) * math.tan(math.radians(42))), 0, None
    )
    h = np.minimum(h, 160.0)
    a = measure_outline(x, h)
    b = measure_outline(x * 1e-4, h * 1e-4, resolution=1e-4)
    assert a.left_deg == pytest.approx(35.0, abs=0.3) and a.right_deg == pytest.approx(42.0, abs=0.3)
    assert b.left_deg == pytest.approx(a.left_deg, abs=1e-6) and b.right_deg == pytest.approx(
        a.right_deg, abs=1e-6
    )
    assert not measure_outline(x[:10], h[:10]).ok


def test_unknown_order_rule_is_a_user_error():
    img, _ = make_pile(0)
    with pytest.raises(UserError, match="order rule"):
        measure_image(img, order_rule="aic")


def test_interval_slope_is_a_line_through_its_points_not_the_fits_chord():
    """On rough straight flanks where cross-validation picks a curved fit, the slope of a linear interval
    is the least-squares line through its outline points: the mean of a polynomial's y' over an interval
    is its chord between the interval's ends, where the fit is least certain (#14: 0.74 deg off on one
    analytic photo with an order-3 fit, a line 0.35). Mean y' gave an RMS error of 0.44 deg here."""
    from calib.datasets.synthpile import pile_profile, roughness
    from calib.measure.repose import measure_outline

    errs, orders, paper = [], [], []
    x = np.arange(0, 800.0)
    for seed in range(30):
        rng = np.random.default_rng(seed)
        h = pile_profile(x, left_deg=30.0, right_deg=30.0, x_left=50, x_right=750, cap_r=30, toe_r=50)
        h = np.where(h > 0, np.maximum(h + roughness(rng, x.size, 1, 12.0, 2.0), 0), 0)
        r = measure_outline(x, h)
        rp = measure_outline(x, h, slope_rule="paper")  # the paper's mean y', kept as an option
        for f, fp in zip((r.left_fit, r.right_fit), (rp.left_fit, rp.right_fit)):
            errs.append(f.angle_deg - 30.0)
            orders.append(f.order)
            paper.append(fp.angle_deg - 30.0)
            assert fp.order == f.order and fp.intervals == f.intervals  # only the slope differs
    assert sum(o >= 3 for o in orders) >= 8  # the case in question: curved fits on a straight flank
    assert math.sqrt(np.mean(np.square(errs))) < 0.35
    assert math.sqrt(np.mean(np.square(paper))) > 0.4  # measured 0.44: the option is the old rule


def test_slope_rule_is_checked_and_reaches_the_cli(tmp_path):
    from click.testing import CliRunner

    from calib.cli import main
    from calib.measure.repose import measure_outline

    with pytest.raises(UserError, match="slope rule"):
        measure_outline(np.arange(10.0), np.ones(10), slope_rule="chord")
    r = CliRunner().invoke(main, ["measure", "--slope-rule", "chord", str(tmp_path / "x.png")])
    assert r.exit_code == 2 and "--slope-rule" in r.output
