"""Trust-region calibration on a quadratic surrogate: the box follows the optimum until it is interior.

A surrogate fitted in a box can only place its optimum inside that box; an optimum on a bound says the
answer lies beyond it. Each round fits the surrogate on every evaluated surrogate point inside the current
box (earlier points are reused), minimises chi2, and then
- optimum on a bound that is not a physical limit: the box is re-centred on it and widened in that
  direction (new surrogate points), and the round repeats;
- optimum interior (or on a physical limit): the surrogate's lack of fit is tested against the pure
  error of the replicate piles, and verification piles at the optimum must agree with the surrogate
  within their band (mean of K piles: sigma^2/K + the surrogate's prediction variance). A failure
  shrinks the box around the optimum (the quadratic is then a better local model) and repeats.
- interior and verified, but the box much wider than the uncertainty (or chi2 significant): once, one
  more round in a box of +-`refine` SD around the optimum, at least half as wide (a quadratic over a
  wide box is biased on a cliff; one much narrower than the noise resolves has noise for slopes).
- verified: the profile interval (surrogate.profile_interval: the surrogate's error taken where each
  value is tried) is computed; an end that runs past the range it searches (half a box width beyond the
  box), short of a physical limit, widens the box by its width on that side and the round repeats, at
  most `max_extend` times (a box whose points do not bound the interval reports the surrogate's
  ignorance beyond them, not the data's). The DEM callers (calib.validate.extend) pass 0 for now.
Converged = optimum interior (or on a physical limit, stated), no lack of fit, verification in band.
The reported interval is that profile interval; Gauss-Newton's (estimate +- t SD) is kept beside it.
The evaluator is any function of surrogate points, so the loop runs on DEM piles or on analytic worlds.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy import stats

from calib.stats import surrogate as SU


@dataclass
class Problem:
    """What the loop needs: parameter boxes, the measured condition means, and an evaluator.

    evaluate(points (n, d), replicates (n, R)) -> predictions (n, outputs, R), NaN = failed pile; row i
    of `replicates` holds point i's replicate indices (its seeds: every point has its own).
    piles() -> new piles run so far (the cost; cached piles are free).
    Outputs are (condition, observable) pairs: ybar holds the condition means of the measured rows.
    """

    names: list
    box_lo: np.ndarray
    box_hi: np.ndarray
    limit_lo: np.ndarray
    limit_hi: np.ndarray
    ybar: np.ndarray
    S: np.ndarray  # covariance of ybar (outputs, outputs), or its diagonal
    obs: np.ndarray  # observable index of each output
    group: np.ndarray  # condition index of each output
    evaluate: Callable[[np.ndarray, Sequence[int]], np.ndarray]
    piles: Callable[[], int]
    observables: list = field(default_factory=list)


VERIFY_REPLICATE = 500  # verification piles use replicate indices from here (seeds no design run has)
VERIFY_MAX = 10  # verification piles per round: round r uses VERIFY_REPLICATE + VERIFY_MAX r + k
DESIGN_REPLICATE = 1000  # surrogate point k uses replicates DESIGN_REPLICATE + R k ... (seeds of its own)
MAX_EXTEND = 2  # rounds that widen a box whose profile interval runs past it
MAX_ROUNDS = (DESIGN_REPLICATE - VERIFY_REPLICATE) // VERIFY_MAX  # rounds whose verification seeds fit below


def design_replicates(first: int, n: int, R: int) -> np.ndarray:
    """(n, R) replicate indices of surrogate points first .. first + n - 1: no two points share a seed.

    Shared seeds (common random numbers) make the piles of every point err together: the surrogate
    then carries one seed offset that no pure-error or prediction variance counts (measured on the live
    sintering world: verification p = 2e-18 in round 1, six rounds instead of two)."""
    return DESIGN_REPLICATE + R * (first + np.arange(n))[:, None] + np.arange(R)[None, :]


def _clip_box(lo, hi, llo, lhi):
    """Shift a box inside the physical limits, keeping its width where the limits allow."""
    w = np.minimum(hi - lo, lhi - llo)
    lo = np.maximum(lo, llo)
    hi = np.minimum(lo + w, lhi)
    return hi - w, hi


def solve(
    pb: Problem,
    n_points: int | None = None,
    replicates: int = 2,
    verify: int = 2,
    max_rounds: int = 8,
    widen: float = 2.0,
    alpha: float = 0.01,
    level: float = 0.90,
    refine: float = 6.0,
    max_extend: int = MAX_EXTEND,
) -> dict:
    """Run the trust-region loop; returns the fit, a `converged` verdict with its reasons, every round."""
    if not 0 <= verify <= VERIFY_MAX or not 1 <= max_rounds <= MAX_ROUNDS:
        # more would reuse the next round's verification seeds or a design point's
        raise ValueError(f"verify must be 0..{VERIFY_MAX} and max_rounds 1..{MAX_ROUNDS}")
    d = len(pb.names)
    p = SU.n_terms(d)
    n_points = n_points or 2 * p
    lo, hi = np.array(pb.box_lo, float), np.array(pb.box_hi, float)
    llo, lhi = np.asarray(pb.limit_lo, float), np.asarray(pb.limit_hi, float)
    lo, hi = _clip_box(lo, hi, llo, lhi)
    pts: list[np.ndarray] = []  # every evaluated surrogate point
    reps: list[np.ndarray] = []  # its piles (outputs, replicates)
    n_design = 0  # design points so far: the next one's seeds follow theirs
    rounds = []
    fit = sur = ver = prof = None
    at_limit = [False] * d
    for rnd in range(max_rounds):
        piles0, prof = pb.piles(), None
        inside, n_design = _evaluate_round(pb, pts, reps, n_design, lo, hi, n_points, replicates, rnd)
        sur, fit = _fit_round(pb, pts, reps, inside, lo, hi, level)
        theta = fit["theta"]
        w = hi - lo
        edge_hi, at_limit, movable = _edges(fit, lo, hi, llo, lhi)
        rec = _record(rnd, lo, hi, inside, fit, sur, at_limit)
        if movable.any():
            half = np.where(movable, widen, 1.0) * w / 2
            lo, hi = _clip_box(theta - half, theta + half, llo, lhi)
            way = np.where(edge_hi, "up", "down")
            why = ", ".join(f"{pb.names[i]} {way[i]}" for i in np.flatnonzero(movable))
            _close(rec, "moved " + why, pb.piles() - piles0, rounds)
            continue
        if _unresolved(fit, d, rounds) and rnd + 1 < max_rounds:
            # enough measured means, but the optimum sits where the surrogate's slopes vanish (a turn of
            # a quadratic fitted to pile noise, the measured means beyond what it reaches): over a wider
            # box the response is seen; once only, so a truly flat parameter costs one round
            lo, hi = _clip_box(theta - widen * w / 2, theta + widen * w / 2, llo, lhi)
            lost = [n for n, ok in zip(pb.names, fit["identified"]) if not ok]
            _close(rec, f"widened: {', '.join(lost)} not resolved in this box", pb.piles() - piles0, rounds)
            continue
        lof_ok = bool(np.all(np.nan_to_num(sur.lof_p, nan=1.0) >= alpha / max(len(sur.lof_p), 1)))
        ver = _verify(pb, sur, theta, verify, rnd, alpha) if verify > 0 else None
        rec["verification_p"] = ver["p"] if ver else None
        if ver is not None and np.isfinite(ver["p"]):
            pts.append(theta.copy())
            reps.append(ver["piles"])
        ok = lof_ok and (ver is None or ver["p"] >= alpha)
        half = _refine_half(fit, w, refine, alpha, rounds) if ok and rnd + 1 < max_rounds else None
        if half is not None:
            lo, hi = _clip_box(theta - half, theta + half, llo, lhi)
            _close(rec, "refined around the optimum", pb.piles() - piles0, rounds)
            continue
        prof = _profile(pb, sur, fit, llo, lhi) if ok else None
        grow = _open_sides(prof, llo, lhi) if prof is not None else None
        n_grown = sum(r["action"].startswith("extended") for r in rounds)
        if grow is not None and grow.any() and n_grown < max_extend and rnd + 1 < max_rounds:
            # the interval runs past what this box's points say: fit over where it runs
            lo, hi = _clip_box(np.where(grow[:, 0], lo - w, lo), np.where(grow[:, 1], hi + w, hi), llo, lhi)
            why = ", ".join(pb.names[i] for i in np.flatnonzero(grow.any(axis=1)))
            _close(rec, "extended: interval open for " + why, pb.piles() - piles0, rounds)
            continue
        if ok:
            _close(rec, "converged", pb.piles() - piles0, rounds)
            break
        lo, hi = _clip_box(theta - w / 2.5, theta + w / 2.5, llo, lhi)
        why = "lack of fit" if not lof_ok else "verification outside its band"
        _close(rec, "shrunk: " + why, pb.piles() - piles0, rounds)
    widened = any(r["action"].startswith("widened") for r in rounds)
    interior, reasons = _reasons(pb, fit, sur, ver, at_limit, verify, alpha, widened)
    last = rounds[-1]["action"]
    converged = interior and not reasons and last == "converged"
    if not converged and not reasons:
        reasons.append(f"stopped after {max_rounds} rounds")
    return {
        "names": list(pb.names),
        **_fit_fields(fit, llo, lhi, level, prof if prof is not None else _profile(pb, sur, fit, llo, lhi)),
        "at_limit": at_limit,
        "converged": bool(converged),
        "reasons": reasons,
        "rounds": rounds,
        "verification": _public(ver),
        "surrogate": sur,
        "fit": fit,
        "box_low": np.array(rounds[-1]["box_low"]),
        "box_high": np.array(rounds[-1]["box_high"]),
        "piles": int(sum(r["piles"] for r in rounds)),
        "design_points": len(pts),
    }


def _evaluate_round(pb: Problem, pts, reps, n_design, lo, hi, n_points, replicates, rnd):
    """The box's surrogate points: those evaluated inside it are reused, new space-filling points (at least
    p + 2) fill it to n_points; their piles are appended to pts/reps. Returns (indices inside, n_design)."""
    tol = 1e-9 * (hi - lo)
    inside = [i for i, t in enumerate(pts) if np.all(t >= lo - tol) and np.all(t <= hi + tol)]
    n_new = max(SU.n_terms(len(pb.names)) + 2, n_points - len(inside))
    new = SU.space_filling(lo, hi, n_new, seed=rnd)
    Y = pb.evaluate(new, design_replicates(n_design, len(new), replicates))
    n_design += len(new)
    for t, y in zip(new, Y):
        pts.append(np.asarray(t, float))
        reps.append(y)
        inside.append(len(pts) - 1)
    return inside, n_design


def _fit_round(pb: Problem, pts, reps, inside, lo, hi, level):
    """The replicated surrogate over the points inside the box and its GLS optimum: (surrogate, fit)."""
    R = max(reps[i].shape[1] for i in inside)
    Yrep = np.full((len(inside), len(pb.ybar), R), np.nan)
    for k, i in enumerate(inside):
        Yrep[k, :, : reps[i].shape[1]] = reps[i]
    sur = SU.fit_replicated(np.array([pts[i] for i in inside]), Yrep, lo, hi, pb.obs, pb.group)
    return sur, SU.invert_gls(sur, pb.ybar, pb.S, lo, hi, level=level)


def _record(rnd: int, lo, hi, inside: list, fit: dict, sur, at_limit: list) -> dict:
    """The round's record (its action and piles are added when the round is decided)."""
    return {
        "round": rnd + 1,
        "box_low": lo.tolist(),
        "box_high": hi.tolist(),
        "points": len(inside),
        "theta": fit["theta"].tolist(),
        "sd": fit["sd"].tolist(),
        "at_bound": fit["at_bound"],
        "at_limit": at_limit,
        "lack_of_fit_p": np.nan_to_num(sur.lof_p, nan=1.0).tolist(),
    }


