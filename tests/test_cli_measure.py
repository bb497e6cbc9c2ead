"""`snowcal measure` through click's CliRunner."""

import json
import math

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from calib.cli import main
from calib.measure.synthpile import make_pile


@pytest.fixture(scope="module")
def images(tmp_path_factory):
    d = tmp_path_factory.mktemp("img")
    paths, truths = [], []
    for seed in (1, 2):
        img, t = make_pile(seed)
        p = d / f"pile{seed}.png"
        cv2.imwrite(str(p), img)
        paths.append(p)
        truths.append(t)
    return paths, truths


def test_json_lines(images):
    paths, truths = images
    res = CliRunner().invoke(main, ["measure", "--json", "--mm-per-px", "0.2", *map(str, paths)])
    assert res.exit_code == 0, res.output
    rows = [json.loads(line) for line in res.stdout.splitlines()]
    assert len(rows) == 2
    for row, t in zip(rows, truths):
        assert abs(row["left_deg"] - t.left_deg) < 1 and abs(row["right_deg"] - t.right_deg) < 1
        assert row["height_mm"] == pytest.approx(0.2 * row["height_px"])
        assert row["eps"] == 0.001 and isinstance(row["warnings"], list)
        assert row["traditional_deg"] < row["mean_deg"]


def test_eps_option_is_passed(images):
    paths, _ = images
    res = CliRunner().invoke(main, ["measure", "--json", "--eps", "0.004", str(paths[0])])
    assert json.loads(res.stdout)["eps"] == 0.004


def test_table_output(images):
    paths, _ = images
    res = CliRunner().invoke(main, ["measure", str(paths[0])])
    assert res.exit_code == 0 and "pile1.png" in res.stdout and "traditional" in res.stdout


def test_missing_file_exits_2(tmp_path):
    res = CliRunner().invoke(main, ["measure", str(tmp_path / "nope.png")])
    assert res.exit_code == 2
    assert "nope.png" in res.stderr


def test_debug_png_written(images, tmp_path):
    paths, _ = images
    res = CliRunner().invoke(main, ["measure", "--debug", str(tmp_path / "dbg"), str(paths[1])])
    assert res.exit_code == 0
    assert cv2.imread(str(tmp_path / "dbg" / "pile2_repose.png")) is not None


def test_blank_image_reports_and_exits_2(tmp_path):
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.zeros((200, 300), np.uint8))
    res = CliRunner().invoke(main, ["measure", "--json", str(blank)])
    assert res.exit_code == 2
    assert "blank.png" in res.stderr and "could not be measured" in res.stderr
    assert '"ok": false' in res.stdout


def test_order_rule_option(images):
    paths, _ = images
    res = CliRunner().invoke(main, ["measure", "--json", "--order-rule", "average", str(paths[0])])
    assert res.exit_code == 0 and math.isfinite(json.loads(res.stdout)["mean_deg"])
    bad = CliRunner().invoke(main, ["measure", "--order-rule", "aic", str(paths[0])])
    assert bad.exit_code == 2 and "order-rule" in bad.output
