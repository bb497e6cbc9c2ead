"""The platform's top is found where the band's exposed top crosses half-way from the background to its
own level, the level the pile's outline is cut at (half its contrast). The foreground threshold (0.15 x
the image's contrast) reached a row or two above a blurred edge, so every photographed pile came out 1-2
px short and its traditional angle about 1 deg low (docs/diagnosis.md). Two ways of making photos with
a known platform row: cones of grains rendered as the runner renders a pile, then degraded as synth
degrades them; and tests/measure/photo_families.py, written without calib's generators."""

from __future__ import annotations

import csv
from pathlib import Path

import cv2
import numpy as np
import photo_families as pf
from grain_cones import grain_cone

from calib.datasets.synth import photo_like
from calib.measure import repose
from calib.measure.observables import silhouette


def test_synth_photos_find_the_rendered_platform_row_and_keep_the_height():
    rng = np.random.default_rng(11)
    rows, trad = [], []
    for _ in range(30):
        img, mm_per_px, row0 = silhouette(grain_cone(rng, rng.uniform(0.008, 0.02)), 0.021, 0.003)
        exact = repose.measure_mask(img > 127, mm_per_px=mm_per_px, platform_row=row0)
        photo = repose.measure_image(photo_like(img, rng))
        rows.append(photo.platform_row - row0)
        trad.append(photo.traditional_deg - exact.traditional_deg)
    rows = np.array(rows)
    # measured here: 28 of 30 exact (the two others: cones whose foot stands in a vertical-walled ring);
    # before, 0 of 30 (1-2 rows high) and the traditional angle 1.0 deg low
    assert np.mean(rows == 0) >= 0.85, rows
    assert abs(np.median(trad)) < 0.3, np.round(trad, 2)


def test_independent_photos_find_the_drawn_platform_row():
    band, dark_poly = [], []
    for seed in range(40):
        img, t = pf.grain_photo(seed, tilt_deg=0.0, size=(600, 400))
        if t["platform"] != "none":
            r = repose.measure_image(img)
            band.append(r.platform_row - t["platform_row"] if r.ok else np.nan)
        img, t = pf.polygon_photo(seed, tilt_deg=0.0, size=(600, 400))
        if t["dark"]:  # a bright polygon is drawn 2 rows into the band, over its top: no clean truth
            r = repose.measure_image(img)
            dark_poly.append(r.platform_row - t["platform_row"] if r.ok else np.nan)
    band, dark_poly = np.array(band), np.array(dark_poly)
    # measured: 24 of 24 exact on grain photos with a band or shelf (before: 6 of 24, the rest 1 row high);
    # dark polygons 22 of 24 within a row (before: the same 22), 15 exact (before 12)
    assert len(band) >= 20 and np.mean(band == 0) >= 0.9, band
    assert len(dark_poly) >= 20 and np.mean(np.abs(dark_poly) <= 1) >= 0.85, dark_poly


def test_real_dem_piles_photographed_keep_their_height():
    """24 silhouettes of settled LIGGGHTS piles (tests/data/dem_silhouettes, two synth sets), their grains
    overhanging the platform's rim, each photographed twice as synth photographs a truth pile."""
    folder = Path(__file__).parents[1] / "data" / "dem_silhouettes"
    index = list(csv.DictReader(open(folder / "index.csv")))
    rng = np.random.default_rng(0)
    rows, trad = [], []
    for r in index:
        sil = cv2.imread(str(folder / r["file"]), cv2.IMREAD_GRAYSCALE)
        for _ in range(2):
            photo = repose.measure_image(photo_like(sil, rng))
            rows.append(photo.platform_row - int(r["platform_row"]))
            trad.append(photo.traditional_deg - float(r["traditional_deg"]))
    # measured: platform rows 0 to +2 in 38 of 48 (median +1), the traditional angle's median error +0.3
    # deg; before: median -2 rows, -1.1 deg
    assert len(rows) == 48 and abs(np.median(rows)) <= 1, rows
    assert abs(np.median(trad)) < 0.6, np.round(trad, 2)