def _close(rec: dict, action: str, piles: int, rounds: list) -> None:
    """Decide a round: its action and new piles, appended to the rounds."""
    rec["action"], rec["piles"] = action, piles
    rounds.append(rec)


def _profile(pb: Problem, sur, fit: dict, llo, lhi):
    """The profile interval (surrogate.profile_interval) of an identified fit, else None."""
    if not all(fit["identified"]) or not np.all(np.isfinite(fit["sd"])):
        return None
    return SU.profile_interval(sur, pb.ybar, pb.S, fit, llo, lhi)


def _open_sides(prof: dict, llo, lhi) -> np.ndarray:
    """(d, 2) ends of the profile interval left at its searched range short of a physical limit."""
    iv = np.asarray(prof["interval"])
    span = np.maximum(iv[:, 1] - iv[:, 0], 1e-300)
    free = np.column_stack([iv[:, 0] > llo + 1e-9 * span, iv[:, 1] < lhi - 1e-9 * span])
    return np.asarray(prof["open"]) & free


def _unresolved(fit: dict, d: int, rounds: list) -> bool:
    """A parameter not identified although the measured means outnumber the free parameters, and the box
    not yet widened for it: the Gauss-Newton SD beyond IDENT_WIDTHS box widths comes from the surrogate,
    not from the data's count (a level set, M < d, is left as it is)."""
    widened = any(r["action"].startswith("widened") for r in rounds)
    return not widened and fit["n"] >= d and not all(fit["identified"])


