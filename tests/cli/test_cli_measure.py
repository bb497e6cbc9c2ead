"""`snowcal measure` through click's CliRunner."""

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from helpers import DATA

from calib.cli import main
from calib.datasets.synthpile import make_pile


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
    assert res.stderr.splitlines() == [f"error: {blank}: no pile found: the image is blank (no contrast)"]
    assert '"ok": false' in res.stdout


def test_unreadable_image_gives_one_line_naming_it_once(tmp_path):
    """No table, no repeated reason: one line `error: <file>: <reason>`, exit 2 (nothing measured)."""
    fake = tmp_path / "fake.png"
    fake.write_bytes(b"not an image")
    res = CliRunner().invoke(main, ["measure", str(fake)])
    assert res.exit_code == 2
    assert res.stdout == ""
    lines = res.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {fake}: cannot decode"), lines
    assert lines[0].count("fake.png") == 1


def test_doubtful_photo_is_flagged(tmp_path):
    """The report study's T-2-r1 (paper angle 13.8, line fits 25.6 / 38.9 deg) is flagged with its reason."""
    img = DATA / "report_study" / "m_sinter_images" / "T-2-r1.png"
    ok = DATA / "report_study" / "m_sinter_images" / "T-18-r1.png"
    res = CliRunner().invoke(main, ["measure", "--json", str(img), str(ok)])
    assert res.exit_code == 0, res.output
    rows = [json.loads(line) for line in res.stdout.splitlines()]
    assert "paper angle" in rows[0]["doubtful"] and "a line through its fitted points" in rows[0]["doubtful"]
    assert rows[1]["doubtful"] == ""
    table = CliRunner().invoke(main, ["measure", str(img), str(ok)])
    assert "doubtful" in table.stdout
    assert any(
        line.startswith("warning: doubtful") and "T-2-r1.png" in line for line in table.stderr.splitlines()
    )


def test_order_rule_option(images):
    paths, _ = images
    res = CliRunner().invoke(main, ["measure", "--json", "--order-rule", "average", str(paths[0])])
    assert res.exit_code == 0 and math.isfinite(json.loads(res.stdout)["mean_deg"])
    bad = CliRunner().invoke(main, ["measure", "--order-rule", "aic", str(paths[0])])
    assert bad.exit_code == 2 and "order-rule" in bad.output


def test_batch_keeps_going_past_a_corrupt_file(images, tmp_path):
    """One unreadable file: its row says why, the others are measured, exit 0 (something was measured)."""
    paths, _ = images
    bad = tmp_path / "corrupt.png"
    bad.write_bytes(b"\x89PNG not really")
    res = CliRunner().invoke(main, ["measure", "--json", str(paths[0]), str(bad)])
    assert res.exit_code == 0, res.output
    rows = [json.loads(line) for line in res.stdout.splitlines()]
    assert rows[0]["ok"] and not rows[1]["ok"] and rows[1]["left_deg"] is None
    assert "cannot decode" in rows[1]["warnings"][0]
    err = [line for line in res.stderr.splitlines() if "corrupt.png" in line]
    assert len(err) == 1 and err[0].startswith("error: ")
    only_bad = CliRunner().invoke(main, ["measure", str(bad)])
    assert only_bad.exit_code == 2 and "corrupt.png" in only_bad.stderr


def test_json_reports_the_scene(images):
    paths, _ = images
    res = CliRunner().invoke(main, ["measure", "--json", "--mm-per-px", "0.5", str(paths[0])])
    row = json.loads(res.stdout)
    assert row["shape"] == "cone" and row["px_per_mm"] == pytest.approx(2.0)
    sc = row["scene"]
    assert sc["platform_row"] == row["platform_row"] and len(sc["base_ends_px"]) == 2
    assert sc["tilt_deg"] == pytest.approx(row["tilt_deg"]) and isinstance(sc["objects"], list)


@pytest.mark.parametrize("opt", ["--mm-per-px", "--platform-width-mm"])
def test_wrong_scale_is_a_user_error(images, opt):
    paths, _ = images
    res = CliRunner().invoke(main, ["measure", opt, "-1", str(paths[0])])
    assert res.exit_code == 2 and opt in res.output and "positive" in res.output


def test_disagreeing_scales_warn(images):
    paths, _ = images
    res = CliRunner().invoke(
        main, ["measure", "--json", "--mm-per-px", "0.2", "--platform-width-mm", "1000", str(paths[0])]
    )
    row = json.loads(res.stdout)
    assert row["mm_per_px"] == 0.2 and any(w.startswith("wrong scale?") for w in row["warnings"])


def test_no_pile_and_two_piles_rows(tmp_path):
    from calib.datasets.synthscene import clutter_photo

    img, _ = clutter_photo(1, objects=())
    H, W = img.shape
    two = np.concatenate([cv2.resize(img, (W // 2, H)), cv2.resize(img, (W // 2, H))], axis=1)
    noise = np.random.default_rng(0).normal(128, 3, (400, 600)).clip(0, 255).astype(np.uint8)
    for name, im in (("two.png", two), ("noise.png", noise), ("one.png", img)):
        cv2.imwrite(str(tmp_path / name), im)
    res = CliRunner().invoke(
        main, ["measure", "--json", *(str(tmp_path / n) for n in ("two.png", "noise.png", "one.png"))]
    )
    assert res.exit_code == 0, res.output
    rows = {Path(r["file"]).name: r for r in map(json.loads, res.stdout.splitlines())}
    assert not rows["two.png"]["ok"] and rows["two.png"]["mean_deg"] is None
    assert any("two piles" in w for w in rows["two.png"]["warnings"])
    assert not rows["noise.png"]["ok"] and rows["noise.png"]["mean_deg"] is None
    assert rows["one.png"]["ok"]
    assert sum(line.startswith("error: ") for line in res.stderr.splitlines()) == 2
