"""The HTML report of a recorded study that ran the classic route and the whole loop (issue 15).

tests/data/report_study is a real tiny-preset study (made by its record.py with LIGGGHTS): route
stages, a sintering measurement set, compare, diagnose, plan and extend, and the runs the page shows.
The browser test opens the page in headless Debian `chromium`: no console errors, every image
decodes, no sideways scrolling at phone or desktop width, and a screenshot that is not blank. It is
skipped when chromium is missing, except in CI (CI / SNOWCAL_REQUIRE_CHROMIUM set), where it fails.

Size budget of the page: at most 1.5 MB for this study (0.97 MB as recorded on 2026-12-17: 3 conditions
x 3 pile pictures, two 3D views, 4 route stages' plots, the loop's plots); each embedded image at most
200 kB (a larger stage plot is embedded as a 256-colour copy).
"""

from __future__ import annotations

import html
import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest
from helpers import DATA

FIXTURE = DATA / "report_study"
PAGE_BUDGET_BYTES = 1_500_000
IMAGE_BUDGET_BYTES = 200_000
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def copy_study(tmp_path: Path) -> Path:
    """The recorded study copied to tmp_path, with the files' recorded mtimes (the order of the steps)."""
    dest = tmp_path / "world"
    shutil.copytree(FIXTURE, dest)
    for rel, t in json.loads((FIXTURE / "mtimes.json").read_text()).items():
        if (dest / rel).exists():
            os.utime(dest / rel, (t, t))
    return dest / "st"


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    from calib.model.study import load
    from calib.report.page import write_report

    st = copy_study(tmp_path_factory.mktemp("report"))
    path = write_report(load(st), st / "results" / "report.html")
    return {"study": st, "path": path, "html": path.read_text()}


def _images(html: str) -> list[str]:
    return re.findall(r'<img[^>]*src="([^"]*)"', html)


def test_page_covers_route_and_loop_in_order(report):
    h = report["html"]
    for needle in [
        "Summary",
        "2. Screening (Plackett–Burman)",
        "5. Optimum, level set and verification",
        "Comparison: m_sinter",
        "Diagnosis: m_sinter",
        "Plan: cond",
        "Extension: +sintering",
        "Ranking (best first",
        "RMSE per observable",
        "measured vs predicted per condition",
        "z against every varied condition",
        "what is left",
    ]:
        assert needle in h, needle
    # the loop's steps in the order they were made: compare, diagnose, plan, extend
    pos = [
        h.index(t)
        for t in ("Comparison: m_sinter", "Diagnosis: m_sinter", "Plan: cond", "Extension: +sintering")
    ]
    assert pos == sorted(pos)
    # the summary names the effect with its fitted strength and interval, and the RMSE before → after
    summary = h[h.index('id="summary"') : h.index("<nav>")]
    assert re.search(
        r"added sintering .*sintering\.slope_per_C = [0-9.]+ ± [0-9.]+ \([0-9]+ % [-0-9.]+ … [0-9.]+\)",
        summary,
    )
    assert re.search(r"angle_deg [0-9.]+ → [0-9.]+", summary)


def _loop_order(h: str) -> list[str]:
    titles = ("Comparison: m_sinter", "Diagnosis: m_sinter", "Plan: cond", "Extension: +sintering")
    return [t for _, t in sorted((h.index(t), t) for t in titles)]


def test_a_plain_copy_keeps_the_order_of_the_work(tmp_path):
    """`cp -r` resets the files' mtimes: the loop is still compare, diagnose, plan, extend (these older
    files record no times), and no section claims the copy's time as its own."""
    from calib.model.study import load
    from calib.report.page import render_report

    shutil.copytree(FIXTURE, tmp_path / "w")
    st = tmp_path / "w" / "st"
    for f in ("extended-sintering/extend.json", "results/plan/cond/plan.json"):
        os.utime(st / f, (2e9, 2e9))  # newest on disk, as a copy may leave them
    h = render_report(load(st), render_3d=False)
    assert _loop_order(h) == [
        "Comparison: m_sinter",
        "Diagnosis: m_sinter",
        "Plan: cond",
        "Extension: +sintering",
    ]
    assert "the file records no time" in h