def _refine_half(fit: dict, w, refine: float, alpha: float, rounds: list):
    """Half-widths of a refined box around a verified optimum, or None (no refinement).

    The box is much wider than the uncertainty (or chi2 is significant): a quadratic over it can be biased
    on a cliff-shaped response, so one more round fits it over +-refine SD around the optimum. Once only,
    and never below half the width: in a box much narrower than the pile noise can resolve, the
    surrogate's slopes are noise, and the Gauss-Newton SD shrinks with them."""
    half = np.clip(refine * fit["sd"], w / 4, w / 2)
    misfit = fit["dof"] > 0 and stats.chi2.sf(fit["chi2"], fit["dof"]) < alpha
    refined = any(r["action"].startswith("refined") for r in rounds)
    wide = np.any(half < 0.75 * w / 2)
    if np.all(np.isfinite(fit["sd"])) and (wide or misfit) and not refined:
        return half
    return None


def _fit_fields(fit: dict, llo, lhi, level: float, prof: dict | None) -> dict:
    """The final fit's fields of solve's result; the interval is the profile's where there is one."""
    # cut to the physical limits: a truth inside them is never cut out, so coverage cannot fall
    gauss_newton = np.clip(fit["interval"], llo[:, None], lhi[:, None])
    out = {
        "theta": fit["theta"],
        "sd": fit["sd"],
        "cov": fit["cov"],
        "interval": gauss_newton,
        "interval_gauss_newton": gauss_newton.copy(),
        "interval_method": "level set" if not all(fit["identified"]) else "gauss-newton",
        "interval_open": [[False, False] for _ in fit["theta"]],
        "level": level,
        "chi2": fit["chi2"],
        "dof": fit["dof"],
        "overdispersion": fit["overdispersion"],
        "overdispersion_estimate": fit["overdispersion_estimate"],
        "at_bound": fit["at_bound"],
        "identified": fit["identified"],
        "level_set": fit["level_set"],
    }
    if prof is not None:
        out["interval"] = np.clip(prof["interval"], llo[:, None], lhi[:, None])
        out["interval_open"] = _open_sides(prof, llo, lhi).tolist()
        out["interval_method"] = "profile"
    return out


