import numpy as np
import pytest

from calib.errors import UserError
from calib.stats.design import central_composite
from calib.stats.optimize import (
    check_target,
    closest_to_centre,
    desirability_optimum,
    desirability_target,
    level_set,
    nearest_achievable,
)
from calib.stats.rsm import QuadraticRSM

F = ["A", "B"]


def _model(noise=0.0, seed=0):
    d = central_composite(F, n_centre=5)
    X = d[F]
    y = 40 + 2 * X.A + 1 * X.B + 0.5 * X.A**2 + np.random.default_rng(seed).normal(0, noise, len(d))
    # add a tiny noise so the residual variance is not zero
    y = y + np.random.default_rng(1).normal(0, 1e-3 if noise == 0 else 0, len(d))
    return QuadraticRSM(F).fit(X, y)


def test_closest_to_centre_known_optimum():
    # ŷ ≈ 40 + 2A + B: closest point to the origin on 2A + B = 1 is (0.4, 0.2)
    # (A² term is tiny there; solve exactly)
    d = central_composite(F, n_centre=5)
    X = d[F]
    y = 40 + 2 * X.A + X.B + np.random.default_rng(0).normal(0, 1e-3, len(d))
    m = QuadraticRSM(F).fit(X, y)
    o = closest_to_centre(m, 41.0, ranges={"A": (0, 1), "B": (10, 20)})
    assert o.coded["A"] == pytest.approx(0.4, abs=5e-3) and o.coded["B"] == pytest.approx(0.2, abs=5e-3)
    assert o.predicted == pytest.approx(41.0, abs=1e-5)
    assert o.actual["B"] == pytest.approx(16.0, abs=0.05)


def test_closest_to_centre_respects_box():
    m = _model()
    o = closest_to_centre(m, 43.0)  # needs A near the edge
    assert max(abs(v) for v in o.coded.values()) <= 1 + 1e-9
    assert o.predicted == pytest.approx(43.0, abs=1e-5)


def test_desirability():
    assert desirability_target([40, 41, 42, 39, 43], 41, 40, 42).tolist() == [0, 1, 0, 0, 0]
    m = _model()
    o = desirability_optimum(m, 41.0)
    assert o.desirability == pytest.approx(1.0, abs=1e-4)


def test_level_set_and_band():
    m = _model(noise=0.3)
    ls = level_set(m, 41.0, n=500)
    assert len(ls.points) > 100
    assert np.allclose(m.predict(ls.points), 41.0, atol=1e-5)
    e = ls.extents
    assert (e["band_min"] <= e["level_min"] + 1e-9).all() and (e["band_max"] >= e["level_max"] - 1e-9).all()
    # on 2A + B + 0.5A² = 1, B spans the whole box while A stays inside a narrower band
    assert e.loc["B", "level_max"] - e.loc["B", "level_min"] > 1.5
    assert e.loc["A", "level_max"] - e.loc["A", "level_min"] < 1.5


def test_target_outside_responses():
    m = _model()
    with pytest.raises(UserError, match="outside every") as err:
        check_target(m, 60.0)
    assert "\n" not in str(err.value) and "high end of A" in str(err.value)
    with pytest.raises(UserError, match="low end of A"):
        closest_to_centre(m, 20.0)


def test_nearest_achievable_is_the_box_extreme():
    # exact quadratic 30 + 3A + 2B − A²: over [−1, 1]² its max is 34 at (1, 1), its min 24 at (−1, −1)
    d = central_composite(F, n_centre=5)
    X = d[F]
    y = 30 + 3 * X.A + 2 * X.B - X.A**2 + np.random.default_rng(2).normal(0, 1e-4, len(d))
    m = QuadraticRSM(F).fit(X, y)
    hi = nearest_achievable(m, 40.0, ranges={"A": (0, 1), "B": (10, 20)})
    assert hi.coded == pytest.approx({"A": 1.0, "B": 1.0}, abs=1e-4) and hi.predicted == pytest.approx(
        34, abs=1e-3
    )
    assert hi.actual["B"] == pytest.approx(20.0, abs=1e-3) and hi.method == "nearest_achievable"
    lo = nearest_achievable(m, 10.0)
    assert lo.coded == pytest.approx({"A": -1.0, "B": -1.0}, abs=1e-4) and lo.predicted == pytest.approx(
        24, abs=1e-3
    )


def test_nearest_achievable_on_a_reachable_target_goes_nearest_the_centre():
    # when ŷ does reach the target (only the observations did not), the tie goes to the centre
    m = _model()
    o = nearest_achievable(m, 41.0)
    assert o.predicted == pytest.approx(41.0, abs=1e-4)
    assert o.distance <= closest_to_centre(m, 41.0).distance + 0.05


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_nearest_achievable_matches_a_grid_search(seed):
    # a model fitted to noisy samples of another surface (interior maximum possible): the optimiser's
    # ŷ must equal a dense grid's best ŷ over the box
    rng = np.random.default_rng(seed)
    d = central_composite(F, n_centre=4)
    X = d[F]
    y = 35 + 2 * np.sin(1.3 * X.A + 0.4) - 1.5 * (X.B - 0.3) ** 2 + rng.normal(0, 0.5, len(d))
    m = QuadraticRSM(F).fit(X, y)
    g = np.linspace(-1, 1, 401)
    A, B = np.meshgrid(g, g)
    yg = m.predict(np.column_stack([A.ravel(), B.ravel()]))
    for target in (yg.max() + 3, yg.min() - 3):
        o = nearest_achievable(m, target)
        best = yg.max() if target > yg.max() else yg.min()
        assert o.predicted == pytest.approx(best, abs=2e-3)
        assert max(abs(v) for v in o.coded.values()) <= 1 + 1e-9


def test_plots(tmp_path):
    from calib.stats.design import ascent_path
    from calib.viz.plots_stats import ascent_plot, contour_plots, level_set_plot

    m = _model(noise=0.3)
    assert level_set_plot(level_set(m, 41.0, n=200), tmp_path / "ls.png").exists()
    assert contour_plots(m, tmp_path / "c.png", target=41.0).exists()
    p = ascent_path({"A": 1.0}, 30, 40, {"A": (0, 1)}, steps=5)
    assert ascent_plot(p, [31, 34, 38, 41, 44], 40, tmp_path / "a.png").exists()
