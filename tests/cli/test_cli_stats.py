import json

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from calib.cli import main

RANGES = "se=0.1:0.3,e=0.1:0.2,mu=0.02:0.08,mum=0.1:0.3"


@pytest.fixture()
def ccd_file(tmp_path):
    r = CliRunner().invoke(
        main,
        ["design", "ccd", "--factors", "se,e,mu,mum", "--ranges", RANGES, "--out", str(tmp_path / "ccd.csv")],
    )
    assert r.exit_code == 0, r.output
    d = pd.read_csv(tmp_path / "ccd.csv")
    rng = np.random.default_rng(0)
    d["angle"] = (
        30 + 40 * d.se - 10 * d.e + 50 * d.mu + 2000 * (d.mu - 0.05) ** 2 + rng.normal(0, 0.3, len(d))
    )
    d.loc[3, "angle"] += 8.0
    d.to_csv(tmp_path / "data.csv", index=False)
    return tmp_path / "data.csv"


def test_design_commands(tmp_path):
    run = CliRunner().invoke
    for kind, n in [("pb", 12), ("foldover", 24), ("dsd", 17), ("ccd", 38)]:
        out = tmp_path / f"{kind}.csv"
        factors = "X0,X1,X2,X3" if kind == "ccd" else "X0,X1,X2,X3,X4,X5,X6"
        r = run(main, ["design", kind, "--factors", factors, "--out", str(out)])
        assert r.exit_code == 0, r.output
        d = pd.read_csv(out)
        assert len(d) == n and {"run_order", "std_order", "X3"} <= set(d.columns)
    r = run(
        main,
        ["design", "ccd", "--factors", "A,B,C,D", "--axial", "orthogonal", "--out", str(tmp_path / "o.csv")],
    )
    assert pd.read_csv(tmp_path / "o.csv")["A"].max() == pytest.approx(2.0806, abs=1e-4)
    r = run(
        main,
        ["design", "ccd", "--factors", "A,B", "--ranges", "A=1:0,B=0:1", "--out", str(tmp_path / "x.csv")],
    )
    assert r.exit_code == 2 and "A low" in r.output


def test_fit_json(ccd_file):
    r = CliRunner().invoke(
        main,
        [
            "fit",
            str(ccd_file),
            "--factors",
            "se,e,mu,mum",
            "--response",
            "angle",
            "--ranges",
            RANGES,
            "--json",
        ],
    )
    assert r.exit_code == 0, r.output
    s = json.loads(r.output)
    for key in [
        "coefficients",
        "r2",
        "adj_r2",
        "pred_r2",
        "model_p",
        "lack_of_fit_p",
        "outliers",
        "studentized_outliers",
        "factor_letters",
    ]:
        assert key in s
    assert s["factor_letters"] == {"A": "se", "B": "e", "C": "mu", "D": "mum"}
    assert {"A", "A:B", "A^2", "Intercept"} <= set(s["coefficients"])
    assert s["coefficients"]["A"] == pytest.approx(
        40 * 0.1, abs=0.5
    )  # coded slope = actual slope · half range
    assert 3 in s["studentized_outliers"]
    assert isinstance(s["outliers"], list) and isinstance(s["lack_of_fit_p"], float)


def test_fit_tables_and_plots(ccd_file, tmp_path):
    r = CliRunner().invoke(
        main,
        [
            "fit",
            str(ccd_file),
            "--factors",
            "se,e,mu,mum",
            "--response",
            "angle",
            "--ranges",
            RANGES,
            "--plots",
            str(tmp_path / "p"),
        ],
    )
    assert r.exit_code == 0, r.output
    assert "Lack of Fit" in r.output and "adj R²" in r.output
    assert (tmp_path / "p" / "qq.png").exists() and (tmp_path / "p" / "contours.png").exists()


def test_fit_errors(ccd_file, tmp_path):
    run = CliRunner().invoke
    r = run(main, ["fit", str(ccd_file), "--factors", "se,e,mu,zz", "--response", "angle"])
    assert r.exit_code == 2 and "zz" in r.output
    r = run(main, ["fit", str(tmp_path / "nope.csv"), "--factors", "a", "--response", "y"])
    assert r.exit_code == 2 and "not found" in r.output
    short = pd.read_csv(ccd_file).head(10)
    short.to_csv(tmp_path / "short.csv", index=False)
    r = run(main, ["fit", str(tmp_path / "short.csv"), "--factors", "se,e,mu,mum", "--response", "angle"])
    assert r.exit_code == 2 and "at least 16" in r.output
    r = run(
        main,
        ["fit", str(ccd_file), "--factors", "se,e,mu,mum", "--response", "angle", "--ranges", "se=0.3:0.1"],
    )
    assert r.exit_code == 2 and "se low" in r.output