def test_recorded_times_order_the_loop(tmp_path):
    """Results that record `created_utc` (the CLI writes it) are shown in that order, whatever the mtimes."""
    from calib.model.study import load
    from calib.report.page import render_report

    st = copy_study(tmp_path)
    files = {
        "results/plan/cond/plan.json": "2026-12-01T10:00:00.000Z",
        "results/compare/m_sinter/compare.json": "2026-12-01T11:00:00.000Z",
        "extended-sintering/extend.json": "2026-12-01T12:00:00.000Z",
        "results/diagnose/m_sinter/diagnosis.json": "2026-12-01T13:00:00.000Z",
    }
    for rel, t in files.items():
        data = json.loads((st / rel).read_text())
        (st / rel).write_text(json.dumps({"created_utc": t, **data}))
        os.utime(st / rel, (1e9, 1e9))  # identical mtimes: only the recorded times can order them
    h = render_report(load(st), render_3d=False)
    assert _loop_order(h) == [
        "Plan: cond",
        "Comparison: m_sinter",
        "Extension: +sintering",
        "Diagnosis: m_sinter",
    ]
    assert "2026-12-01 13:00 UTC" in h and "created_utc" not in h


def test_one_number_per_quantity(report):
    """The base model's RMSE and target come from compare alone; the photo's angle is the one compare used;
    the summary's verdicts are the sections' own words."""
    from calib.fmt import cell as fmt

    h = html.unescape(report["html"])
    comp = json.loads((report["study"] / "results/compare/m_sinter/compare.json").read_text())
    ext = json.loads((report["study"] / "extended-sintering/extend.json").read_text())
    rmse, target = comp["summary"]["angle_deg"]["rmse"], comp["summary"]["angle_deg"]["target_rmse"]

    def shown(v) -> bool:
        return re.search(rf"(?<![\d.]){re.escape(fmt(v))}(?![\d])", h) is not None

    assert shown(rmse) and shown(target)
    # extend's own (fewer-pile) re-estimates of the same two numbers are not shown beside them
    assert not shown(ext["rmse_before"]) and not shown(ext["target_rmse"])
    assert f"{fmt(rmse)} → {fmt(ext['rmse_after'])}" in h
    # the photograph's caption gives the angle of the measurement set, as compared
    row = next(r for r in comp["rows"] if r["experiment"] == "T-2-r1")
    assert f"angle {fmt(row['angle_measured_deg'])}°" in h
    summary = h[h.index('id="summary"') : h.index("<nav>")]
    diag = h[h.index("Diagnosis: m_sinter") : h.index("Plan: cond")]
    verdict = "diagnosis of the base model: nothing left unexplained by the catalogue"
    assert verdict in summary and verdict in diag and "still unexplained" not in summary
    ext_sec = h[h.index("Extension: +sintering") :]
    left = re.search(r"after \+sintering: 1 of \d+ row-observables outside[^<]*", summary).group(0)
    assert left in ext_sec


def test_wide_figures_and_labelled_axes(tmp_path):
    """A multi-panel figure is shown at the page's width; contour colour bars and X0 axes carry units."""
    from PIL import Image

    from calib.report.page import render_report
    from calib.viz.plots_stats import axis_label

    assert (
        axis_label("X0", True) == "X0 cohesion snow-snow (J/m³)" and axis_label("X0", False) == "X0 (coded)"
    )
    assert axis_label("X2", True) == "X2 friction snow-snow"
    with Image.open(FIXTURE / "st/results/ccd/contours.png") as im:
        assert im.width > 800
    from calib.model.study import load

    h = render_report(load(copy_study(tmp_path)), render_3d=False)
    assert re.search(r'<figure class="wide"><img alt="contours.png"', h)


def test_extension_shows_the_trust_region_verdict(report):
    """extend's verdict as recorded (converged, or did not and why), its rounds and its interval."""
    from calib.fmt import cell as fmt

    d = json.loads((report["study"] / "extended-sintering" / "extend.json").read_text())
    h = html.unescape(report["html"])
    summary = h[h.index('id="summary"') : h.index("<nav>")]
    ext = h[h.index("Extension: +sintering") :]
    verdict = "converged" if d["converged"] else "did not converge: " + "; ".join(d["reasons"])
    assert f"calibration {verdict}" in summary and verdict in ext
    assert ("did not converge" in summary) == (not d["converged"])
    assert "Trust-region rounds" in ext and all(r["action"] in ext for r in d["rounds"])
    pct = f"{100 * d['level']:.0f} %"
    lo, hi = d["fit"]["sintering.slope_per_C"]["interval"]
    assert f"{pct} low" in ext and f"({pct} {fmt(lo)} … {fmt(hi)})" in summary
    assert ("not written" in ext) == (not d["written"])


def test_an_extension_that_did_not_converge_says_so(tmp_path):
    """extend --write-anyway, or a fit that was not written: the summary and the section say why."""
    from calib.model.study import load
    from calib.report.page import render_report

    st = copy_study(tmp_path)
    e = st / "extended-sintering" / "extend.json"
    data = json.loads(e.read_text())
    data.update(converged=False, reasons=["stopped after 3 rounds"], written=None)
    e.write_text(json.dumps(data))
    h = html.unescape(render_report(load(st), render_3d=False))
    summary = h[h.index('id="summary"') : h.index("<nav>")]
    assert "calibration did not converge: stopped after 3 rounds" in summary
    assert "not written (the calibration did not converge)" in h[h.index("Extension: +sintering") :]