def _edges(fit, lo, hi, llo, lhi):
    """(optimum on the high edge, on a physical limit (list), on an edge the box can move past)."""
    w = hi - lo
    edge_lo = np.array(fit["at_low"])
    edge_hi = np.array(fit["at_high"])
    lim_lo = edge_lo & (lo <= llo + 1e-9 * np.maximum(w, 1))
    lim_hi = edge_hi & (hi >= lhi - 1e-9 * np.maximum(w, 1))
    return edge_hi, (lim_lo | lim_hi).tolist(), (edge_lo & ~lim_lo) | (edge_hi & ~lim_hi)


def _reasons(pb: Problem, fit, sur, ver, at_limit, verify, alpha, widened: bool) -> tuple[bool, list[str]]:
    """(optimum interior, why the last round is not a calibration): bound, lack of fit, verification.
    widened: whether a round widened the box for an unresolved parameter (the reason says so)."""
    reasons: list[str] = []
    interior = not any(b and not lim for b, lim in zip(fit["at_bound"], at_limit))
    if not interior:
        reasons.append(
            "optimum on a bound of the search box after the last round: "
            + ", ".join(n for n, b, lim in zip(pb.names, fit["at_bound"], at_limit) if b and not lim)
        )
    if sur is not None and np.any(np.nan_to_num(sur.lof_p, nan=1.0) < alpha / max(len(sur.lof_p), 1)):
        bad = [
            pb.observables[j] if j < len(pb.observables) else str(j)
            for j in np.flatnonzero(np.nan_to_num(sur.lof_p, nan=1.0) < alpha / len(sur.lof_p))
        ]
        reasons.append("surrogate residuals exceed the pile noise (lack of fit) for " + ", ".join(bad))
    if interior and ver is not None and not ver["p"] >= alpha:
        reasons.append(f"verification piles at the optimum outside their band (p = {ver['p']:.2g})")
    if verify <= 0:
        reasons.append("no verification piles (--verify 0)")
    if not all(fit["identified"]):
        lost = [n for n, ok in zip(pb.names, fit["identified"]) if not ok]
        why = (
            f"{fit['n']} measured mean(s) for {len(pb.names)} free parameters, so the fit is a level set"
            if fit["n"] < len(pb.names)
            else "the surrogate's slopes vanish at the optimum (the measured means lie beyond what the model "
            "reaches there)"
            + (
                ", even over a widened box"
                if widened
                else "; no round was left to widen the box (--max-rounds)"
            )
        )
        reasons.append(f"not identified: {why}; {', '.join(lost)} range over it (its interval is that range)")
    return interior, reasons


