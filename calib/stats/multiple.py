"""Pure statistics shared by the diagnosis: Holm's correction, cosines between signatures, a p value's
tail beyond what a bootstrap can resolve. Defined once here; the diagnosis modules import them."""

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
