"""DEM-pile angle estimators on recorded piles and smooth grain cones; writes bench/surface.md.

For each pile: the camera route (silhouette of 4 views, the image method, mean of 8 flanks), the paper's
method on 8 exact views (sector_mean_deg, sector_sd_deg), the wedge-envelope estimator of 2026-12-16
(`wedge_angles` below: line fits of the upper envelope of 45-degree wedges, kept here for comparison)
and the side-line estimator (observables.surface_angles: surface_deg, surface_sd_deg, surface_se_deg).
View-to-view SD per flank (8 flanks) and per view (the mean of a view's two flanks, which is what one
photograph reads; 4 views); pile-to-pile SD over the replicate piles of one condition. Known answers:
round grain cones (synthgrains.grain_cone) and cones whose angle changes around the axis
(synthgrains.uneven_cone), each at 20 and 40 grains across.

    python bench/bench_surface.py
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from machine import cpu_model, loadavg  # noqa: E402
from recorded import deck_of, decks, kept_changes  # noqa: E402

from calib.datasets.synthgrains import grain_cone, uneven_cone  # noqa: E402
from calib.measure import observables as ob  # noqa: E402
from calib.measure import repose  # noqa: E402
from calib.sim.spec import RunSpec  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / "tests" / "data"


def _radial_envelope(r, z, R, step, n):
    """Highest sphere surface over radial positions step * (0..n-1) (0 where no grain is): h(r)."""
    h = np.zeros(n)
    centre = np.rint(r / step).astype(int)
    reach = int(math.ceil(float(R.max()) / step)) + 1 if R.size else 0
    grid = step * np.arange(n)
    for j in range(-reach, reach + 1):
        col = centre + j
        ok = (col >= 0) & (col < n)
        dd = grid[col[ok]] - r[ok]
        inside = np.abs(dd) < R[ok]
        np.maximum.at(h, col[ok][inside], z[ok][inside] + np.sqrt(R[ok][inside] ** 2 - dd[inside] ** 2))
    return h


def wedge_angles(g, platform_radius, n_sectors=8, px_per_grain=12.0):
    """The 2026-12-16 free-surface estimator (observables.surface_angles until #14 goal 3), for comparison:
    each 45-degree wedge's upper envelope h_k(r), a line fit over the band of the wedges' mean profile
    (the paper's interval on it). Returns the 8 wedge angles."""
    x, y, z = g.xyz.T
    r = np.hypot(x, y)
    d = 2.0 * float(np.median(g.radius))
    step = d / px_per_grain
    n = int(math.ceil((platform_radius + d) / step)) + 1
    phi = np.mod(np.arctan2(y, x) + math.pi / n_sectors, 2 * math.pi)
    sector = np.minimum((phi / (2 * math.pi) * n_sectors).astype(int), n_sectors - 1)
    prof = np.array(
        [
            _radial_envelope(r[sector == k], z[sector == k], g.radius[sector == k], step, n)
            for k in range(n_sectors)
        ]
    )
    grid = step * np.arange(n)
    mean = prof.mean(axis=0)
    ref = repose.measure_outline(
        np.concatenate([-grid[:0:-1], grid]),
        np.concatenate([mean[:0:-1], mean]),
        resolution=step,
        classify="flank",
    )
    f = ref.right_fit
    if f is None:
        return np.full(n_sectors, math.nan)
    lo, hi = (
        (min(a for a, _ in f.intervals), max(b for _, b in f.intervals))
        if f.intervals
        else (float(f.x.min()), float(f.x.max()))
    )
    band = (grid >= lo) & (grid <= hi)
    out = []
    for k in range(n_sectors):
        ok = band & (prof[k] > 0)
        slope = np.polyfit(grid[ok], prof[k][ok], 1)[0] if ok.sum() >= 3 else math.nan
        out.append(math.degrees(math.atan(-slope)) if slope < 0 else math.nan)
    return np.array(out)


def rotated(g, theta):
    c, s = math.cos(theta), math.sin(theta)
    x, y, z = g.xyz.T
    return ob.Grains(np.stack([x * c + y * s, -x * s + y * c, z], axis=1), g.radius, g.type)


def camera(g, r_plat, thick):
    """Image method on the silhouettes of 4 views: 8 flank angles (sector order: right k, left k + 4)."""
    out = [math.nan] * 8
    for k in range(4):
        img, mm, row0 = ob.silhouette(rotated(g, 2 * math.pi * k / 8), r_plat, thick)
        r = repose.measure_mask(img > 127, mm_per_px=mm, platform_row=row0)
        out[k], out[k + 4] = r.right_deg, r.left_deg
    return np.array(out)


def view_sd(flanks):
    a = np.asarray(flanks, float)
    v = (a[:4] + a[4:]) / 2
    v = v[np.isfinite(v)]
    return float(np.std(v, ddof=1)) if v.size > 1 else math.nan


def piles():
    folders = sorted(DATA.glob("pile_*")) + sorted((DATA / "small_piles").glob("*/spec.json"))
    folders += sorted((DATA / "large_piles").glob("d*"))
    for folder in folders:
        folder = folder.parent if folder.name == "spec.json" else folder
        raw = json.loads((folder / "spec.json").read_text())
        spec = RunSpec.from_dict(raw)
        r_plat = spec.apparatus["platform_diameter"] / 2
        g = (
            ob.read_vtk(folder / "final.vtk")
            if (folder / "final.vtk").is_file()
            else ob.load_npz(folder / "final.npz")
        )
        across = round(2 * r_plat / (2 * spec.material["radius"]))
        thick = spec.apparatus["platform_thickness"]
        yield folder.name, across, ob.on_platform(g, r_plat), r_plat, thick, deck_of(raw)


def condition(name):
    """Replicates of one condition share the name up to the seed (d40_..._s<seed>, x0_1.2e5_s<seed>)."""
    return name.rsplit("_s", 1)[0]


EST = ("cam", "sec", "wed", "new")
LABEL = {"cam": "camera", "sec": "sector", "wed": "wedge envelope", "new": "side lines (surface_deg)"}


def fsd(a):
    a = np.asarray(a, float)
    a = a[np.isfinite(a)]
    return float(np.std(a, ddof=1)) if a.size > 1 else math.nan


def side_truth(true, k, sub=ob.SUB_VIEWS, n=8):
    """The mean true angle over the cameras of side k (what surface_angles' side k estimates)."""
    m = n // 2 * sub
    return float(
        np.mean([true(math.pi * j / m) for j in range(k * sub - sub // 2, k * sub + (sub + 1) // 2)])
    )


def main():
    rows, per = [], {}
    t_sec, t_new = [], []
    for name, across, g, r_plat, thick, deck in piles():
        fl = {"cam": camera(g, r_plat, thick)}
        t0 = time.process_time()
        fl["sec"] = np.array(ob.sector_angles(g, r_plat).angles_deg)
        t_sec.append(time.process_time() - t0)
        fl["wed"] = wedge_angles(g, r_plat)
        t0 = time.process_time()
        new = ob.surface_angles(g, r_plat)
        t_new.append(time.process_time() - t0)
        fl["new"] = np.array(new.sector_deg)
        rec = dict(name=name, across=across, deck=deck, n=len(g), se=new.se_deg)
        for k in EST:
            rec[k] = float(np.nanmean(fl[k]))
            rec[k + "_sd"], rec[k + "_vsd"] = fsd(fl[k]), view_sd(fl[k])
        per.setdefault(across, []).append(rec)
        rows.append(
            f"| {name} | {across} | {deck} | {len(g)} | "
            + " | ".join(f"{rec[k]:.2f} ({rec[k + '_sd']:.2f} / {rec[k + '_vsd']:.2f})" for k in EST)
            + f" | {new.se_deg:.2f} | {1000 * new.band_m[0]:.1f}-{1000 * new.band_m[1]:.1f} |"
        )
    summ, bias = [], []
    for across, recs in sorted(per.items()):
        f = lambda k, recs=recs: np.nanmedian([r[k] for r in recs])  # noqa: E731
        ratio = np.nanmedian([r["new_sd"] / r["sec_sd"] for r in recs])
        vratio = np.nanmedian([r["new_vsd"] / r["sec_sd"] for r in recs])
        groups = {}
        for r in recs:
            groups.setdefault(condition(r["name"]), []).append(r)
        reps = [v for v in groups.values() if len(v) > 1]
        p2p = {
            k: (np.mean([np.std([r[k] for r in v], ddof=1) for v in reps]) if reps else math.nan) for k in EST
        }
        summ.append(
            f"| {across} | {len(recs)} | {decks(r['deck'] for r in recs)} | "
            + " | ".join(f"{f(k + '_sd'):.2f} / {f(k + '_vsd'):.2f}" for k in EST)
            + f" | {ratio:.2f} | {vratio:.2f} | "
            + " / ".join(f"{p2p[k]:.2f}" for k in ("cam", "sec", "new"))
            + " |"
        )
        d = {k: np.array([r[k] - r["cam"] for r in recs]) for k in ("sec", "wed", "new")}
        bias.append(
            f"| {across} | {len(recs)} | "
            + " | ".join(
                f"{v.mean():+.2f} ± {(v.std(ddof=1) / math.sqrt(v.size) if v.size > 1 else math.nan):.2f} "
                f"(worst {v[np.argmax(abs(v))]:+.2f})"
                for v in d.values()
            )
            + f" | {np.median([r['se'] for r in recs]):.2f} |"
        )
    cones = []
    for a in (25.0, 35.0, 45.0, 55.0):
        for across in (20, 40):
            got = {k: [] for k in ("cam", "sec", "new", "sec_sd", "new_sd")}
            for seed in range(3):
                g, Rb = grain_cone(a, across, jitter=0.3, seed=100 * seed + int(a) + across)
                sec, new = ob.sector_angles(g, Rb), ob.surface_angles(g, Rb)
                got["cam"].append(np.nanmean(camera(g, Rb, 1e-3)))
                got["sec"].append(sec.mean_deg)
                got["new"].append(new.mean_deg)
                got["sec_sd"].append(sec.sd_deg)
                got["new_sd"].append(new.sd_deg)
            m = {k: float(np.mean(v)) for k, v in got.items()}
            cones.append(
                f"| {a:.0f} | {across} | {m['cam'] - a:+.2f} | {m['sec'] - a:+.2f} | {m['new'] - a:+.2f} "
                f"| {m['new'] - m['cam']:+.2f} | {m['sec_sd']:.2f} | {m['new_sd']:.2f} |"
            )
    uneven = []
    for base, amp, mode in ((35.0, 4.0, 2), (35.0, 4.0, 3), (30.0, 3.0, 1), (45.0, 5.0, 2)):
        for across in (20, 40):
            g, Rb, true = uneven_cone(base, amp, mode, across, jitter=0.3, seed=across + mode, phase=0.3)
            point = np.array([true(2 * math.pi * k / 8) for k in range(8)])
            side = np.array([side_truth(true, k) for k in range(8)])
            cam = camera(g, Rb, 1e-3)
            sec = np.array(ob.sector_angles(g, Rb).angles_deg)
            new = np.array(ob.surface_angles(g, Rb).sector_deg)
            rms = lambda e: float(np.sqrt(np.nanmean(np.square(e))))  # noqa: E731
            uneven.append(
                f"| {base:.0f} + {amp:.0f} cos {mode}phi | {across} | {fsd(point):.2f} / {fsd(side):.2f} "
                f"| {fsd(cam):.2f} | {fsd(sec):.2f} | {fsd(new):.2f} | {rms(cam - point):.2f} "
                f"| {rms(sec - point):.2f} "
                f"| {rms(new - side):.2f} ({np.nanmax(abs(new - side)):.2f}) | {np.nanmean(new - side):+.2f} "
                f"| {np.corrcoef(new, side)[0, 1]:.2f} |"
            )
    md = [
        "# DEM-pile angle: a low-scatter estimator from the grain coordinates against the exact views and "
        "the camera route",
        "",
        f"Generated by `python bench/bench_surface.py`. CPU: {cpu_model()}, load {loadavg()}.",
        "",
        "Estimators, each giving 8 flank angles (sides at azimuth 2 pi k / 8): **camera** = the image method "
        "on the silhouettes of 4 views (repose.measure_mask); **sector** = the paper's method on the 4 exact "
        "outlines (sector_angles; its SD is `sector_sd_deg`); **wedge envelope** = the free-surface "
        "estimator of 2026-12-16 (line fits of the upper envelope of 45-degree wedges; `wedge_angles` in "
        "this script); **side lines** = `observables.surface_angles` now (`surface_deg`): per side, the "
        "mean over 8 cameras covering that side's own 45 degrees of straight-line fits of the exact "
        "outline over one flank band (the median of the sector views' linear intervals).",
        "",
        "Inputs: the deck column says which deck each pile was made on (from its spec.json): the fixed "
        "deck (#11: atom IDs and contact history kept, `delete_atoms ... compress no`; run settings from "
        "one owner) or the old deck (before #11: atom IDs renumbered at every check). 13 grains across: the "
        "tiny piles (tests/data, fixed deck). 20 grains: the `small` preset's piles (tests/data/small_piles, "
        "fixed deck), where present. 30-60 grains: tests/data/large_piles (all 9 re-recorded on the "
        "fixed deck).",
        "",
        "## View-to-view scatter per pile size",
        "",
        "Median over piles of the SD over 8 flanks / over 4 views (a view = the mean of its two opposite "
        "flanks, what one photo reads). Ratio (flank) = median over piles of side-lines flank SD / "
        "`sector_sd_deg` (like for like); ratio (view) = side-lines view SD / `sector_sd_deg` (the goal's "
        "wording). Pile-to-pile SD over replicate piles of one condition (camera / sector / side lines; "
        "nan where the size has no replicates).",
        "",
        "| grains across | piles | deck | "
        + " | ".join(f"{LABEL[k]} SD flank / view" for k in EST)
        + " | ratio (flank) | ratio (view) | pile-to-pile SD cam / sec / side lines |",
        "|---|---|---|---|---|---|---|---|---|---|",
        *summ,
        "",
        "## Bias against the camera route per pile size",
        "",
        "Mean over piles of (estimator - camera route), both the mean of 8 flanks, ± its SE over piles, and "
        "the worst single pile; the last column is the median of surface_se_deg (side-lines SD / sqrt 8).",
        "",
        "| grains across | piles | sector - camera | wedge envelope - camera | side lines - camera "
        "| median surface_se_deg |",
        "|---|---|---|---|---|---|",
        *bias,
        "",
        f"CPU time per pile (median, time.process_time; the wall clock on this shared machine moves "
        f"10-fold): "
        f"sector_angles {1000 * np.median(t_sec):.0f} ms, surface_angles "
        f"{1000 * np.median(t_new):.0f} ms.",
        "",
        "## Known answer 1: round grain cones (synthgrains.grain_cone, jitter 0.3 radii, 3 seeds each)",
        "",
        "Error = mean over the 3 cones of (estimator's pile angle - true angle); SD = mean flank SD.",
        "",
        "| true deg | grains across | camera error | sector error | side lines error | side lines - camera "
        "| sector SD | side lines SD |",
        "|---|---|---|---|---|---|---|---|",
        *cones,
        "",
        "## Known answer 2: cones whose angle changes around the axis (synthgrains.uneven_cone, jitter 0.3)",
        "",
        "alpha(phi) = base + amp cos(mode (phi - 0.3)); the true flank angle of a view is that of the exact "
        "silhouette of the smooth surface (a straight line: atan min_psi tan alpha(theta + psi) / cos psi). "
        "True SD: over the 8 flank azimuths (point) / over the 8 sides' camera-averaged truths (side, what "
        "side lines estimate: cos(m phi) kept to sin(m pi/8) / (m pi/8), 0.97 / 0.90 / 0.78 for m = 1 / 2 / "
        "3). RMS error per flank: camera and sector against the point truth, side lines against the side "
        "truth (worst in brackets); mean error and correlation of side lines with the side truth.",
        "",
        "| surface | grains across | true SD point / side | camera SD | sector SD | side lines SD "
        "| camera RMS err | sector RMS err | side lines RMS err (worst) | side lines mean err "
        "| side lines corr |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
        *uneven,
        "",
        "## Every pile",
        "",
        "Each estimator: mean of 8 flanks (SD flank / view); surface_se_deg; the flank band (mm from the "
        "axis).",
        "",
        "| pile | across | deck | grains | "
        + " | ".join(LABEL[k] for k in EST)
        + " | surface_se_deg | band mm |",
        "|---|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
    ]
    out = Path(__file__).with_name("surface.md")
    md += kept_changes(out)
    out.write_text("\n".join(md) + ("\n" if md[-1] else ""))
    print("\n".join(md))


if __name__ == "__main__":
    main()