def test_piles_side_by_side(report):
    h = report["html"]
    piles = h[h.index("Piles: measured photograph") : h.index("Comparison: m_sinter")]
    cards = piles.count('class="pilecard')
    assert cards == 3  # three measured temperatures
    # each card: the measured photograph, the model as compared, the model with sintering: all found
    assert piles.count("<b>measured: ") == 3 and piles.count("<b>model as compared</b>") == 3
    assert piles.count("<b>model with sintering</b>") == 3
    assert "no recorded run" not in piles and "no photograph" not in piles
    assert piles.count('<img alt="3D view') == 2 and "final.vtk" in piles


def test_self_contained_and_within_budget(report):
    h = report["html"]
    size = len(h.encode())
    print(f"report page: {size / 1e6:.2f} MB, {len(_images(h))} images")
    assert size <= PAGE_BUDGET_BYTES, f"page {size} bytes > budget {PAGE_BUDGET_BYTES}"
    srcs = _images(h)
    assert len(srcs) >= 20 and all(s.startswith("data:image/png;base64,") for s in srcs)
    assert max(len(s) for s in srcs) * 3 / 4 <= IMAGE_BUDGET_BYTES
    assert not re.search(r'(src|href)="(https?:|//|file:)', h) and "<link" not in h and "<script" not in h
    assert "@media print" in h and 'name="viewport"' in h


def test_older_and_newer_files_never_crash(tmp_path):
    """Missing keys say "not available"; unknown keys of a newer file are listed; a broken file is skipped."""
    from calib.model.study import load
    from calib.report.page import render_report

    st = copy_study(tmp_path)
    d = st / "results" / "diagnose" / "m_sinter" / "diagnosis.json"
    data = json.loads(d.read_text())
    for k in ("unexplained", "residual_patterns", "base"):
        data.pop(k)
    data["unexplained_misfit"] = {"angle_deg_rms_z": 1.7, "height_mm_rms_z": 0.9}
    d.write_text(json.dumps(data))
    e = st / "extended-sintering" / "extend.json"
    data = json.loads(e.read_text())
    for k in ("summary_before", "summary_after", "rows_after", "fit"):
        data.pop(k)
    data.update(converged=True, trust_region_radius=0.3)
    e.write_text(json.dumps(data))
    (st / "results" / "plan" / "cond" / "plan.json").write_text("{ not json")
    c = st / "results" / "compare" / "m_sinter" / "compare.json"
    data = json.loads(c.read_text())
    data["rows"][0] = {"line": 2}
    c.write_text(json.dumps(data))
    json_ccd = st / "results" / "ccd" / "stage.json"
    data = json.loads(json_ccd.read_text())
    data.pop("model")
    json_ccd.write_text(json.dumps(data))
    h = render_report(load(st), render_3d=False)
    assert "unexplained_misfit: angle_deg_rms_z 1.70" in h
    assert "converged" in h and "trust_region_radius" in h
    assert "not available (older extend.json)" in h
    assert "sintering.slope_per_C" in h  # the fit falls back to extend-fit.json
    assert "Plan: cond" not in h and "stage.json not readable by this report" in h


