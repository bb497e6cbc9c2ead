"""Numbers as people read them: the one number formatter of the CLI, the summaries and the report.

`fmt` writes a value with a chosen number of decimals (or significant digits); `cell` picks the digits by
magnitude for a table cell of the HTML report and escapes it. Missing values (None, NaN, ±inf) are shown
as a dash, never as a made-up number.
"""

from __future__ import annotations

import html
import math
import numbers

DASH = "–"  # a missing value in the report


def _fractional(v) -> bool:
    """A real number that is not an integer type (float, numpy float)."""
    return isinstance(v, numbers.Real) and not isinstance(v, numbers.Integral)


def fmt(v, digits: int = 2, *, sig: bool = False, missing: str = "-") -> str:
    """v with `digits` decimals (`sig`: significant digits); `missing` for None, NaN or ±inf; integers,
    bools and other values as str()."""
    if v is None or (_fractional(v) and not math.isfinite(v)):
        return missing
    if isinstance(v, numbers.Integral) or not isinstance(v, numbers.Real):
        return str(v)
    return f"{v:.{digits}{'g' if sig else 'f'}}"


def cell(v, digits: int = 3) -> str:
    """A report cell, HTML-escaped, `digits` by magnitude: significant below 1 and from 1e4, digits − 1
    decimals from 1, digits − 2 from 100; 0 as '0'; integers whole; bools yes/no; missing as a dash."""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if _fractional(v) and math.isfinite(v):
        a = abs(v)
        if a == 0:
            return "0"
        if a >= 1e4 or a < 1:
            return fmt(v, digits, sig=True)
        return fmt(v, digits - (2 if a >= 100 else 1))
    return html.escape(fmt(int(v) if isinstance(v, numbers.Integral) else v, missing=DASH))
