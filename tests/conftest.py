"""The `liggghts` marker's rule, and the shared fixtures (defined in tests/helpers/fixtures.py).

Tests marked `@pytest.mark.liggghts` run the real engine. They are skipped only when the binary is
missing; set SNOWCAL_REQUIRE_LIGGGHTS=1 (CI does) to turn a missing binary into a failure, so the
suite can never pass in CI by silently skipping them.

Tests live in folders that mirror the packages (tests/model, tests/sim, …, tests/e2e); the helpers
they share are the package tests/helpers (`from helpers import DATA, set_key`).
"""

from __future__ import annotations

import os

import pytest
from helpers import have_liggghts
from helpers.fixtures import poly_world, recorded_only, session_tiny, tiny_study, tiny_text

# imported so that pytest registers them for every test folder
__all__ = ["poly_world", "recorded_only", "session_tiny", "tiny_study", "tiny_text"]

HAVE_LIGGGHTS = have_liggghts()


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
