"""Shared fixtures: a tiny study in tmp_path, its TOML text, and the `liggghts` marker.

Tests marked `@pytest.mark.liggghts` run the real engine. They are skipped only when the binary is
missing; set SNOWCAL_REQUIRE_LIGGGHTS=1 (CI does) to turn a missing binary into a failure, so the
suite can never pass in CI by silently skipping them.
"""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

import pytest

DATA = Path(__file__).parent / "data"


def _have_liggghts() -> bool:
    return (
        shutil.which(os.environ.get("SNOWCAL_LIGGGHTS", "liggghts")) is not None
        and shutil.which("mpirun") is not None
    )


HAVE_LIGGGHTS = _have_liggghts()


def pytest_collection_modifyitems(config, items):
    if HAVE_LIGGGHTS:
        return
    if os.environ.get("SNOWCAL_REQUIRE_LIGGGHTS") or os.environ.get("CI"):
        raise pytest.UsageError(
            "LIGGGHTS (or mpirun) not found but CI/SNOWCAL_REQUIRE_LIGGGHTS is set: "
            "install it with `apt-get install liggghts`"
        )
    skip = pytest.mark.skip(reason="LIGGGHTS binary not found (apt-get install liggghts)")
    for item in items:
        if "liggghts" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def tiny_text() -> str:
    """The tiny preset's study.toml text."""
    from calib.model.presets import study_text

    return study_text("tiny", name="tiny")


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


@pytest.fixture
def tiny_study(tmp_path):
    """A freshly written tiny study folder (tmp_path/tiny) and its loaded Study."""
    from calib.model.presets import init_study
    from calib.model.study import load

    folder = tmp_path / "tiny"
    init_study(folder, "tiny")
    return load(folder)


@pytest.fixture(scope="session")
def session_tiny(tmp_path_factory):
    """One tiny study shared by the LIGGGHTS tests of a session (its runs/ cache is shared too)."""
    from calib.model.presets import init_study
    from calib.model.study import load

    folder = tmp_path_factory.mktemp("session") / "tiny"
    init_study(folder, "tiny")
    return load(folder)
