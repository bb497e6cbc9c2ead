"""The result of `calibrate --measurements` (the trust-region fit to measured rows) as a result object.

A parameter the measurements pin has a value, an SD and an interval; one they do not pin (a level set:
fewer informative observations than parameters) has its range along the set instead, and the summary
says so in words, never with a '±'.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, ClassVar

from calib.result import Summary
from calib.validate.results import LoopResult, verdict_line

RUNTIME = ("surrogate", "problem")  # live objects a caller may use; never written to the JSON file


@dataclass(kw_only=True)
class FitResult(LoopResult):
    """Trust-region fit of free base parameters (and an effect's strength) to the measured rows.

    names; theta: the point; sd / interval: per parameter (for one not identified, the interval is its
    range along the level set); interval_method: "profile" (surrogate.profile_interval), "gauss-newton"
    or "level set"; interval_open: per parameter, (low, high) ends left at the searched range;
    identified: per parameter; level_set: the set's ranges or None; level: interval level; chi2, dof,
    overdispersion; at_bound / at_limit: per parameter; limit_notes; converged and its reasons; rounds;
    verification; values / effects: what the study takes at theta; n_runs / n_new_runs: piles used /
    new; measurements: the file fitted; study_file_written: the study file [calibrated] went into, or
    None."""

    STAGE: ClassVar[str] = "calibrate-measurements"
    FILE: ClassVar[str] = "fit.json"
    TRANSIENT: ClassVar[tuple] = RUNTIME
    names: list
    theta: list
    sd: list
    interval: list
    interval_method: str = "gauss-newton"
    interval_open: list = field(default_factory=list)
    identified: list = field(default_factory=list)
    level_set: dict | None = None
    level: float = 0.90
    chi2: float = float("nan")
    dof: int = 0
    overdispersion: float = 1.0
    at_bound: list = field(default_factory=list)
    at_limit: list = field(default_factory=list)
    limit_notes: list = field(default_factory=list)
    converged: bool = False
    reasons: list = field(default_factory=list)
    rounds: list = field(default_factory=list)
    verification: Any = None
    values: dict = field(default_factory=dict)
    effects: dict = field(default_factory=dict)
    measurements: str = ""
    study_file_written: str | None = None
    surrogate: Any = field(default=None, repr=False, compare=False)
    problem: Any = field(default=None, repr=False, compare=False)

    def __setitem__(self, key: str, value) -> None:
        """Callers that add or update keys the dict way: a field, else `extra`."""
        if key in {f.name for f in dataclasses.fields(self)} - {"extra"}:
            setattr(self, key, value)
        else:
            self.extra[key] = value

    def summary(self) -> Summary:
        name = f" {self.measurements}" if self.measurements else ""
        s = Summary(f"calibrate --measurements{name}: trust region")
        for line in self.lines():
            s.line(line)
        s.line(self.written_line())
        return self._warnings(s)

    def lines(self) -> list[str]:
        """The rounds, each parameter (identified: value ± SD and interval; not: its range along the level
        set), the notes, and the verdict."""
        out = []
        for r in self.rounds:
            box = ", ".join(
                f"{n} [{a:.4g}, {b:.4g}]" for n, a, b in zip(self.names, r["box_low"], r["box_high"])
            )
            out.append(
                f"round {r['round']}: {box}; {r['points']} points, {r['piles']} new piles; {r['action']}"
            )
        pct = round(100 * self.level)
        ident = self.identified or [True] * len(self.names)
        for i, (n, t, sd, iv) in enumerate(zip(self.names, self.theta, self.sd, self.interval)):
            lim, edge = _flag(self.at_limit, i), _flag(self.at_bound, i)
            tag = "  (at its physical limit)" if lim else "  (at a bound of the search box)" if edge else ""
            if not ident[i]:
                out.append(
                    f"{n} = {t:.5g}: not identified (a level set: {iv[0]:.4g} .. {iv[1]:.4g} along it; "
                    "the point is the chi2 minimum the search reached)"
                )
                continue
            kind = "profile interval" if self.interval_method == "profile" else "interval"
            ends = [side for side, o in zip(("below", "above"), _ends(self.interval_open, i)) if o]
            if ends:
                tag += f"  (open {' and '.join(ends)}: the surrogate's points do not bound it there)"
            out.append(f"{n} = {t:.5g} ± {sd:.2g}  ({pct} % {kind} {iv[0]:.4g} .. {iv[1]:.4g}){tag}")
        out += [f"note: {note}" for note in self.limit_notes]
        out.append(verdict_line(self.converged, self.reasons))
        return out

    def level_set_range(self, name: str) -> tuple[float, float] | None:
        """A parameter's (low, high) along the level set when it is not identified, else None."""
        i = self.names.index(name)
        ident = self.identified or [True] * len(self.names)
        iv = self.interval[i] if i < len(self.interval) else None
        return None if ident[i] or not iv else (float(iv[0]), float(iv[1]))

    def written_line(self) -> str:
        head = f"chi2 {self.chi2:.2f}; {self.n_runs} piles ({self.n_new_runs} new); "
        if self.study_file_written:
            return head + f"wrote [calibrated] to {self.study_file_written}"
        return head + "[calibrated] NOT written (the calibration did not converge; --write-anyway writes it)"


def _ends(values: list, i: int) -> tuple[bool, bool]:
    return (bool(values[i][0]), bool(values[i][1])) if i < len(values) else (False, False)


def _flag(values: list, i: int) -> bool:
    return bool(values[i]) if i < len(values) else False
