"""The base of every result object: a dataclass that round-trips through its JSON file and renders itself.

`to_json()` is the file's dict ('stage' names the kind, then the result's own fields, then the accounting);
`from_json()` reads any file of that kind this package ever wrote (keys it does not know are kept in `extra`,
so nothing is lost on a round trip); `summary()` renders the result as text and HTML the way statsmodels'
results do, so the CLI and the report never parse dict keys. `result["key"]` still works (the field, else
`extra`) for older callers.
"""

from __future__ import annotations

import dataclasses
import html
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from calib.errors import UserError
from calib.jsonsafe import plain

ACCOUNTING = ("piles", "dem_runs", "cached_runs", "liggghts_s", "wall_s")


# ---------------------------------------------------------------------------------------------- Summary


class Summary:
    """A result rendered for people: a title, lines and tables; `as_text()` / `as_html()` (and str())."""

    def __init__(self, title: str):
        self.title = title
        self.parts: list[tuple[str, Any]] = []

    def line(self, text: str) -> Summary:
        self.parts.append(("line", text))
        return self

    def table(self, header: list[str], rows: list[list[str]]) -> Summary:
        """Columns are right-aligned except the first; cells are already formatted strings."""
        self.parts.append(("table", (header, rows)))
        return self

    def as_text(self) -> str:
        out = [self.title]
        for kind, p in self.parts:
            if kind == "line":
                out.append(f"  {p}")
                continue
            header, rows = p
            w = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]
            for r in [header, *rows]:
                cells = [str(c).ljust(w[0]) if i == 0 else str(c).rjust(w[i]) for i, c in enumerate(r)]
                out.append("  " + " ".join(cells).rstrip())
        return "\n".join(out)

    def as_html(self) -> str:
        e = html.escape
        out = [f"<div class='summary'><p><b>{e(self.title)}</b></p>"]
        for kind, p in self.parts:
            if kind == "line":
                out.append(f"<p>{e(p)}</p>")
                continue
            header, rows = p
            head = "".join(f"<th>{e(str(h))}</th>" for h in header)
            body = "".join("<tr>" + "".join(f"<td>{e(str(c))}</td>" for c in r) + "</tr>" for r in rows)
            out.append(f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")
        return "".join(out) + "</div>"

    def __str__(self) -> str:
        return self.as_text()

    def _repr_html_(self) -> str:
        return self.as_html()


@dataclass(kw_only=True)
class Result:
    """Fields every result has (a route stage's or the measurement loop's). piles: piles used; dem_runs:
    new LIGGGHTS runs; cached_runs: reused ones;
    liggghts_s: LIGGGHTS seconds of the new runs; wall_s: stage wall time (s); plots: PNG names in the
    stage folder; extra: stage.json keys this version does not know (kept verbatim)."""

    STAGE: ClassVar[str] = ""
    piles: int = 0
    dem_runs: int = 0
    cached_runs: int = 0
    liggghts_s: float = 0.0
    wall_s: float = 0.0
    plots: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    extra: dict = field(default_factory=dict)

    # --- serialisation: stage.json
    def to_json(self) -> dict:
        """The stage.json dict: 'stage', the stage's own fields, then the accounting (NaN → null)."""
        own = [f.name for f in dataclasses.fields(self) if f.name not in (*ACCOUNTING, "extra")]
        d = {
            "stage": self.STAGE,
            **{k: getattr(self, k) for k in own},
            **{k: getattr(self, k) for k in ACCOUNTING},
            **self.extra,
        }
        return plain(d)

    @classmethod
    def from_json(cls, d: dict) -> Result:
        """A result from a stage.json dict (this version's or an older one's)."""
        if d.get("stage", cls.STAGE) != cls.STAGE:
            raise UserError(f"stage.json is a {d.get('stage')!r} result, not {cls.STAGE!r}")
        names = {f.name for f in dataclasses.fields(cls)} - {"extra"}
        known = {k: v for k, v in d.items() if k in names}
        extra = {k: v for k, v in d.items() if k not in names and k != "stage"}
        missing = [
            f.name
            for f in dataclasses.fields(cls)
            if f.name in names
            and f.name not in known
            and f.default is dataclasses.MISSING
            and f.default_factory is dataclasses.MISSING
        ]
        if missing:
            raise UserError(f"stage.json of {cls.STAGE}: missing {', '.join(missing)}; re-run the stage")
        return cls(**known, extra=extra)

    def save(self, path) -> Path:
        path = Path(path)
        path.write_text(json.dumps(self.to_json(), indent=1) + "\n")
        return path

    @classmethod
    def load(cls, path) -> Result:
        return cls.from_json(json.loads(Path(path).read_text()))

    # --- dict-style access for older callers
    def __getitem__(self, key: str):
        if key == "stage":
            return self.STAGE
        if key in {f.name for f in dataclasses.fields(self)} and key != "extra":
            return getattr(self, key)
        return self.extra[key]

    def __contains__(self, key: str) -> bool:
        try:
            self[key]
        except KeyError:
            return False
        return True

    def get(self, key: str, default=None):
        try:
            return self[key]
        except KeyError:
            return default

    # --- rendering
    def accounting_text(self) -> str:
        return (
            f"{self.piles} piles ({self.dem_runs} new DEM runs, {self.cached_runs} cached), "
            f"{self.wall_s:.0f} s"
        )

    def summary(self) -> Summary:
        raise NotImplementedError

    def _warnings(self, s: Summary) -> Summary:
        for w in self.warnings or []:
            s.line(f"warning: {w}")
        return s
