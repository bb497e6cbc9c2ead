"""Synthetic measurement sets from a truth model with an effect the model under test lacks.

For each condition row: `replicates` real LIGGGHTS piles of the truth model (own seeds, offset from the
model's), the run's silhouette.png degraded into a photo-like image (blur, lighting gradient, noise,
dark background), measured with calib.repose.measure_image, then Gaussian reading noise added.
Provenance (deck, seed, np, run key, raw result) goes to <out>.provenance.json.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from calib.errors import UserError
from calib.measure import measurements as M
from calib.model.conditions import CONDITION_COLUMNS
from calib.model.study import runs_dir
from calib.sim.batch import run_batch
from calib.sim.conditions import spec_for

SEED_OFFSET = 1000  # truth replicates start here, far from the model's replicates 0..K+P


def load_conditions(path, study) -> list[dict]:
    """Conditions CSV (columns: experiment, any of the condition columns, covariates)."""
    p = Path(path)
    if not p.is_file():
        raise UserError(f"{p}: conditions file not found")
    with open(p, newline="") as fh:
        rows = [{(k or "").strip(): (v or "").strip() for k, v in r.items()} for r in csv.DictReader(fh)]
    if not rows:
        raise UserError(f"{p}: no rows")
    out = []
    for i, rec in enumerate(rows, start=2):
        d = {"experiment": rec.get("experiment") or f"c{i - 1}"}
        for k, v in rec.items():
            if k in ("experiment",) or v == "":
                continue
            if k in CONDITION_COLUMNS and k != "substrate":
                try:
                    d[k] = float(v)
                except ValueError:
                    raise UserError(f"{p.name} line {i} {k}: {v!r} is not a number") from None
            else:
                try:
                    d[k] = float(v) if k != "substrate" else v
                except ValueError:
                    d[k] = v
        cond = {k: d[k] for k in CONDITION_COLUMNS if k in d}
        spec_for(study, cond, where=f"{p.name} line {i}")  # validates
        out.append(d)
    return out


def photo_like(
    silhouette: np.ndarray, rng: np.random.Generator, blur: float = 1.2, noise: float = 6.0
) -> np.ndarray:
    """A binary DEM silhouette (pile 255 on 0) as a grey photograph: soft edge, lighting, sensor noise."""
    import cv2

    img = silhouette.astype(np.float32)
    h, w = img.shape
    fg, bg = rng.uniform(170, 215), rng.uniform(25, 60)
    img = bg + (fg - bg) * img / 255.0
    img = cv2.GaussianBlur(img, (0, 0), blur)
    yy, xx = np.mgrid[0:h, 0:w]
    img = img * (1.0 + 0.08 * (xx / w - 0.5) + 0.05 * (yy / h - 0.5))
    img = img + rng.normal(0, noise, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


# observables synth can add beside the photographed angle, with their relative reading noise
EXTRA_OBSERVABLES = {"height_mm": 0.01, "mass_g": 0.005, "bulk_density_kg_m3": 0.02, "discharge_s": 0.02}
# ... and those read from the same photograph, as the measurements loader reads them (M.FROM_PHOTO), with
# the angle's reading noise
PHOTO_OBSERVABLES = tuple(M.FROM_PHOTO)
DEFAULT_OBSERVABLES = ("angle_deg", "height_mm")


def synth(
    study,
    effects: dict,
    conditions: list[dict],
    out,
    noise_deg: float = 0.5,
    replicates: int = 2,
    values: dict | None = None,
    seed: int = 0,
    observables=DEFAULT_OBSERVABLES,
    pile_seed: int = 0,
    jobs=None,
    progress=None,
    **batch,
) -> dict:
    """Write the measurements CSV `out` (+ images/, provenance); returns a summary.

    `observables`: angle_deg (always, from the photograph) plus any of EXTRA_OBSERVABLES, each a
    truth pile's value with its relative reading noise, and of PHOTO_OBSERVABLES, read from the photo.
    `seed` draws the photographs' degradation and the reading noise; `pile_seed` picks the truth piles'
    replicates (0: the first block; another value gives an independent set of piles, for repeats of a
    whole measurement set).
    """
    extra = _extra_observables(observables)

    out = Path(out)
    img_dir = out.parent / (out.stem + "_images")
    img_dir.mkdir(parents=True, exist_ok=True)
    vals = study.values(values)
    specs, meta = [], []
    first = SEED_OFFSET + pile_seed * len(conditions) * replicates  # every pile_seed its own block
    for ci, c in enumerate(conditions):
        cond = {k: c[k] for k in CONDITION_COLUMNS if k in c}
        for r in range(replicates):
            specs.append(spec_for(study, cond, vals, effects, replicate=first + ci * replicates + r))
            meta.append((ci, r))
    results = run_batch(specs, runs_dir(study), jobs=jobs, progress=progress, **batch)
    rng = np.random.default_rng(seed)
    f = study.scaling["factor"]
    rows, prov = [], []
    for spec, res, (ci, r) in zip(specs, results, meta):
        c = conditions[ci]
        row = {"experiment": f"{c['experiment']}-r{r + 1}", **{k: c.get(k, "") for k in CONDITION_COLUMNS}}
        row.update({k: v for k, v in c.items() if k not in row and k != "experiment"})
        rec = {
            "experiment": row["experiment"],
            "run_key": res.key,
            "status": res.status,
            "seed": res.seed,
            "np": res.np,
            "deck": str(Path(res.run_dir) / "in.deck"),
            "effects": spec.effects,
            "values": spec.values,
            "observables": res.observables,
        }
        if res.status == "ok" and (Path(res.run_dir) / "silhouette.png").is_file():
            _photograph(res, row, rec, rng, img_dir, extra, noise_deg, f)
        elif res.status == "clogged":
            row["clogged"] = "yes"
        else:
            rec["note"] = f"truth run {res.status}: {res.reason}"
            prov.append(rec)
            continue
        rows.append(row)
        prov.append(rec)
    # SD of one measured value about its condition's mean
    sds = _add_sds(rows, prov, meta, extra, noise_deg, study.target["sd_deg"])
    cols = [
        "experiment",
        *CONDITION_COLUMNS,
        "angle_deg",
        "sd_deg",
        *[c for o in extra for c in (o, f"sd_{o}")],
        "image",
        "clogged",
    ]
    M.write_csv(out, rows, cols)
    (out.parent / (out.stem + ".provenance.json")).write_text(
        json.dumps(
            {
                "effects": effects,
                "values": vals,
                "noise_deg": noise_deg,
                "replicates": replicates,
                "runs": prov,
            },
            indent=1,
            default=float,
        )
    )
    return {
        "out": str(out),
        "rows": len(rows),
        "runs": len(specs),
        "new_runs": sum(not r.cached for r in results),
        "pile_sd_deg": sds,
        "failed": [p for p in prov if "note" in p],
    }


def _extra_observables(observables) -> list[str]:
    """The observables beside angle_deg, each checked to be one synth can write."""
    extra = [o for o in observables if o != "angle_deg"]
    for o in extra:
        if o not in EXTRA_OBSERVABLES and o not in PHOTO_OBSERVABLES:
            known = ", ".join(["angle_deg", *EXTRA_OBSERVABLES, *PHOTO_OBSERVABLES])
            raise UserError(f"--observables {o}: unknown (known: {known})")
    return extra


def _photograph(res, row: dict, rec: dict, rng, img_dir: Path, extra: list, noise_deg: float, factor: float):
    """One ok truth pile photographed and measured: its angle (with reading noise) and the extra
    observables (real scale, relative noise) into `row`, the image angle or why none into `rec`."""
    import cv2

    from calib.measure import repose

    sil = cv2.imread(str(Path(res.run_dir) / "silhouette.png"), cv2.IMREAD_GRAYSCALE)
    photo = photo_like(sil, rng)
    name = f"{row['experiment']}.png"
    cv2.imwrite(str(img_dir / name), photo)
    m = repose.measure_image(photo)
    if not (m.ok and math.isfinite(m.mean_deg)):
        rec["note"] = "photo unmeasurable: " + "; ".join(m.warnings)
        row["clogged"] = ""
    else:
        row["image"] = f"{img_dir.name}/{name}"
        row["angle_deg"] = (
            float(m.mean_deg + rng.normal(0, noise_deg)) if noise_deg > 0 else float(m.mean_deg)
        )
        rec["image_angle_deg"] = float(m.mean_deg)
        for o in extra:
            if o in PHOTO_OBSERVABLES:
                v = M.from_photo_value(m, o)
                if math.isfinite(v):
                    row[o] = float(v + rng.normal(0, noise_deg)) if noise_deg > 0 else float(v)
                    rec[f"image_{o}"] = float(v)
                continue
            v = res.observables.get(M.OBSERVABLES[o][0])
            if v is not None and math.isfinite(v):
                row[o] = M.to_real(o, v, factor) * (1 + rng.normal(0, EXTRA_OBSERVABLES[o]))
    row["clogged"] = "no"


def _add_sds(rows: list, prov: list, meta: list, extra: list, noise_deg: float, target_sd: float) -> float:
    """Each row's SD about its condition's mean (sd_deg, sd_<observable>); returns the photo SD.

    Angle: one photograph = one view of one pile, so pile-to-pile + view-to-view (from the truth's 8
    exact views) + camera route + reading noise. Others: pile-to-pile of the replicates (pooled over
    conditions) + their relative reading noise."""
    sds = photo_sd(prov, meta)
    if not math.isfinite(sds):
        sds = _pooled_sd(rows, "angle_deg")
    pooled = {o: _pooled_sd(rows, o) for o in extra}
    for row in rows:
        if "angle_deg" in row:
            row["sd_deg"] = math.sqrt(noise_deg**2 + (sds if math.isfinite(sds) else target_sd) ** 2)
        for o in extra:
            if o in row and math.isfinite(pooled[o]):
                # a photo-read value's scatter already holds its reading noise
                reading = 0.0 if o in PHOTO_OBSERVABLES else EXTRA_OBSERVABLES[o] * row[o]
                row[f"sd_{o}"] = math.sqrt(pooled[o] ** 2 + reading**2)
    return sds


def photo_sd(prov: list[dict], meta: list[tuple[int, int]]) -> float:
    """SD of one photographed angle about its condition's mean, from the truth piles' exact views.

    view-to-view: pooled variance of the n/2 view means (flank k and k + n/2) within each pile;
    pile-to-pile: pooled variance of the piles' all-view means within a condition, less its view part;
    camera route: mean square of photo minus the exact camera view (sectors 0 and n/2).
    """
    views, photo_err = {}, []
    for rec, (ci, _) in zip(prov, meta):
        sec = rec.get("observables", {}).get("sector_deg")
        if rec.get("status") != "ok" or not sec or "image_angle_deg" not in rec:
            continue
        a = np.asarray(sec, float)
        half = len(a) // 2
        v = 0.5 * (a[:half] + a[half:])
        if np.isfinite(v).all():
            views.setdefault(ci, []).append(v)
            photo_err.append(rec["image_angle_deg"] - v[0])
    ss_w = dof_w = ss_b = dof_b = 0.0
    m = 0
    for piles in views.values():
        for v in piles:
            ss_w += float(np.sum((v - v.mean()) ** 2))
            dof_w += len(v) - 1
            m = len(v)
        if len(piles) > 1:
            means = np.array([v.mean() for v in piles])
            ss_b += float(np.sum((means - means.mean()) ** 2))
            dof_b += len(piles) - 1
    if not dof_w or not dof_b or not photo_err:
        return math.nan
    var_w = ss_w / dof_w
    var_b = max(ss_b / dof_b - var_w / m, 0.0)
    return math.sqrt(var_w + var_b + float(np.mean(np.square(photo_err))))


def _pooled_sd(rows, col) -> float:
    groups = {}
    for r in rows:
        if col in r:
            key = tuple(str(r.get(k, "")) for k in CONDITION_COLUMNS)
            groups.setdefault(key, []).append(r[col])
    ss, dof = 0.0, 0
    for g in groups.values():
        if len(g) > 1:
            a = np.asarray(g)
            ss += float(np.sum((a - a.mean()) ** 2))
            dof += len(g) - 1
    return math.sqrt(ss / dof) if dof else math.nan
