"""The measurements CSV and the mapping of conditions onto RunSpecs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import DATA

from calib.errors import UserError
from calib.measure import measurements as M
from calib.model.presets import init_study
from calib.model.study import load
from calib.sim import conditions as C


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    d = tmp_path_factory.mktemp("meas")
    init_study(d / "st", "tiny")
    return load(d / "st")


def write(tmp_path, text, name="m.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_load_rows_covariates_and_sd(tmp_path, study):
    p = write(
        tmp_path,
        "experiment,temperature_c,substrate,angle_deg,sd_deg,height_mm,humidity_pct,operator\n"
        "a,-10,pvc,40.5,2.0,3.1,55,ann\n"
        "b,-4,,42,,,60,bo\n",
    )
    m = M.load(p, study=study)
    assert [r.experiment for r in m.rows] == ["a", "b"]
    assert m.rows[0].conditions["temperature_c"] == -10 and m.rows[0].conditions["substrate"] == "pvc"
    assert math.isnan(m.rows[1].conditions["platform_diameter_mm"])
    assert m.rows[0].covariates == {"humidity_pct": 55.0, "operator": "ann"}
    assert m.rows[0].sd == {"angle_deg": 2.0, "angle_left_deg": 2.0, "angle_right_deg": 2.0}
    assert m.observables == ["angle_deg", "height_mm"]
    assert set(m.varied_columns()) == {"temperature_c", "substrate", "humidity_pct", "operator"}


@pytest.mark.parametrize(
    "text,match",
    [
        ("experiment,temperature_c\na,-5\n", "no usable observation"),
        ("temperature_c,angle_deg\n-5,40\n", "experiment"),
        ("experiment,angle_deg\na,abc\n", "line 2 angle_deg"),
        ("experiment,angle_deg\na,95\n", "line 2 angle_deg"),
        ("experiment,angle_deg\na,\n", "line 2: no observation"),
        ("experiment,angle_deg,temperature_c\na,40,5\n", "line 2 temperature_c"),
        ("experiment,angle_deg,platform_diameter_mm\na,40,1\n", "line 2 platform_diameter_mm"),
        ("experiment,angle_deg,particle_diameter_mm\na,40,2\n", "line 2 particle_diameter_mm"),
        ("experiment,angle_deg,clogged\na,40,maybe\n", "line 2 clogged"),
        ("experiment,image\na,nothere.png\n", "line 2 image"),
        ("experiment,angle_deg,sd_volume\na,40,1\n", "sd_volume"),
    ],
)
def test_bad_input_names_row_and_column(tmp_path, study, text, match):
    with pytest.raises(UserError, match=match):
        M.load(write(tmp_path, text), study=study)


def test_image_is_measured_and_blank_image_refused(tmp_path, study):
    import cv2

    from calib.datasets.synthpile import make_pile

    img, truth = make_pile(3, left_deg=38.0, right_deg=36.0)
    cv2.imwrite(str(tmp_path / "pile.png"), img)
    cv2.imwrite(str(tmp_path / "blank.png"), np.full((200, 300), 128, np.uint8))
    m = M.load(write(tmp_path, "experiment,image\na,pile.png\n"), study=study)
    assert abs(m.rows[0].obs["angle_deg"] - 37.0) < 3.0
    with pytest.raises(UserError, match="line 2 image: blank.png is unmeasurable"):
        M.load(write(tmp_path, "experiment,image\na,blank.png\n"), study=study)


def test_conditions_map_to_spec(study):
    f = study.scaling["factor"]
    base = C.spec_for(study, {})
    s = C.spec_for(
        study,
        {
            "platform_diameter_mm": 8.0,
            "drop_height_mm": 5.0,
            "particle_diameter_mm": 0.5,
            "temperature_c": -3.0,
            "substrate": "steel",
        },
        effects={"sintering": {"slope_per_C": 0.05, "T_ref_C": -10.0}},
    )
    assert s.apparatus["platform_diameter"] == pytest.approx(8.0e-3 * f)
    assert s.apparatus["outlet_height"] == pytest.approx(5.0e-3 * f)
    assert s.material["radius"] == pytest.approx(0.5e-3 * f / 2)
    assert s.sim["dt"] < base.sim["dt"]  # smaller grains, smaller step
    assert s.sim["n_grains"] != base.sim["n_grains"]  # auto grain count follows the platform
    assert s.conditions == {"temperature_c": -3.0}  # only what the effect reads
    # a base-model spec ignores temperature: one cache entry for all temperatures
    assert (
        C.spec_for(study, {"temperature_c": -3.0}).key_payload()
        == C.spec_for(study, {"temperature_c": -9.0}).key_payload()
    )


def test_to_real_scaling():
    assert M.to_real("height_mm", 60.0, 6.0) == 10.0
    assert M.to_real("mass_g", 216.0, 6.0) == pytest.approx(1.0)
    assert M.to_real("angle_deg", 40.0, 6.0) == 40.0


def test_cli_bad_input_exits_2(tmp_path, study):
    from click.testing import CliRunner

    from calib.cli import main as g

    bad = write(tmp_path, "experiment,temperature_c\na,-5\n")
    for args in (
        ["compare", "--study", str(study.root), "--measurements", str(bad)],
        ["diagnose", "--study", str(study.root), "--measurements", str(bad)],
        ["extend", "--study", str(study.root), "--add", "magic", "--measurements", str(bad)],
    ):
        res = CliRunner().invoke(g, args)
        assert res.exit_code == 2, res.output
        assert "error:" in res.output
    good = write(tmp_path, "experiment,angle_deg\na,40\n", "g.csv")
    res = CliRunner().invoke(
        g, ["diagnose", "--study", str(study.root), "--measurements", str(good), "--effects", "magic"]
    )
    assert res.exit_code == 2 and "unknown" in res.output
    res = CliRunner().invoke(g, ["effects"])
    assert res.exit_code == 0 and "sintering" in res.output


def _doubt_csv(tmp_path):
    """Two photos of the report study: T-2-r1 (paper angle far from its line fits) and T-18-r1 (agree)."""
    src = DATA / "report_study" / "m_sinter_images"
    (tmp_path / "img").mkdir()
    for n in ("T-2-r1", "T-18-r1"):
        (tmp_path / "img" / f"{n}.png").write_bytes((src / f"{n}.png").read_bytes())
    p = tmp_path / "m.csv"
    p.write_text("experiment,image,sd_deg\nT-2-r1,img/T-2-r1.png,2.0\nT-18-r1,img/T-18-r1.png,2.0\n")
    return p


def test_doubtful_photo_rows_keep_downweight_drop(tmp_path):
    p = _doubt_csv(tmp_path)
    default = M.load(p)
    assert default.doubtful == "keep" and [e for e, _ in default.doubtful_rows] == ["T-2-r1"]
    assert {r.experiment: r.sd["angle_deg"] for r in default.rows} == {"T-2-r1": 2.0, "T-18-r1": 2.0}
    w = default.warnings
    assert len(w) == 1 and "T-2-r1" in w[0] and "T-18" not in w[0] and "kept at full weight" in w[0]
    down = M.load(p, doubtful="downweight")
    assert {r.experiment: r.sd["angle_deg"] for r in down.rows} == {"T-2-r1": 6.0, "T-18-r1": 2.0}
    drop = M.load(p, doubtful="drop")
    assert [r.experiment for r in drop.rows] == ["T-18-r1"] and "dropped" in drop.warnings[0]
    with pytest.raises(UserError, match="doubtful"):
        M.load(p, doubtful="maybe")


def test_traditional_angle_is_read_from_the_photo_where_its_column_is_blank(tmp_path, study):
    """A blank `angle_traditional_deg` cell of a row with an image is the photo's atan(2 H / base): it
    follows the pile's height and width, has its own SD column, and a given value wins."""
    import cv2

    from calib.datasets.synthpile import make_pile

    truths = {}
    for s in (0, 3, 4):
        img, t = make_pile(s)
        cv2.imwrite(str(tmp_path / f"p{s}.png"), img)
        truths[f"p{s}"] = math.degrees(math.atan(2 * t.height_px / t.base_width_px))
    text = "experiment,image,sd_deg,angle_traditional_deg\n" + "".join(
        f"{e},{e}.png,3.0,{'31.5' if e == 'p4' else ''}\n" for e in truths
    )
    m = M.load(write(tmp_path, text), study=study)
    got = {r.experiment: r.obs["angle_traditional_deg"] for r in m.rows}
    assert got["p4"] == 31.5  # given
    for e in ("p0", "p3"):
        assert abs(got[e] - truths[e]) < 2.0, (e, got[e], truths[e])
    assert abs(got["p0"] - got["p3"]) > 8  # it reads the piles, not a constant
    assert "angle_traditional_deg" in m.observables
    assert all("angle_traditional_deg" not in r.sd for r in m.rows)  # sd_deg is the flank angles' SD
    # without the column nothing new appears
    plain = M.load(write(tmp_path, "experiment,image\np0,p0.png\n", "plain.csv"), study=study)
    assert plain.observables == ["angle_deg", "angle_left_deg", "angle_right_deg"]
    own_sd = M.load(
        write(tmp_path, "experiment,image,sd_angle_traditional_deg\np0,p0.png,1.5\n", "sd.csv"), study=study
    )
    assert own_sd.rows[0].sd == {"angle_traditional_deg": 1.5}
