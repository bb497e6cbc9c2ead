"""Shared fixtures: a tiny study in tmp_path, its TOML text, and the `liggghts` marker.

Tests marked `@pytest.mark.liggghts` run the real engine. They are skipped only when the binary is
missing; set SNOWCAL_REQUIRE_LIGGGHTS=1 (CI does) to turn a missing binary into a failure, so the
suite can never pass in CI by silently skipping them.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

import pytest

DATA = Path(__file__).parent / "data"
POLY = DATA / "hidden_polydisperse"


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


@pytest.fixture(scope="module")
def poly_world(tmp_path_factory):
    """A copy of the recorded polydisperse world (tests/data/hidden_polydisperse), skipped when its runs
    cannot be this code's: another LIGGGHTS build, or a deck older than the run spec (#11)."""
    from calib.sim.runner import liggghts_build
    from calib.sim.spec import SPEC_VERSION

    if shutil.which("liggghts") is None:
        pytest.skip("LIGGGHTS not installed (the recorded runs are keyed by its build)")
    build = json.loads(next((POLY / "st" / "runs").glob("*/result.json")).read_text())["build"]
    recorded = json.loads(next((POLY / "st" / "runs").glob("*/spec.json")).read_text()).get("spec_version", 1)
    if recorded < SPEC_VERSION:
        pytest.skip(
            "recorded on the deck before #11 (IDs renumbered at checks, polydisperse release at 0.131 s): "
            "re-record with `python tests/data/record_poly_world.py DIR --record` (some hundred tiny piles)"
        )
    if liggghts_build() != build:
        pytest.skip(f"recorded with {build}, this is {liggghts_build()}")
    root = tmp_path_factory.mktemp("poly") / "w"
    shutil.copytree(POLY, root)
    return root


@pytest.fixture
def recorded_only(monkeypatch):
    """LIGGGHTS must not run: every pile the test needs is recorded, and a missing one fails loudly."""
    from calib.sim import runner

    def missing(spec, folder, binary):
        raise AssertionError(
            f"a run is not recorded in {folder.parents[1]} (template, effect, statistics or build changed): "
            "re-record the world (tests/data/record_world.py)"
        )

    monkeypatch.setattr(runner, "execute", missing)
