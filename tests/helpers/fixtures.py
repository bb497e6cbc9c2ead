"""Fixtures shared by every test folder (tests/conftest.py imports them): tiny studies and recorded runs."""

from __future__ import annotations

import json
import shutil

import pytest

from calib.model.presets import init_study, study_text
from calib.model.study import load
from calib.sim import runner
from calib.sim.runner import liggghts_build
from calib.sim.spec import SPEC_VERSION
from helpers import POLY


@pytest.fixture(scope="session")
def tiny_text() -> str:
    """The tiny preset's study.toml text."""
    return study_text("tiny", name="tiny")


@pytest.fixture
def tiny_study(tmp_path):
    """A freshly written tiny study folder (tmp_path/tiny) and its loaded Study."""
    folder = tmp_path / "tiny"
    init_study(folder, "tiny")
    return load(folder)


@pytest.fixture(scope="session")
def session_tiny(tmp_path_factory):
    """One tiny study shared by the LIGGGHTS tests of a session (its runs/ cache is shared too)."""
    folder = tmp_path_factory.mktemp("session") / "tiny"
    init_study(folder, "tiny")
    return load(folder)


@pytest.fixture(scope="module")
def poly_world(tmp_path_factory):
    """A copy of the recorded polydisperse world (tests/data/hidden_polydisperse), skipped when its runs
    cannot be this code's: another LIGGGHTS build, or a deck older than the run spec (#11)."""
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

    def missing(spec, folder, binary):
        raise AssertionError(
            f"a run is not recorded in {folder.parents[1]} (template, effect, statistics or build changed): "
            "re-record the world (tests/data/record_world.py)"
        )

    monkeypatch.setattr(runner, "execute", missing)
