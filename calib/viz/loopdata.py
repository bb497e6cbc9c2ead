"""Read what a study folder holds for the report: route stages and the loop's JSON files, defensively.

Every reader returns a plain dict or None and never raises on a missing, older or newer file: the
report says "not available" for what it cannot read. `read_stage` is the one place that turns a route
stage into a dict (swap it for the stage result objects' `from_json(...).to_json()` later).
"""

from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

LOOP_KINDS = ("compare", "diagnose", "plan", "extend")
_FILES = {"compare": "compare.json", "diagnose": "diagnosis.json", "plan": "plan.json"}
_TIME_KEYS = ("finished_utc", "written_utc", "timestamp_utc", "timestamp", "created_utc", "time_utc")


def read_json(path) -> dict | None:
    """The JSON object in `path`, or None when it is missing, unreadable or not an object."""
    try:
        d = json.loads(Path(path).read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    return d if isinstance(d, dict) else None


def read_stage(root, stage: str) -> dict | None:
    """A classic-route stage's summary (`results/<stage>/stage.json`) as a dict, or None."""
    return read_json(Path(root) / "results" / stage / "stage.json")


def num(v) -> float:
    """A finite float or NaN (None, strings, bools and non-finite values give NaN)."""
    if isinstance(v, bool) or v is None:
        return math.nan
    try:
        f = float(v)
    except (TypeError, ValueError):
        return math.nan
    return f if math.isfinite(f) else math.nan


def _when(data: dict | None, path: Path) -> float:
    """When a step was done: a recorded timestamp if the file has one, else the file's mtime."""
    for k in _TIME_KEYS:
        v = (data or {}).get(k)
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            return float(v)
        if isinstance(v, str):
            for fmt in ("%Y-%m-%dT%H:%M:%SZ", "%Y-%m-%dT%H:%M:%S", "%Y-%m-%d %H:%M:%S", "%Y-%m-%d %H:%M"):
                try:
                    return time.mktime(time.strptime(v[:19] if "T" in v or len(v) > 16 else v, fmt))
                except ValueError:
                    continue
    try:
        return path.stat().st_mtime
    except OSError:
        return 0.0


@dataclass
class Step:
    """One thing the user did in the loop: kind, measurement set (file stem), the study it ran on, its
    data."""

    kind: str
    set: str
    root: Path  # folder of the study the command ran on (base or extended-*)
    folder: Path  # where its files are
    data: dict
    when: float
    images: list = field(default_factory=list)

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
    """Every compare / diagnose / plan / extend result under the study folder, oldest first."""
    root = Path(root)
    steps = []
    for st in _studies(root):
        for kind, name in _FILES.items():
            base = st / "results" / kind
            if not base.is_dir():
                continue
            for folder in sorted(p for p in base.iterdir() if p.is_dir()):
                f = folder / name
                data = read_json(f)
                if data is None:
                    continue
                imgs = sorted(folder.glob("*.png"))
                steps.append(Step(kind, folder.name, st, folder, data, _when(data, f), imgs))
        if st is not root:
            f = st / "extend.json"
            data = read_json(f)
            fit = read_json(st / "extend-fit.json") or {}
            if data is None and not fit:
                continue
            data = dict(data or {})
            data.setdefault("_fit_file", fit)
            meas = data.get("measurements") or fit.get("measurements")
            imgs = [p for p in (st / "rmse_fall.png",) if p.is_file()]
            steps.append(
                Step(
                    "extend",
                    _stem_of(meas) or "?",
                    st.parent,
                    st,
                    data,
                    _when(data, f if f.is_file() else st / "extend-fit.json"),
                    imgs,
                )
            )
    steps.sort(key=lambda s: (s.when, LOOP_KINDS.index(s.kind)))
    return steps


def measurement_paths(root, steps: list[Step]) -> dict[str, Path]:
    """Measurement-set stem -> its CSV: the recorded path if it exists, else `<stem>.csv` near the study."""
    root = Path(root)
    out: dict[str, Path] = {}
    recorded = {}
    for s in steps:
        for p in (s.data.get("measurements"), (s.data.get("_fit_file") or {}).get("measurements")):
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


def read_csv_rows(path) -> list[dict]:
    """The measurement CSV's rows as dicts of stripped strings (empty list when unreadable)."""
    try:
        with open(path, newline="") as fh:
            return [{(k or "").strip(): (v or "").strip() for k, v in r.items()} for r in csv.DictReader(fh)]
    except (OSError, csv.Error, UnicodeDecodeError):
        return []