def test_report_command_on_the_recorded_study(tmp_path):
    from click.testing import CliRunner

    from calib.cli import main

    st = copy_study(tmp_path)
    out = tmp_path / "r.html"
    r = CliRunner().invoke(main, ["report", "--study", str(st), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert out.stat().st_size > 100_000 and "Extension: +sintering" in out.read_text()


# ---- the real browser ------------------------------------------------------------------------------

_CHECK = """<script>
window.__errs = [];
window.addEventListener('error', function (e) {
  __errs.push(e.message || ((e.target && e.target.tagName) + ' failed to load'));
}, true);
window.addEventListener('load', function () { setTimeout(function () {
  var imgs = Array.prototype.slice.call(document.images);
  var res = {errors: __errs, images: imgs.length,
             undecoded: imgs.filter(function (i) { return !(i.complete && i.naturalWidth > 0); })
                            .map(function (i) { return i.alt; }),
             innerWidth: window.innerWidth, scrollWidth: document.documentElement.scrollWidth};
  var pre = document.createElement('pre'); pre.id = 'snowcal-check';
  pre.textContent = JSON.stringify(res); document.body.appendChild(pre);
}, 0); });
</script>"""


def chromium(args: list[str], tmp: Path) -> subprocess.CompletedProcess:
    flags = [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        f"--user-data-dir={tmp / 'chromium-profile'}",
        "--enable-logging=stderr",
        "--v=0",
    ]
    return subprocess.run([CHROMIUM, *flags, *args], capture_output=True, text=True, timeout=120)


def _need_chromium():
    if CHROMIUM:
        return
    if os.environ.get("CI") or os.environ.get("SNOWCAL_REQUIRE_CHROMIUM"):
        pytest.fail("chromium not found but CI/SNOWCAL_REQUIRE_CHROMIUM is set: apt-get install chromium")
    pytest.skip("chromium not installed (apt-get install chromium)")


def browser_check(html: str, tmp: Path, width: int) -> tuple[dict, list[str]]:
    """Open `html` in headless chromium at this window width: (in-page check result, console lines)."""
    page = tmp / f"checked-{width}.html"
    page.write_text(html.replace("<head>", "<head>" + _CHECK, 1))
    p = chromium(
        [f"--window-size={width},1000", "--virtual-time-budget=10000", "--dump-dom", page.as_uri()], tmp
    )
    m = re.search(r'<pre id="snowcal-check">(.*?)</pre>', p.stdout)
    assert m, f"no check result in the DOM (rc {p.returncode}): {p.stderr[-2000:]}"
    res = json.loads(m.group(1).replace("&quot;", '"').replace("&amp;", "&"))
    return res, [ln for ln in p.stderr.splitlines() if ":CONSOLE" in ln]


@pytest.mark.parametrize("width", [500, 1400])  # 500 px: the narrowest window headless chromium opens
def test_opens_in_headless_chromium(report, tmp_path, width):
    _need_chromium()
    res, console = browser_check(report["html"], tmp_path, width)
    print(f"width {width}: {res}")
    assert res["errors"] == [] and console == [], (res["errors"], console)
    assert res["images"] == len(_images(report["html"])) and res["undecoded"] == []
    assert res["scrollWidth"] <= res["innerWidth"] + 1, "the page scrolls sideways"


def test_browser_check_sees_broken_pages(tmp_path):
    """Negative control: a broken image, a script error and a too-wide table are all caught."""
    _need_chromium()
    bad = (
        '<html><head></head><body><img alt="broken" src="data:image/png;base64,AAAA">'
        '<script>console.error("boom"); undefinedFunction();</script>'
        '<div style="width:900px">wide</div></body></html>'
    )
    res, console = browser_check(bad, tmp_path, 500)
    assert res["undecoded"] == ["broken"] and res["errors"] and console
    assert res["scrollWidth"] > res["innerWidth"]


def test_screenshot_is_not_blank(report, tmp_path):
    _need_chromium()
    import cv2

    shot = tmp_path / "shot.png"
    p = chromium(["--window-size=1200,1600", f"--screenshot={shot}", report["path"].as_uri()], tmp_path)
    assert shot.is_file(), p.stderr[-2000:]
    img = cv2.imread(str(shot), cv2.IMREAD_GRAYSCALE)
    assert img is not None and img.shape == (1600, 1200)
    dark = (img < 200).mean()
    print(f"screenshot: std {img.std():.1f}, {dark:.1%} of pixels darker than 200")
    assert img.std() > 20 and dark > 0.03


def test_empty_study_is_a_user_error(tiny_study):
    from calib.errors import UserError
    from calib.report.page import write_report

    with pytest.raises(UserError, match="nothing to report"):
        write_report(tiny_study)


def test_3d_views_pyvista_and_the_matplotlib_fallback(report, tmp_path):
    """Both renderers draw a recorded final.vtk; the page says which one made each view."""
    import cv2

    from calib.viz.piles import render_matplotlib, view_3d

    vtk = next(report["study"].glob("runs/*/final.vtk"))
    out = tmp_path / "mpl.png"
    render_matplotlib(vtk, out)
    uri, how = view_3d(vtk)
    print(f"3D view rendered with: {how}")
    assert uri and uri.startswith("data:image/png;base64,")
    img = cv2.imread(str(out), cv2.IMREAD_GRAYSCALE)
    assert img is not None and img.std() > 10
    assert (
        "rendered with pyvista (off-screen)" in report["html"] or "rendered with matplotlib" in report["html"]
    )


def test_prints_to_pdf(report, tmp_path):
    """The print stylesheet gives a multi-page PDF (tables unscrolled, one page break per section)."""
    _need_chromium()
    pdf = tmp_path / "report.pdf"
    p = chromium(["--no-pdf-header-footer", f"--print-to-pdf={pdf}", report["path"].as_uri()], tmp_path)
    assert pdf.is_file(), p.stderr[-2000:]
    pages = len(re.findall(rb"/Type\s*/Page[^s]", pdf.read_bytes()))
    print(f"PDF: {pages} pages, {pdf.stat().st_size / 1e6:.2f} MB")
    assert pages >= 6
