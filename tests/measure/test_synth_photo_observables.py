"""synth's photo-read observables: `angle_traditional_deg` comes from each truth pile's photograph (as the
measurements loader reads it), with its own pooled SD column; the measurements file then loads with it."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from grain_cones import grain_cone

from calib.datasets import synth as SY
from calib.errors import UserError
from calib.measure import measurements as M
from calib.measure import repose
from calib.measure.observables import silhouette
from calib.model.presets import init_study
from calib.model.study import load
from calib.sim.runner import RunResult


def _fake_batch(tmp_path, heights):
    """Truth 'runs' whose silhouettes are rendered (as the runner renders a pile) from cones of grains of
    known heights; no LIGGGHTS here: what is tested is what synth reads from a photo, not a pile."""
    rng = np.random.default_rng(5)
    model = {}

    def batch(specs, runs_dir, **kw):
        out = []
        for i, sp in enumerate(specs):
            img, mm_per_px, row0 = silhouette(grain_cone(rng, heights[i]), 0.021, 0.003)
            d = tmp_path / "runs" / f"r{i}"
            d.mkdir(parents=True)
            cv2.imwrite(str(d / "silhouette.png"), img)
            # what the runner records for the model's prediction (exact silhouette, known platform row)
            model[i] = repose.measure_mask(img > 127, mm_per_px=mm_per_px, platform_row=row0).traditional_deg
            out.append(
                RunResult(
                    key=f"k{i}",
                    status="ok",
                    reason="",
                    run_dir=str(d),
                    seed=sp.seed,
                    np=1,
                    build="",
                    values={},
                    observables={"sector_deg": [30.0] * 8},
                )
            )
        return out

    return batch, model


def test_traditional_angle_is_read_from_each_photo(tmp_path, monkeypatch):
    init_study(tmp_path / "st", "tiny")
    st = load(tmp_path / "st")
    batch, truth = _fake_batch(tmp_path, [0.010, 0.012, 0.016, 0.019])
    monkeypatch.setattr(SY, "run_batch", batch)
    conds = [{"experiment": f"T{t}", "temperature_c": float(t)} for t in (-20, -8)]
    out = tmp_path / "m.csv"
    obs = ("angle_deg", "angle_traditional_deg")
    SY.synth(st, {}, conds, out, replicates=2, noise_deg=0.0, observables=obs)
    m = M.load(out, study=st)
    got = [r.obs["angle_traditional_deg"] for r in m.rows]
    assert len(got) == 4
    for i, g in enumerate(got):
        assert abs(g - truth[i]) < 1.5, (i, g, truth[i])  # the photo's blur and noise: the camera route
    assert max(got) - min(got) > 8  # the piles', not a constant
    sd = {r.sd.get("angle_traditional_deg") for r in m.rows}
    assert len(sd) == 1 and all(math.isfinite(v) and v > 0 for v in sd)  # pooled over the conditions
    assert {r.sd["angle_deg"] for r in m.rows} != sd  # not the flank angle's sd_deg
    with pytest.raises(UserError, match="--observables angle_nope_deg: unknown"):
        SY.synth(st, {}, conds, tmp_path / "x.csv", observables=("angle_deg", "angle_nope_deg"))
