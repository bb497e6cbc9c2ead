"""Scene understanding and the flank-only method on photos from calib.datasets.synthscene (not synthpile).

The generators here are independent of the one the method was developed on: a platform band of any
brightness (edge-on plate, often to the bottom border), keystone perspective, vignetting, JPEG, a
second profile family with clutter. Figures measured on these seeds are in the comments.
"""

import math

import cv2
import numpy as np
import pytest

from calib.datasets import synthscene as ss
from calib.measure.repose import measure_image


@pytest.fixture(scope="module")
def band_photos():
    return [
        (t, measure_image(img))
        for t, img in ((t, img) for img, t in (ss.analytic_photo(s) for s in range(12)))
    ]


def test_platform_band_of_any_brightness_is_found(band_photos):
    for t, r in band_photos:
        assert r.ok and r.scene["platform_found"], (t, r.warnings)
        assert not any("not visible" in w or "not levelled" in w for w in r.warnings), r.warnings
        assert r.shape == "cone"
    assert {t["bright"] for t, _ in band_photos} == {True, False}
    assert any(t["band_to_bottom"] for t, _ in band_photos)


def test_angles_on_band_photos(band_photos):
    err = np.abs([[r.left_deg - t["left_deg"], r.right_deg - t["right_deg"]] for t, r in band_photos])
    assert err.mean() <= 0.2 and err.max() <= 0.6, np.round(err, 2)


def test_tilt_recovered_without_perspective():
    for s in range(6):
        img, t = ss.analytic_photo(s, perspective=0.0)
        r = measure_image(img)
        assert abs(r.tilt_deg + t["tilt_deg"]) < 0.1, (s, r.tilt_deg, t["tilt_deg"])


@pytest.mark.parametrize("shape", ["frustum", "irregular"])
def test_frustum_and_twin_peaks_detected_and_measured_on_the_flank(shape):
    for s in range(4):
        img, t = ss.analytic_photo(100 + s, shape=shape)
        r = measure_image(img)
        assert r.shape == shape, (s, r.warnings)
        assert any(f"pile shape {shape}" in w for w in r.warnings)
        assert abs(r.left_deg - t["left_deg"]) < 1 and abs(r.right_deg - t["right_deg"]) < 1, (
            s,
            r.left_deg,
            t,
        )


def test_clutter_is_reported_and_left_out():
    kinds = set()
    for s in range(6):
        img, t = ss.clutter_photo(s)
        r = measure_image(img)
        kinds |= {o["kind"] for o in r.scene["objects"]}
        assert r.ok and r.shape == "cone"
        assert abs(r.left_deg - t["left_deg"]) < 0.5 and abs(r.right_deg - t["right_deg"]) < 0.5, (
            s,
            r.warnings,
        )
    assert {"ruler", "funnel", "stray grain"} <= kinds


