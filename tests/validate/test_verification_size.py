"""The mapped fit's verification test (calib.validate.mapped_fit.band_test, seed_bound_cov) by its
measured size and power, on two generators with a known answer where the surrogate is exactly right: a
quadratic response with seed-shared pile noise (common random numbers across conditions, share 0.5),
and a linear two-observable response with calib.datasets.worlds.cliff's pile noise (angle and height
of one pile correlated 0.6, no seed share). A surrogate is fitted to 20 piles by least squares; 2
verification piles per condition at 4 conditions are tested against its prediction there."""

from __future__ import annotations

import numpy as np
from scipy import stats

from calib.datasets import worlds as WO
from calib.validate import mapped_fit as MF

ZC = np.array([-0.6, -0.2, 0.3, 0.7])  # the 4 conditions' mapped coordinates
K = 2


def _feat(z):
    return np.column_stack([np.ones_like(z), z, z * z])


def _quadratic_draw(rng, shift=None, rho=0.5, sd=2.0):
    """(p of the verification test, p of the old chi2 with variances known) on one fresh set."""
    f = lambda z: 30.0 + 8.0 * z - 3.0 * z * z  # noqa: E731
    z = rng.uniform(-1, 1, 20)
    F = _feat(z)
    y = f(z) + sd * rng.standard_normal(20)
    beta, *_ = np.linalg.lstsq(F, y, rcond=None)
    dof = len(z) - 3
    s = np.sqrt(np.sum((y - F @ beta) ** 2) / dof)
    seed = rng.standard_normal(K)
    piles = f(ZC)[:, None] + sd * (
        np.sqrt(rho) * seed[None, :] + np.sqrt(1 - rho) * rng.standard_normal((4, K))
    )
    piles = piles[:, None, :] + (0.0 if shift is None else shift[:, None, None] * sd)
    Fc = _feat(ZC)
    r = piles.mean(axis=2)[:, 0] - Fc @ beta
    grp, obs = np.arange(4), np.zeros(4, int)
    Vp = MF.seed_bound_cov(piles, grp, obs, np.array([s]), np.ones((1, 1)))
    Vq = s**2 * Fc @ np.linalg.inv(F.T @ F) @ Fc.T
    p = MF.band_test(r, Vp + Vq, np.zeros((4, 4)), dof)["p"]
    old = stats.chi2.sf(np.sum(r**2 / (s**2 / K + np.diag(Vq))), 4)
    return p, old


def _cliff_draw(rng, shift=None):
    """p of the verification test: two observables, worlds.cliff's correlated pile noise."""
    slope = np.array([6.0, 0.5])
    z = rng.uniform(-1, 1, 20)
    F = np.column_stack([np.ones_like(z), z])
    mean = lambda z: np.column_stack([30.0 + slope[0] * z, 4.0 + slope[1] * z])  # noqa: E731
    Y = WO.cliff().pile_noise(rng, mean(z))
    B, *_ = np.linalg.lstsq(F, Y, rcond=None)
    E = Y - F @ B
    dof = len(z) - 2
    s = np.sqrt(np.sum(E**2, axis=0) / dof)
    R = np.corrcoef(E.T)
    piles = np.stack([WO.cliff().pile_noise(rng, mean(ZC)) for _ in range(K)], axis=2)  # (4, 2, K)
    if shift is not None:
        piles = piles + shift[:, None, None] * np.array([2.5, 0.25])[None, :, None]
    grp, obs = np.repeat(np.arange(4), 2), np.tile(np.arange(2), 4)
    Fc = np.column_stack([np.ones(4), ZC])
    q = (Fc @ B).reshape(-1)
    r = piles.mean(axis=2).reshape(-1) - q
    Vp = MF.seed_bound_cov(piles, grp, obs, s, R)
    G = Fc @ np.linalg.inv(F.T @ F) @ Fc.T  # (4, 4) the prediction's design part, per observable pair
    Vq = G[np.ix_(grp, grp)] * (np.outer(s, s) * R)[np.ix_(obs, obs)]
    return MF.band_test(r, Vp + Vq, np.zeros((8, 8)), dof)["p"]


def test_verification_size_at_most_nominal_on_two_generators():
    """1000 sets each: a test 2x too liberal at 5 % (10 %, SE 0.9 %) fails the 6.5 % bound; the old chi2
    with the pile SD taken as known fails it on the first generator (measured 4.9 % at 1 %, 10 % at 5 %
    in 2000 sets: the seed share makes the conditions' pile means correlate)."""
    rng = np.random.default_rng(26)
    quad = np.array([_quadratic_draw(rng) for _ in range(1000)])
    cliff = np.array([_cliff_draw(rng) for _ in range(1000)])
    for p in (quad[:, 0], cliff):
        assert np.mean(p < 0.01) <= 0.015, np.mean(p < 0.01)
        assert np.mean(p < 0.05) <= 0.065, np.mean(p < 0.05)
    assert np.mean(quad[:, 1] < 0.05) > 0.065  # the generator can fail a test: the old one fails it
    assert np.mean(cliff < 0.05) > 0.01  # and the new one is not a test that never rejects


def test_verification_power_against_a_wrong_surrogate():
    """The surrogate wrong at the optimum by 3 pile SDs (at every condition, or + - + - over them):
    caught at ALPHA in most sets (+ - + -) or in a good share (every condition: the seed-share bound
    takes the conditions' common shift as possibly all seed); by 1 SD rarely (150 sets each)."""
    rng = np.random.default_rng(27)
    uni, con = np.full(4, 3.0), np.array([3.0, -3.0, 3.0, -3.0])
    p_uni = [_quadratic_draw(rng, uni)[0] for _ in range(150)]
    p_con = [_quadratic_draw(rng, con)[0] for _ in range(150)]
    p_cliff = [_cliff_draw(rng, con) for _ in range(150)]
    assert np.mean(np.array(p_uni) < MF.ALPHA) >= 0.3
    assert np.mean(np.array(p_con) < MF.ALPHA) >= 0.9
    assert np.mean(np.array(p_cliff) < MF.ALPHA) >= 0.9
    p_one = [_quadratic_draw(rng, np.array([1.0, -1.0, 1.0, -1.0]))[0] for _ in range(150)]
    assert np.mean(np.array(p_one) < MF.ALPHA) < np.mean(np.array(p_con) < MF.ALPHA)
