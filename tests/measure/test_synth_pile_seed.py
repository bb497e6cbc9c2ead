"""synth's --pile-seed: 0 keeps the truth piles' replicates as before; another value gives an independent
block of piles (fresh repeats of a whole measurement set), with the photo seed left to --seed."""

from __future__ import annotations

import pytest

from calib.datasets import synth as SY
from calib.model.presets import init_study
from calib.model.study import load


class _Stop(Exception):
    pass


def _replicates(tmp_path, monkeypatch, pile_seed: int) -> list[tuple]:
    init_study(tmp_path / "st", "tiny")
    st = load(tmp_path / "st")
    seen = []

    def fake_batch(specs, runs_dir, **kw):
        seen.extend((sp.conditions.get("temperature_c"), sp.seed) for sp in specs)
        raise _Stop

    monkeypatch.setattr(SY, "run_batch", fake_batch)
    conds = [{"experiment": f"T{t}", "temperature_c": float(t)} for t in (-20, -8)]
    with pytest.raises(_Stop):
        SY.synth(st, {}, conds, tmp_path / "m.csv", replicates=3, pile_seed=pile_seed)
    return seen


def test_pile_seed_zero_is_the_first_block_and_another_is_disjoint(tmp_path, monkeypatch):
    a = _replicates(tmp_path / "a", monkeypatch, 0)
    b = _replicates(tmp_path / "b", monkeypatch, 7)
    assert len(a) == len(b) == 6
    assert len({s for _, s in a}) == 6  # every truth pile its own seed
    assert not {s for _, s in a} & {s for _, s in b}  # an independent set of piles
    # pile_seed 0 is the block synth always used: replicate SEED_OFFSET + condition * replicates + r
    st = load(tmp_path / "a" / "st")
    sp = SY.spec_for(st, {"temperature_c": -8.0}, st.values(), {}, replicate=SY.SEED_OFFSET + 3)
    assert a[3][1] == sp.seed
