import itertools

import numpy as np
import pytest

from calib.errors import UserError
from calib.stats import design as D

# Plackett & Burman (1946) N = 12, as tabulated (e.g. NIST/SEMATECH handbook 5.3.3.5)
PUBLISHED_PB12 = """
++-+++---+-
-++-+++---+
+-++-+++---
-+-++-+++--
--+-++-+++-
---+-++-+++
+---+-++-++
++---+-++-+
+++---+-++-
-+++---+-++
+-+++---+-+
-----------
"""


def test_pb12_equals_published_design():
    pub = np.array([[1 if c == "+" else -1 for c in row] for row in PUBLISHED_PB12.split()])
    assert (D.pb12_matrix() == pub).all()


def test_pb12_balanced_orthogonal_and_dummies():
    d = D.plackett_burman([f"X{i}" for i in range(7)])
    m = d[[c for c in d.columns if c not in ("run_order", "std_order")]].to_numpy()
    assert m.shape == (12, 11)
    assert (m.sum(0) == 0).all()
    assert (m.T @ m == 12 * np.eye(11)).all()
    assert D.dummy_columns(d) == ["d1", "d2", "d3", "d4"]
    assert list(d["std_order"]) == list(range(1, 13))


def test_foldover_clears_main_effects_from_2fi():
    d = D.foldover(D.plackett_burman([f"X{i}" for i in range(7)]))
    assert len(d) == 24
    X = d[[f"X{i}" for i in range(7)]].to_numpy()
    for i, j in itertools.combinations(range(7), 2):
        assert np.all(X.T @ (X[:, i] * X[:, j]) == 0)
    # the unfolded PB12 does alias them partially (±1/3 → inner product ±4 of 12)
    P = D.pb12_matrix()[:, :7]
    assert np.abs(P.T @ (P[:, 0] * P[:, 1])).max() == 4


def test_dsd_properties():
    d = D.definitive_screening([f"X{i}" for i in range(7)])
    assert len(d) == 17
    X = d[[f"X{i}" for i in range(7)]].to_numpy(float)
    assert set(np.unique(X)) == {-1, 0, 1}
    G = X.T @ X
    assert np.allclose(G, np.diag(np.diag(G)))  # main effects mutually orthogonal
    assert np.allclose(X.T @ (X**2), 0)  # ... and orthogonal to quadratic effects
    for i, j in itertools.combinations(range(7), 2):
        assert np.allclose(X.T @ (X[:, i] * X[:, j]), 0)  # ... and to two-factor interactions
    assert (X[:8] == -X[8:16]).all() and (X[16] == 0).all()  # [C; −C; 0]
    C = D.conference_matrix(8)
    assert (np.diag(C) == 0).all() and (C.T @ C == 7 * np.eye(8)).all()


def test_ccd_counts_and_alpha():
    d = D.central_composite(list("ABCD"), n_centre=14)
    assert len(d) == 38
    assert d["point_type"].value_counts().to_dict() == {"factorial": 16, "centre": 14, "axial": 8}
    assert np.isclose(d["A"].abs().max(), 2.0)
    assert D.ccd_alpha(4, "rotatable") == 2.0
    assert np.isclose(D.ccd_alpha(3, "rotatable"), 8**0.25)
    assert D.ccd_alpha(4, "orthogonal", 14) == pytest.approx(2.0806, abs=1e-4)
    assert D.ccd_alpha(4, "face") == 1.0
    assert D.ccd_alpha(4, "1.5") == 1.5
    with pytest.raises(UserError):
        D.ccd_alpha(4, "wide")
    # orthogonal α makes the quadratic columns (centred) orthogonal to each other
    a = D.ccd_alpha(4, "orthogonal", 14)
    X = D.central_composite(list("ABCD"), 14, a)[list("ABCD")].to_numpy()
    Q = X**2 - (X**2).mean(0)
    assert np.allclose(Q[:, 0] @ Q[:, 1], 0, atol=1e-9)


def test_coding_round_trip_and_bounds():
    r = {"A": (0.1, 0.5), "B": (0.0, 1.0)}
    d = D.central_composite(["A", "B"], n_centre=3)
    act = D.to_actual(d, r)
    assert act["A"].min() == pytest.approx(0.3 - np.sqrt(2) * 0.2)
    assert np.allclose(D.to_coded(act, r)[["A", "B"]], d[["A", "B"]])
    with pytest.raises(UserError, match="A: 1 run"):
        D.check_bounds(act, {"A": (0.05, 1.0), "B": (-1, 2)})
    clipped, warns = D.check_bounds(act, {"A": (0.05, 1.0), "B": (0.0, 1.0)}, mode="clip")
    assert clipped["A"].min() == 0.05 and len(warns) == 2
    with pytest.raises(UserError, match="low"):
        D.to_actual(d, {"A": (0.5, 0.1)})


def test_ascent_path_direction_and_pick():
    r = {"X0": (0.0, 0.6), "X1": (0.1, 0.5), "X2": (0.2, 0.8), "X3": (0.0, 0.06)}
    eff = {"X0": 4.0, "X1": -2.0, "X2": 1.0}
    p = D.ascent_path(eff, current=35.0, target=40.75, ranges=r, steps=6)
    assert list(p["step"]) == [1, 2, 3, 4, 5, 6]
    assert p["X0"].is_monotonic_increasing and p["X0"].iloc[0] == 0.0 and p["X0"].iloc[-1] == 0.6
    assert p["X1"].is_monotonic_decreasing  # negative effect, target above → decrease
    assert np.allclose(p["X3"], 0.03)  # not in effects → centre
    assert np.isclose(p["X1"].iloc[-1], 0.3 - 0.5 * 0.2)  # half the largest effect → half the range
    down = D.ascent_path(eff, current=45.0, target=40.75, ranges=r, steps=6)
    assert down["X0"].is_monotonic_decreasing
    pick = D.pick_ccd_ranges(p, [30, 33, 37, 40, 42, 45], 40.75)
    assert pick["best_step"] == 4 and not pick["warnings"]
    assert pick["ranges"]["X0"] == pytest.approx((p["X0"][2], p["X0"][4]))
    assert pick["ranges"]["X1"][0] < pick["ranges"]["X1"][1]
    assert "X3" not in pick["ranges"]
    assert D.pick_ccd_ranges(p, [30, 31, 32, 33, 34, 35], 40.75)["warnings"]


def test_ascent_path_beyond_the_box_continues_the_line():
    r = {"X0": (0.0, 0.6), "X1": (0.1, 0.5)}
    eff = {"X0": 4.0, "X1": -2.0}
    p = D.ascent_path(eff, current=35.0, target=40.75, ranges=r, steps=6)
    q = D.ascent_path(eff, current=35.0, target=40.75, ranges=r, steps=6, beyond=3)
    assert len(q) == 9 and list(q["step"]) == list(range(1, 10))
    assert np.allclose(q.iloc[:6][["X0", "X1"]], p[["X0", "X1"]])
    for f in ("X0", "X1"):  # equal spacing on, past the box's +1
        assert np.allclose(np.diff(q[f]), np.diff(q[f])[0])
    assert q["X0"].iloc[-1] == pytest.approx(0.6 + 3 * 0.12) and q["X1"].iloc[-1] < r["X1"][0]
    with pytest.raises(UserError, match="beyond"):
        D.ascent_path(eff, 35.0, 40.75, r, beyond=-1)