def test_two_piles_give_no_angle():
    img, _ = ss.clutter_photo(1, objects=())
    H, W = img.shape
    two = np.concatenate([cv2.resize(img, (W // 2, H)), cv2.resize(img, (W // 2, H))], axis=1)
    r = measure_image(two)
    assert not r.ok and math.isnan(r.mean_deg) and any("two piles" in w for w in r.warnings)


def test_pile_cut_by_a_border_keeps_the_other_flank():
    img, t = ss.analytic_photo(3, perspective=0.0)
    r0 = measure_image(img)
    cut = img[:, 420:]  # the left toe leaves the frame
    r = measure_image(cut)
    assert math.isnan(r.left_deg) and math.isnan(r.traditional_deg)
    assert abs(r.right_deg - r0.right_deg) < 0.3 and r.ok
    assert any("cut by the left image border" in w for w in r.warnings)
    top = measure_image(img[int(r0.platform_row - 0.7 * r0.height_px) :, :])  # the apex leaves the frame
    assert not top.ok and math.isnan(top.mean_deg) and any("top image border" in w for w in top.warnings)


def test_debug_overlay_draws_the_scene(tmp_path):
    from calib.measure.repose import save_debug_overlay

    img, _ = ss.clutter_photo(0)
    r = measure_image(img)
    over = cv2.imread(str(save_debug_overlay(r, img, tmp_path / "d.png")))
    orange = (over[..., 0] < 40) & (over[..., 1] > 110) & (over[..., 1] < 170) & (over[..., 2] > 220)
    assert orange.sum() > 200  # the object boxes


def test_dim_pile_on_a_bright_band_tilted():
    """A pile of low contrast (45 grey levels) on a bright band (200), tilted 2 deg: the pile's threshold
    lies below the foreground threshold set by the band, so the whole frame is levelled (not only the rows
    above that threshold); the angles are the cone's."""
    yy, xx = np.mgrid[0:800, 0:1400]
    img = np.full((800, 1400), 50, np.float32)
    img[(yy >= 600) & (yy < 650) & (xx > 300) & (xx < 1100)] = 250
    img[(yy < 600) & (600 - yy < 0.6 * (350 - np.abs(xx - 700)))] = 95
    M = cv2.getRotationMatrix2D((700, 400), 2.0, 1.0)
    img = cv2.warpAffine(img, M, (1400, 800), borderMode=cv2.BORDER_REPLICATE).astype(np.uint8)
    r = measure_image(img)
    truth = math.degrees(math.atan(0.6))
    assert r.tilt_deg == pytest.approx(-2.0, abs=0.05)
    assert r.left_deg == pytest.approx(truth, abs=0.2) and r.right_deg == pytest.approx(truth, abs=0.2)


def test_work_arrays_kept_between_calls_do_not_leak_into_the_next_image():
    """scene keeps its full-frame work arrays between calls: an image measured after others (of another
    size, of the other polarity, on another thread) gives the same result as measured first."""
    import threading

    a, _ = ss.analytic_photo(3)
    b, _ = ss.clutter_photo(5)
    small, _ = ss.analytic_photo(4, size=(700, 400))
    first = measure_image(a).to_dict()
    measure_image(b)
    measure_image(small)
    assert measure_image(a).to_dict() == first
    out = {}
    t = threading.Thread(target=lambda: out.setdefault("r", measure_image(a).to_dict()))
    t.start()
    measure_image(b)
    t.join()
    assert out["r"] == first


def _random_masks(n):
    """Blobs with holes and islands in the holes, speckle, and masks touching every border."""
    rng = np.random.default_rng(11)
    for i in range(n):
        h, w = (int(v) for v in rng.integers(6, 150, 2))
        if i % 3 == 0:
            m = rng.random((h, w)) < rng.uniform(0.1, 0.6)
        else:
            field = cv2.GaussianBlur(rng.random((h, w)).astype(np.float32), (0, 0), rng.uniform(0.4, 3.0))
            m = field > rng.uniform(0.45, 0.55)
        m = m.astype(np.uint8)
        if i % 5 == 0:  # a ring with an island inside its hole
            cy, cx, r = h // 2, w // 2, min(h, w) // 3
            yy, xx = np.ogrid[:h, :w]
            rr = (yy - cy) ** 2 + (xx - cx) ** 2
            m[(rr <= r * r) & (rr >= (r - 2) ** 2)] = 1
            m[(rr < (r - 2) ** 2) & (rr >= (r // 2) ** 2)] = 0
        yield m


def test_components_match_opencv_stats_on_the_same_box():
    """scene.components (labels, then boxes from outer borders and areas per label) gives exactly the
    stats of cv2.connectedComponentsWithStats on the mask's bounding box, for 600 masks."""
    from calib.measure.scene import components

    for m in _random_masks(600):
        n, lab, stats, (x0, y0) = components(m)
        bx, by, bw, bh = cv2.boundingRect(m)
        if bw == 0:
            assert n == 1
            continue
        n2, lab2, st2, _ = cv2.connectedComponentsWithStats(m[by : by + bh, bx : bx + bw], connectivity=8)
        st2 = st2.copy()
        st2[1:, 0] += bx
        st2[1:, 1] += by
        st2[0] = 0
        assert (n, x0, y0) == (n2, bx, by)
        assert np.array_equal(lab, lab2)
        assert np.array_equal(stats, st2)


@pytest.mark.parametrize("tilt", [-4.7, -1.3, 0.31, 2.9])
@pytest.mark.parametrize("blobs", ["inside", "on the borders", "band"])
def test_partial_levelling_equals_the_full_warp_beyond_the_threshold(tilt, blobs):
    """scene.warp_live warps only the rows and columns that can hold |value| > tau: everywhere the full
    warp is beyond tau it gives the same value, and nowhere does it put a value beyond tau that the full
    warp does not have (blobs inside, and touching the borders, where the border is replicated)."""
    from calib.measure.scene import warp_live

    rng = np.random.default_rng(int(100 * tilt) % 97)
    H, W = 400, 700
    d = rng.normal(0, 1.0, (H, W)).astype(np.float32)
    centres = (
        [(200, 350, 60), (120, 250, 8)] if blobs == "inside" else [(0, 30, 25), (380, 690, 30), (150, 0, 20)]
    )
    yy, xx = np.ogrid[:H, :W]
    for cy, cx, r in centres if blobs != "band" else []:
        d[(yy - cy) ** 2 + (xx - cx) ** 2 <= r * r] += rng.choice([-40.0, 40.0])
    if blobs == "band":  # a platform band across the frame: the row margins matter at its edges
        d[250:300] += 40.0
    tau = 6.0
    M = cv2.getRotationMatrix2D((W / 2, H / 2), tilt, 1.0)
    full = cv2.warpAffine(d, M, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    part = warp_live(d, M, tau).copy()
    beyond = np.abs(full) > tau
    assert beyond.sum() > 500
    assert np.allclose(part[beyond], full[beyond], rtol=0, atol=1e-4)
    assert not (np.abs(part[~beyond]) > tau).any()
    if blobs != "on the borders":  # most of the frame is skipped
        assert np.count_nonzero(part) < 0.5 * part.size
