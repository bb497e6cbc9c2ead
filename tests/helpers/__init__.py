"""Helpers shared by the tests: where the recorded data live, study-text edits, whether LIGGGHTS is here.

The fixtures built on them (tiny studies, the recorded polydisperse world, `recorded_only`) are in
`helpers.fixtures`; tests/conftest.py imports them so that pytest finds them in every test folder.
Tests import the plain helpers with `from helpers import DATA, set_key`.
"""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

DATA = Path(__file__).parent.parent / "data"  # tests/data: recorded piles, worlds and studies
POLY = DATA / "hidden_polydisperse"


def have_liggghts() -> bool:
    """The LIGGGHTS binary (SNOWCAL_LIGGGHTS, default `liggghts`) and mpirun are both on PATH."""
    return (
        shutil.which(os.environ.get("SNOWCAL_LIGGGHTS", "liggghts")) is not None
        and shutil.which("mpirun") is not None
    )


def set_key(text: str, key: str, value: str, section: str | None = None) -> str:
    """Replace `key = ...` (first occurrence, or the first one after `[section]`) in study TOML text."""
    start = 0
    if section is not None:
        m = re.search(rf"^\[{re.escape(section)}\][ \t]*(#.*)?$", text, flags=re.M)
        assert m, section
        start = m.end()
    pat = re.compile(rf"^{re.escape(key)}\s*=.*$", flags=re.M)
    m = pat.search(text, start)
    assert m, f"{key} not found in study text"
    return text[: m.start()] + f"{key} = {value}" + text[m.end() :]
