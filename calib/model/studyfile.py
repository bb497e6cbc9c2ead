"""The ONE writer of a study file's `[calibrated]` and `[effects.*]` tables; every other line is kept
verbatim.

The optimum of the route, the measurement calibrator and `extend` all write through here, so the study file
has one layout however it was calibrated, and every write is validated before it replaces the file.
"""

from __future__ import annotations

import re
import time
from pathlib import Path

from calib.model.study import PARAM_KEYS, PARAMETERS, parse

_TABLE = re.compile(r"^\s*\[", re.M)
OUR_NOTE = "# written by snowcal"


def study_file(path) -> Path:
    """`path` if it is a file, else `<path>/study.toml`."""
    p = Path(path)
    return p / "study.toml" if p.is_dir() else p


def calibrated_toml(text: str, values: dict[str, float], note: str = "") -> str:
    """The study text with its `[calibrated]` table replaced (or appended); every other line kept verbatim."""
    lines = ["[calibrated]"]
    if note:
        lines.append(f"# {note}")
    for k in PARAM_KEYS:
        if k in values:
            lines.append(f"{k}{PARAMETERS[k][1]} = {float(values[k])!r}")
    block = "\n".join(lines) + "\n"
    m = re.search(r"^\[calibrated\][^\n]*\n?", text, re.M)
    if m is None:
        sep = "" if text.endswith("\n\n") else ("\n" if text.endswith("\n") else "\n\n")
        return text + sep + block
    nxt = _TABLE.search(text, m.end())
    end = nxt.start() if nxt else len(text)
    # the user's comments inside the old table are kept (after the new keys); our own note is replaced
    kept = [
        ln
        for ln in text[m.end() : end].splitlines()
        if ln.strip().startswith("#") and not ln.strip().startswith(OUR_NOTE)
    ]
    body = block + ("\n".join(kept) + "\n" if kept else "")
    tail = text[end:]
    return text[: m.start()] + body + ("\n" + tail if tail else "")


def _is_effects_header(line: str) -> bool:
    head = line.strip().split("#")[0].strip()
    return head == "[effects]" or head.startswith("[effects.")


def effects_toml(text: str, effects: dict[str, dict[str, float]], note: str = "") -> str:
    """The study text with every `[effects]` / `[effects.NAME]` table replaced by `effects` (appended at the
    end)."""
    out, skip = [], False
    for line in text.splitlines():
        if line.strip().startswith("["):
            skip = _is_effects_header(line)
        if not skip:
            out.append(line)
    while out and not out[-1].strip():
        out.pop()
    for name, params in effects.items():
        out += ["", f"[effects.{name}]" + (f"   # {note}" if note else "")]
        out += [f"{k} = {float(v)!r}" for k, v in params.items()]
    return "\n".join(out) + "\n"


def with_calibration(
    text: str, values: dict[str, float], effects: dict | None = None, by: str = "snowcal"
) -> str:
    """The study text with `[calibrated]` = `values` and, when `effects` is given, the `[effects.*]`
    tables."""
    if effects is not None:
        text = effects_toml(text, effects, note=f"added by {by}")
    return calibrated_toml(text, values, note=f"written by {by} {time.strftime('%Y-%m-%d %H:%M')}")


def write_calibrated(
    path,
    values: dict[str, float],
    by: str = "snowcal optimize",
    effects: dict | None = None,
    source: str | None = None,
) -> Path:
    """Write `[calibrated]` (and `[effects.*]` when given) into the study file `path`, validated before it
    replaces the file. `source`: the study text to start from (default: the file's own text, e.g. another
    study's when `extend` writes a new study)."""
    p = study_file(path)
    text = p.read_text() if source is None else source
    new = with_calibration(text, values, effects, by)
    parse(new, str(p), p.resolve().parent)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.name}.tmp")
    tmp.write_text(new)
    tmp.replace(p)
    return p
