"""calib.fmt, the one number formatter: text digits, report cells, missing values as a dash."""

from __future__ import annotations

import math

import numpy as np

from calib.fmt import cell, fmt


def test_fmt_decimals_significant_and_missing():
    assert fmt(1.23456) == "1.23" and fmt(1.23456, 4) == "1.2346" and fmt(np.float32(2.5), 1) == "2.5"
    assert fmt(12345.678, 5, sig=True) == "12346" and fmt(0.000123456, 3, sig=True) == "0.000123"
    assert fmt(3) == "3" and fmt(np.int64(7), 3) == "7" and fmt(True) == "True" and fmt("pb12") == "pb12"
    for v in (None, math.nan, math.inf, -math.inf, np.float64("nan")):
        assert fmt(v) == "-" and fmt(v, missing="") == "" and fmt(v, missing="n/a") == "n/a"


def test_cell_digits_by_magnitude():
    assert [cell(v) for v in (0.0, 0.012345, 0.5, 1.2345, 45.678, 123.45, 9999.9, 12345.6)] == [
        "0", "0.0123", "0.5", "1.23", "45.68", "123.5", "9999.9", "1.23e+04"
    ]  # fmt: skip
    assert [cell(v, 4) for v in (0.0084462, 24.5123, 303.333, 117_600.0)] == [
        "0.008446", "24.512", "303.33", "1.176e+05"
    ]  # fmt: skip
    assert cell(True) == "yes" and cell(False) == "no" and cell(np.int64(12)) == "12"
    assert cell(None) == "–" and cell(math.nan) == "–" and cell("a<b") == "a&lt;b"
