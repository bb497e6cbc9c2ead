"""The report shows `calibrate --measurements` (results/calibrate-measurements/<set>/fit.json): an identified
fit as value ± SD with its interval, a level set as ranges with no SD, the step's plots, and the verdict."""

from __future__ import annotations

import html

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from calib.report.page import write_report  # noqa: E402
from calib.validate.fit_result import FitResult  # noqa: E402


def _fit(identified: bool) -> FitResult:
    rounds = [{"round": 1, "box_low": [6e4, 0.1], "box_high": [1.4e5, 0.5], "points": 9, "piles": 18,
               "action": "interior optimum"}]  # fmt: skip
    if identified:
        return FitResult(names=["X0", "X3"], theta=[1.31e5, 0.3], sd=[6.0e3, 0.02],
                         interval=[[1.21e5, 1.41e5], [0.27, 0.33]], identified=[True, True],
                         converged=True, rounds=rounds, n_runs=22, n_new_runs=22, measurements="m.csv",
                         chi2=3.1, dof=4, study_file_written="study.toml")  # fmt: skip
    return FitResult(names=["X0", "X3"], theta=[1.0761e5, 0.13746], sd=[None, None],
                     interval=[[4.5e4, 1.7e5], [0.013, 0.25]], identified=[False, False],
                     converged=False, reasons=["X0, X3 not identified"], rounds=rounds, n_runs=34,
                     n_new_runs=34, measurements="one.csv")  # fmt: skip


def _page(tiny_study) -> str:
    root = tiny_study.root / "results" / "calibrate-measurements"
    _fit(True).save_in(root / "m")
    _fit(False).save_in(root / "one")
    fig, ax = plt.subplots(figsize=(3, 2))
    ax.plot([0, 1], [1, 0])
    fig.savefig(root / "one" / "level_set.png")
    plt.close(fig)
    return html.unescape(write_report(tiny_study).read_text())


def test_the_report_shows_both_fits(tiny_study):
    page = _page(tiny_study)
    assert "Calibration to m on tiny" in page and "Calibration to one on tiny" in page
    assert "calibrate --measurements: X0 = 1.31e+05 ± 6000.0; X3 = 0.3 ± 0.02; converged" in page
    assert "X0 = 1.08e+05 (not identified: a level set)" in page and "did not converge" in page
    assert "no: range along the level set" in page and "X0, X3 not identified" in page
    assert "± nan" not in page.lower()
    one = page[page.index('id="m1-0-calibrate-measurements"') :]
    assert 'alt="level set" src="data:image/png;base64,' in one  # a plot the step wrote, embedded
    assert "4.5e+04" in one and "1.7e+05" in one  # X0's range along the set
