"""Read what a study folder holds for the report: route stages and the loop's JSON files, defensively.

Every reader returns a result object (the loop's steps: calib.validate.results, read by `from_json`), a
plain dict or None and never raises on a missing, older or newer file: the report says "not available"
for what it cannot read. `read_stage` is the one place that turns a route stage into a dict.
"""

from __future__ import annotations

import base64
import csv
import io
import json
import math
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from PIL import Image  # pillow: a dependency of matplotlib

from calib.errors import UserError
from calib.validate.fit_result import FitResult
from calib.validate.results import RESULTS, DiagnosisResult, ExtendResult, LoopResult

FIT = FitResult.STAGE  # `calibrate --measurements`: results/calibrate-measurements/<set>/fit.json
LOOP_KINDS = (FIT, "compare", "diagnose", "plan", "extend")
_FILES = {FIT: FitResult.FILE, "compare": "compare.json", "diagnose": "diagnosis.json", "plan": "plan.json"}
_KINDS = {**RESULTS, FIT: FitResult}
IMAGE_BYTES = 200_000  # a plot larger than this is embedded as a 256-colour PNG (the page's budget)
_TIME_KEYS = ("created_utc", "finished_utc", "written_utc", "timestamp_utc", "timestamp", "time_utc")


def read_json(path) -> dict | None:
    """The JSON object in `path`, or None when it is missing, unreadable or not an object."""
    try:
        d = json.loads(Path(path).read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    return d if isinstance(d, dict) else None


def embed_png(path, caption: str) -> dict | None:
    """A PNG a step wrote as an embedded image (caption, data URI, wide); one over IMAGE_BYTES as a
    256-colour copy (same pixel size); None when the file is missing."""
    p = Path(path)
    if not p.is_file():
        return None
    data = p.read_bytes()
    try:
        with Image.open(p) as im:
            wide = im.width > 800  # a multi-panel figure: shown at the page's width, not 560 px
    except OSError:
        wide = False
    if len(data) > IMAGE_BYTES:
        buf = io.BytesIO()
        with Image.open(p) as im:
            im.convert("RGB").quantize(256).save(buf, "PNG", optimize=True)
        data = min(data, buf.getvalue(), key=len)
    return {
        "caption": caption,
        "uri": "data:image/png;base64," + base64.b64encode(data).decode("ascii"),
        "wide": wide,
    }


def read_stage(root, stage: str) -> dict | None:
    """A classic-route stage's summary (`results/<stage>/stage.json`) as a dict, or None."""
    return read_json(Path(root) / "results" / stage / "stage.json")


def recorded_time(res: LoopResult | dict | None) -> float | None:
    """When a step was done, as its result (or a step file's dict as written) records it (`created_utc`,
    or a time key of another version; ISO 8601 UTC or epoch seconds); None when it records no time (older
    files). File mtimes are not used: a copy (`cp -r`) resets them."""
    if not isinstance(res, LoopResult):
        res = LoopResult.from_json({k: v for k, v in (res or {}).items() if k != "stage"})
    for k in _TIME_KEYS:
        v = res.value(k)
        if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
            return float(v)
        if isinstance(v, str) and v.strip():
            try:
                t = datetime.fromisoformat(v.strip().replace("Z", "+00:00"))
            except ValueError:
                continue
            return (t if t.tzinfo else t.replace(tzinfo=timezone.utc)).timestamp()
    return None


@dataclass
class Step:
    """One thing the user did in the loop: kind, measurement set (file stem), the study it ran on and its
    result (a calib.validate.results object, read from its file)."""

    kind: str
    set: str
    root: Path  # folder of the study the command ran on (base or extended-*)
    folder: Path  # where its files are
    result: LoopResult
    when: float | None  # the time the result records, None for an older file
    images: list = field(default_factory=list)
    depth: int = 0  # 0: the study itself; 1: an extended-* study below it, ...

    @property
    def study_label(self) -> str:
        return self.root.name


def _stem_of(path_text) -> str | None:
    return Path(str(path_text)).stem if path_text else None


def _studies(root: Path, depth: int = 3) -> list[Path]:
    """The study folder and every `extended-*` study below it (an extension of an extension too)."""
    out = [root]
    if depth > 0:
        for d in sorted(root.glob("extended-*")):
            if (d / "study.toml").is_file():
                out += _studies(d, depth - 1)
    return out


def discover(root) -> list[Step]:
    """Every calibrate --measurements / compare / diagnose / plan / extend result under the study folder,
    oldest first."""
    root = Path(root)
    steps = []
    for st in _studies(root):
        depth = len(st.relative_to(root).parts)
        for kind, name in _FILES.items():
            base = st / "results" / kind
            if not base.is_dir():
                continue
            for folder in sorted(p for p in base.iterdir() if p.is_dir()):
                res = _result(_KINDS[kind], read_json(folder / name))
                if res is None:
                    continue
                imgs = sorted(folder.glob("*.png"))
                steps.append(Step(kind, folder.name, st, folder, res, recorded_time(res), imgs, depth))
        if st is not root:
            f = st / "extend.json"
            data = read_json(f)
            fit = read_json(st / "extend-fit.json") or {}
            if data is None and not fit:
                continue
            res = _result(ExtendResult, data or {})
            if res is None:
                continue
            res.fit_file = fit
            meas = _measurements_of(res) or res.fit_file_record().measurements
            imgs = [p for p in (st / "rmse_fall.png",) if p.is_file()]
            steps.append(
                Step("extend", _stem_of(meas) or "?", st.parent, st, res, recorded_time(res), imgs, depth - 1)
            )
    return order_steps(steps)


def _result(cls, data: dict | None) -> LoopResult | None:
    """The file's dict as a result object, or None when it is none or not of that kind."""
    if data is None:
        return None
    try:
        return cls.from_json(data)
    except (UserError, TypeError):
        return None


def order_steps(steps: list[Step]) -> list[Step]:
    """The steps in the order they were made: by their recorded times when every file records one, else
    in the order of the work (the study before its extensions; compare, diagnose, plan, extend)."""
    if steps and all(s.when is not None for s in steps):
        return sorted(steps, key=lambda s: (s.when, s.depth, LOOP_KINDS.index(s.kind)))
    return sorted(steps, key=lambda s: (s.depth, LOOP_KINDS.index(s.kind), s.when or 0.0, s.set))


def measurement_paths(root, steps: list[Step]) -> dict[str, Path]:
    """Measurement-set stem -> its CSV: the recorded path if it exists, else `<stem>.csv` near the study."""
    root = Path(root)
    out: dict[str, Path] = {}
    recorded = {}
    for s in steps:
        fit_file = s.result.fit_file_record().measurements if isinstance(s.result, ExtendResult) else None
        for p in (_measurements_of(s.result), fit_file):
            if p:
                recorded.setdefault(_stem_of(p), []).append(Path(str(p)))
    for stem in {s.set for s in steps}:
        cands = recorded.get(stem, [])
        for base in (root, root.parent):
            cands += [base / f"{stem}.csv", *sorted(base.glob(f"*/{stem}.csv"))]
        for c in cands:
            if c.is_file():
                out[stem] = c
                break
    return out


def _measurements_of(res: LoopResult):
    """The measurements CSV a result names (a diagnosis field; an unknown key of the others' files)."""
    if isinstance(res, FitResult):
        return res.measurements or None
    if isinstance(res, DiagnosisResult):
        return res.measurements
    return res.value("measurements")


def read_csv_rows(path) -> list[dict]:
    """The measurement CSV's rows as dicts of stripped strings (empty list when unreadable)."""
    try:
        with open(path, newline="") as fh:
            return [{(k or "").strip(): (v or "").strip() for k, v in r.items()} for r in csv.DictReader(fh)]
    except (OSError, csv.Error, UnicodeDecodeError):
        return []