def _verify(pb: Problem, sur, theta, K: int, rnd: int, alpha: float) -> dict:
    """K piles at theta on seeds of their own; chi2 of (mean - surrogate) over the outputs."""
    first = VERIFY_REPLICATE + VERIFY_MAX * rnd
    piles = pb.evaluate(theta[None, :], np.arange(first, first + K)[None, :])[0]
    mean, n = SU.replicate_mean(piles, axis=1)
    q = sur.predict(theta)
    var = sur.sigma2 / np.maximum(n, 1) + sur.pred_var(theta)
    ok = np.isfinite(mean) & np.isfinite(q) & (var > 0)
    z = (mean[ok] - q[ok]) / np.sqrt(var[ok])
    c2 = float(np.sum(z * z))
    pval = float(stats.chi2.sf(c2, ok.sum())) if ok.any() else np.nan
    return {
        "piles": piles,
        "mean": mean,
        "surrogate": q,
        "z": z,
        "chi2": c2,
        "df": int(ok.sum()),
        "p": pval,
        "K": K,
        "failed": int(np.sum(~np.isfinite(piles))),
    }


def _public(ver):
    if ver is None:
        return None
    return {
        "chi2": ver["chi2"],
        "df": ver["df"],
        "p": ver["p"],
        "piles": ver["K"],
        "failed": ver["failed"],
        "max_abs_z": float(np.max(np.abs(ver["z"]))) if len(ver["z"]) else np.nan,
    }
