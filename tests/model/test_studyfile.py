"""The one writer of [calibrated] / [effects.*]: other lines kept, effects replaced, the result validated."""

from __future__ import annotations

import pytest

from calib.errors import UserError
from calib.model.presets import init_study
from calib.model.study import load
from calib.model.studyfile import effects_toml, write_calibrated


def test_calibrated_and_effects_written_once(tmp_path):
    p = init_study(tmp_path / "s", "tiny")
    before = p.read_text()
    write_calibrated(p, {"X0": 1.1e5, "X2": 0.4}, by="test", effects={"sintering": {"slope_per_C": 0.01}})
    write_calibrated(p, {"X0": 1.2e5, "X2": 0.5}, by="test", effects={})
    text = p.read_text()
    assert text.count("[calibrated]") == 1 and "[effects." not in text
    assert all(line in text for line in before.splitlines() if line.strip() and not line.startswith("[calib"))
    st = load(p)
    assert st.calibrated["X0"] == pytest.approx(1.2e5) and st.calibrated["X2"] == pytest.approx(0.5)
    new = tmp_path / "other" / "study.toml"
    write_calibrated(new, {"X0": 1.3e5}, by="test", effects={"sintering": {"slope_per_C": 0.02}}, source=text)
    assert "[effects.sintering]" in new.read_text() and load(new).calibrated["X0"] == pytest.approx(1.3e5)
    with pytest.raises(UserError):
        write_calibrated(p, {"X1": 7.0}, by="test")  # invalid restitution: refused, file untouched
    assert load(p).calibrated["X0"] == pytest.approx(1.2e5)


def test_effects_tables_replaced_not_duplicated():
    t = "[a]\nx = 1\n[effects.clumps]\nn = 2\n[effects]\n[b]\ny = 2\n"
    out = effects_toml(t, {"sintering": {"slope_per_C": 0.01}})
    assert "[effects.clumps]" not in out and out.count("[effects.sintering]") == 1 and "[b]\ny = 2" in out
