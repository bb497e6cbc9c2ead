"""Pure statistics shared by the diagnosis: Holm's correction and Westfall-Young's step-down minP over
shared draws, cosines between signatures, a p value's tail beyond what a bootstrap can resolve. Defined
once here; the diagnosis modules import them."""

from __future__ import annotations

import numpy as np

MAX_COS = 0.95  # a signature this close to the base parameters' span cannot be told from a refit


def holm(p_values) -> np.ndarray:
    """Holm step-down adjusted p values (same order as given; NaN stays NaN and is not counted)."""
    p = np.asarray(p_values, float)
    adj = np.full(len(p), np.nan)
    idx = np.flatnonzero(np.isfinite(p))
    m = len(idx)
    running = 0.0
    for rank, i in enumerate(idx[np.argsort(p[idx], kind="stable")]):
        running = max(running, min(1.0, (m - rank) * p[i]))
        adj[i] = running
    return adj


def westfall_young(u_obs, u_draws) -> tuple[np.ndarray, int]:
    """Westfall-Young step-down minP adjusted p values, and the draws behind the first step.

    u_obs (m,): each test's pivot at the data, smaller more extreme (its analytic p, say); u_draws (B, m):
    the same pivots under the joint null, one row per draw shared by every test, so the draws carry the
    tests' dependence and the adjustment is no stricter than it needs (Holm assumes the worst). Step i over
    the tests ordered by u_obs: (1 + #draws whose smallest pivot over the tests not yet passed is at or below
    u_obs_(i)) / (B + 1), made non-decreasing. NaN pivots stay NaN and are not counted. Returns
    (adjusted p, # behind the first step: fewer than about 10 and the first p is not resolved).
    """
    u = np.asarray(u_obs, float)
    D = np.asarray(u_draws, float)
    adj = np.full(len(u), np.nan)
    idx = np.flatnonzero(np.isfinite(u))
    if len(idx) == 0 or D.shape[0] == 0:
        return adj, 0
    order = idx[np.argsort(u[idx], kind="stable")]
    D = np.where(np.isfinite(D), D, 1.0)[:, order]
    # the smallest pivot over the tests from step i to the last, for every draw: (B, m_ok)
    tail_min = np.minimum.accumulate(D[:, ::-1], axis=1)[:, ::-1]
    B = D.shape[0]
    running, first = 0.0, 0
    for i, j in enumerate(order):
        k = int(np.sum(tail_min[:, i] <= u[j]))
        first = k if i == 0 else first
        running = max(running, (1 + k) / (B + 1))
        adj[j] = min(running, 1.0)
    return adj, first


def cosine(a, b) -> float:
    """|cos| of the angle between two vectors over their jointly finite entries; NaN for a zero vector."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    ok = np.isfinite(a) & np.isfinite(b)
    na, nb = np.linalg.norm(a[ok]), np.linalg.norm(b[ok])
    return float(abs(a[ok] @ b[ok]) / (na * nb)) if na > 0 and nb > 0 else float("nan")


def cos_to_span(s, X) -> float:
    """|cos| of the angle between s and its projection on span(X) (1: indistinguishable from X), over
    the rows where s and X are finite; 0 for an empty X, NaN for a zero s."""
    s = np.asarray(s, float)
    if X is None or np.size(X) == 0 or np.ndim(X) < 2 or X.shape[1] == 0:
        ok = np.isfinite(s)
        return 0.0 if np.linalg.norm(s[ok]) > 0 else float("nan")
    X = np.asarray(X, float)
    ok = np.isfinite(s) & np.all(np.isfinite(X), axis=1)
    s = s[ok]
    if np.linalg.norm(s) == 0:
        return float("nan")
    b, *_ = np.linalg.lstsq(X[ok], s, rcond=None)
    return float(np.linalg.norm(X[ok] @ b) / np.linalg.norm(s))


def tail_p(draws, observed: float, ref_sf, min_exceed: int = 10) -> tuple[float, str]:
    """p value of `observed` against bootstrap `draws`, not floored at 1 / (B + 1).

    With at least min_exceed draws at or above it: the bootstrap p (1 + #) / (B + 1). Beyond that reach:
    the analytic reference's tail ref_sf(observed), rescaled so that it matches the bootstrap's own tail
    at its min_exceed-th largest draw t (p = ref_sf(observed) * (min_exceed / B) / ref_sf(t)): the shape
    of the tail from the reference, its level from the draws. Returns (p, "bootstrap" or "tail").
    """
    x = np.asarray(draws, float)
    x = x[np.isfinite(x)]
    B = len(x)
    if B == 0 or not np.isfinite(observed):
        return float("nan"), "bootstrap"
    k = int(np.sum(x >= observed * (1 - 1e-9)))
    p_boot = (1 + k) / (B + 1)
    if k >= min_exceed or B < min_exceed:
        return float(p_boot), "bootstrap"
    t = float(np.sort(x)[-min_exceed])
    st, so = float(ref_sf(t)), float(ref_sf(observed))
    if not (st > 0 and np.isfinite(so)):
        return float(p_boot), "bootstrap"
    return float(min(p_boot, so * (min_exceed / B) / st)), "tail"
