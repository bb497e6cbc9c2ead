"""DEM-pile angle estimators on recorded piles and smooth grain cones; writes bench/surface.md.

For each pile: the camera route (silhouette of 4 views, the image method, mean of 8 flanks), the paper's
method on 8 exact views (sector_mean_deg, sector_sd_deg) and the free-surface estimator
(surface_deg, surface_sd_deg, surface_se_deg). View-to-view SD per flank (8 flanks) and per view (the
mean of a view's two flanks, which is what one photograph reads; 4 views); pile-to-pile SD over the
replicate piles of one condition.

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

from calib.measure import observables as ob  # noqa: E402
from calib.measure import repose  # noqa: E402
from calib.measure.synthgrains import grain_cone  # noqa: E402
from calib.sim.spec import RunSpec  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / "tests" / "data"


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
    for folder in sorted(DATA.glob("pile_*")) + sorted((DATA / "large_piles").glob("d*")):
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
    return name.rsplit("_s", 1)[0] if name.startswith("d") else name


def main():
    rows, per = [], {}
    t_sec, t_surf = [], []
    for name, across, g, r_plat, thick, deck in piles():
        cam = camera(g, r_plat, thick)
        t0 = time.perf_counter()
        sec = ob.sector_angles(g, r_plat)
        t_sec.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        sur = ob.surface_angles(g, r_plat)
        t_surf.append(time.perf_counter() - t0)
        cm = float(np.nanmean(cam))
        rec = dict(
            name=name,
            across=across,
            deck=deck,
            n=len(g),
            cam=cm,
            cam_sd=float(np.nanstd(cam, ddof=1)),
            cam_vsd=view_sd(cam),
            sec=sec.mean_deg,
            sec_sd=sec.sd_deg,
            sec_vsd=view_sd(sec.angles_deg),
            sur=sur.mean_deg,
            sur_sd=sur.sd_deg,
            sur_vsd=view_sd(sur.sector_deg),
            sur_se=sur.se_deg,
        )
        per.setdefault(across, []).append(rec)
        rows.append(
            f"| {name} | {across} | {deck} | {len(g)} | {cm:.2f} "
            f"| {rec['cam_sd']:.2f} / {rec['cam_vsd']:.2f} "
            f"| {sec.mean_deg:.2f} | {sec.sd_deg:.2f} / {rec['sec_vsd']:.2f} | {sur.mean_deg:.2f} "
            f"| {sur.sd_deg:.2f} / {rec['sur_vsd']:.2f} | {sur.se_deg:.2f} |"
        )
    summ = []
    for across, recs in sorted(per.items()):
        f = lambda k, recs=recs: np.nanmedian([r[k] for r in recs])  # noqa: E731
        bias_sec = np.mean([r["sec"] - r["cam"] for r in recs])
        bias_sur = np.mean([r["sur"] - r["cam"] for r in recs])
        groups = {}
        for r in recs:
            groups.setdefault(condition(r["name"]), []).append(r)
        reps = [v for v in groups.values() if len(v) > 1]
        p2p = {
            k: (np.mean([np.std([r[k] for r in v], ddof=1) for v in reps]) if reps else math.nan)
            for k in ("cam", "sec", "sur")
        }
        summ.append(
            f"| {across} | {len(recs)} | {decks(r['deck'] for r in recs)} "
            f"| {f('cam_sd'):.2f} / {f('cam_vsd'):.2f} | {f('sec_sd'):.2f} / "
            f"{f('sec_vsd'):.2f} | {f('sur_sd'):.2f} / {f('sur_vsd'):.2f} | {f('sur_sd') / f('sec_sd'):.2f} "
            f"| {bias_sec:+.2f} | {bias_sur:+.2f} | {p2p['cam']:.2f} / {p2p['sec']:.2f} / {p2p['sur']:.2f} |"
        )
    cones = []
    for a in (25.0, 35.0, 45.0, 55.0):
        for across in (20, 40):
            g, Rb = grain_cone(a, across, jitter=0.3, seed=int(a) + across)
            cam = camera(g, Rb, 1e-3)
            sec, sur = ob.sector_angles(g, Rb), ob.surface_angles(g, Rb)
            cones.append(
                f"| {a:.0f} | {across} | {np.nanmean(cam):.2f} | {sec.mean_deg:.2f} | {sur.mean_deg:.2f} "
                f"| {sur.sd_deg:.2f} |"
            )
    md = [
        "# DEM-pile angle: free-surface estimator against the exact views and the camera route",
        "",
        f"Generated by `python bench/bench_surface.py`. CPU: {cpu_model()}, load {loadavg()}.",
        "",
        "Inputs: the deck column says which deck each pile was made on (from its spec.json): the fixed "
        "deck (#11: atom IDs and contact history kept, `delete_atoms ... compress no`; run settings from "
        "one owner) or the old deck (before #11: atom IDs renumbered at every check). The 13-grain tiny "
        "piles (tests/data) were re-recorded on the fixed deck on 2026-12-16; the 30-60-grain piles "
        "(tests/data/large_piles) were recorded on 2026-12-13 on the old deck and not re-recorded (25 min "
        "of LIGGGHTS each), so their rows compare estimators on the same dumps but are not piles of the "
        "fixed model.",
        "",
        "Per pile size (grains across the platform): median SD over 8 flanks / over 4 views "
        "(a view = the mean "
        "of its two flanks, what one photo reads); bias = mean over piles of "
        "(estimator - camera route, the "
        "image method on 4 silhouettes, 8 flanks); pile-to-pile SD over replicate piles of one condition "
        "(camera / sectors / surface; - where the size has no replicates).",
        "",
        "| grains across | piles | deck | camera SD flank / view | sector SD flank / view "
        "| surface SD flank / view | surface / sector SD (flank) | sector - camera | surface - camera "
        "| pile-to-pile SD cam / sec / surf |",
        "|---|---|---|---|---|---|---|---|---|---|",
        *summ,
        "",
        f"Time per pile (median): sector_angles {1000 * np.median(t_sec):.0f} ms, surface_angles "
        f"{1000 * np.median(t_surf):.0f} ms.",
        "",
        "## Smooth grain cones of known angle (calib.measure.synthgrains.grain_cone, jitter 0.3 radii)",
        "",
        "| true deg | grains across | camera route | sector_mean_deg | surface_deg | surface SD |",
        "|---|---|---|---|---|---|",
        *cones,
        "",
        "## Every pile",
        "",
        "| pile | across | deck | grains | camera mean | camera SD flank / view | sector_mean_deg "
        "| sector SD flank / view | surface_deg | surface SD flank / view | surface_se_deg |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
    ]
    out = Path(__file__).with_name("surface.md")
    md += kept_changes(out)
    out.write_text("\n".join(md) + ("\n" if md[-1] else ""))
    print("\n".join(md))


if __name__ == "__main__":
    main()
