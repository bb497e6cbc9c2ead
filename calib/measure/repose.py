"""Repose angle of a pile from a side image: polynomial outline fit and its linear intervals (paper §3.1).

Coordinates for the fit and for ε: x and y are scaled so that the pile's base width is 1000 units
(as pixels of an image whose pile base spans 1000 px). In these units the paper's ε = 0.001 bounds
|y''|, i.e. a stretch counts as straight while its radius of curvature exceeds about the base width.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from calib.errors import UserError
from calib.fmt import fmt as number

REF_WIDTH = 1000.0  # base width in the normalised units in which ε holds
DEFAULT_EPS = 0.001
DEFAULT_MAX_ORDER = 6
_MIN_POINTS = 20
SLOPE_BAND = (0.08, 0.92)  # kept part of the outline, as fractions of the pile height
APEX_TAU = 0.02  # height scale of the apex weights, as a fraction of the pile height
# A pile whose outline meets a side border below this fraction of its height has only its foot's run-out
# outside the frame: the flank is measured (the base width is then a lower bound); above it, refused.
TOE_CUT_FRAC = 0.2
# A flank whose paper angle and straight-line fit differ by more than this is a measurement to doubt.
DOUBT_DEG = 3.0


@dataclass
class FlankFit:
    """Polynomial fit of one flank: outline points (level image px), fit, and the intervals used."""

    x: np.ndarray
    y: np.ndarray
    fit: np.ndarray
    used: np.ndarray
    order: int
    r2: float
    angle_deg: float
    line_deg: float
    intervals: list = field(default_factory=list)


@dataclass
class PileAngles:
    """Repose angles of one pile image; `to_dict()` gives the JSON-serialisable fields."""

    file: str | None
    ok: bool
    left_deg: float = math.nan
    right_deg: float = math.nan
    mean_deg: float = math.nan
    r2: float = math.nan
    traditional_deg: float = math.nan
    line_left_deg: float = math.nan
    line_right_deg: float = math.nan
    height_px: float = math.nan
    height_mm: float | None = None
    base_width_px: float = math.nan
    base_width_mm: float | None = None
    mm_per_px: float | None = None
    poly_order: list = field(default_factory=lambda: [None, None])
    r2_left: float = math.nan
    r2_right: float = math.nan
    eps: float = DEFAULT_EPS
    tilt_deg: float = 0.0
    platform_row: float = math.nan
    shape: str = "cone"  # cone | frustum | irregular (measure_outline's classification)
    px_per_mm: float | None = None
    scene: dict = field(default_factory=dict)  # what calib.measure.scene found (photos only)
    base_width_lower_bound: bool = False  # the foot runs out of the frame: the true base is wider
    height_lower_bound: bool = False  # the pile reaches the bottom border: the true height is larger
    doubtful: str = ""  # why this measurement is to doubt ("" = not doubtful); see `doubt_reasons`
    warnings: list = field(default_factory=list)
    left_fit: FlankFit | None = field(default=None, repr=False)
    right_fit: FlankFit | None = field(default=None, repr=False)
    level_matrix: np.ndarray | None = field(default=None, repr=False)
    outline: np.ndarray | None = field(default=None, repr=False)  # (x, y) rows of the level image

    def to_dict(self) -> dict:
        """Serialisable fields only; NaN becomes None so the result is valid JSON."""
        skip = {"left_fit", "right_fit", "level_matrix", "outline"}
        out = {}
        for k, v in self.__dict__.items():
            if k in skip:
                continue
            if isinstance(v, float) and math.isnan(v):
                v = None
            elif isinstance(v, (np.floating, np.integer)):
                v = v.item()
            out[k] = v
        return out


# ---------------------------------------------------------------- image -> level binary mask


def _load_gray(img_or_path) -> tuple[np.ndarray, str | None]:
    """Grayscale uint8 image from a path or an array; unreadable input raises UserError."""
    if isinstance(img_or_path, (str, Path)):
        path = Path(img_or_path)
        if not path.is_file():
            raise UserError(f"{path}: no such image file; check the path")
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None or img.size == 0:
            raise UserError(f"{path}: cannot decode image (empty or not PNG/JPEG/TIFF/BMP); re-export it")
        name = str(path)
    else:
        img, name = np.asarray(img_or_path), None
        if img.ndim not in (2, 3) or img.size == 0:
            raise UserError(f"image array of shape {img.shape} is not a 2-D grayscale or colour image")
    if img.ndim == 3:
        img = cv2.cvtColor(img[..., :3].astype(img.dtype), cv2.COLOR_BGR2GRAY)
    if img.dtype != np.uint8:
        img = img.astype(np.float64)
        lo, hi = float(img.min()), float(img.max())
        img = (
            np.zeros(img.shape, np.uint8) if hi <= lo else ((img - lo) * (255.0 / (hi - lo))).astype(np.uint8)
        )
    return img, name


def _binarise(gray: np.ndarray) -> tuple[np.ndarray, float, bool]:
    """Otsu threshold; polarity from the top and side borders being background. Returns (mask, t, bright)."""
    t, _ = cv2.threshold(gray, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    h = gray.shape[0]
    border = np.concatenate([gray[0], gray[: h // 2, 0], gray[: h // 2, -1]])
    bright = np.mean(border > t) < 0.5
    mask = gray > t if bright else gray <= t
    return mask, float(t), bool(bright)


def _largest_blob(mask: np.ndarray) -> np.ndarray:
    """Largest 8-connected component of a bool mask (empty mask if none)."""
    m = mask.astype(np.uint8)
    m = cv2.morphologyEx(m, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    if n <= 1:
        return np.zeros(mask.shape, bool)
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return lab == k


def _column_extremes(mask: np.ndarray):
    """Per column: has-foreground flag, first (top) and last (bottom) foreground row."""
    any_ = mask.any(axis=0)
    top = np.argmax(mask, axis=0)
    bottom = mask.shape[0] - 1 - np.argmax(mask[::-1], axis=0)
    return any_, top, bottom


def _tilt_deg(blob: np.ndarray) -> tuple[float, bool]:
    """Camera tilt from a robust line through the blob's bottom edge; (deg, bottom_visible)."""
    any_, _, bottom = _column_extremes(blob)
    cols = np.flatnonzero(any_)
    if cols.size < 10:
        return 0.0, False
    lo, hi = cols[0], cols[-1]
    keep = (cols > lo + 0.1 * (hi - lo)) & (cols < hi - 0.1 * (hi - lo))
    x, y = cols[keep].astype(float), bottom[cols[keep]].astype(float)
    if np.mean(y >= blob.shape[0] - 1) > 0.5:
        return 0.0, False
    sel = np.ones(x.size, bool)
    for _ in range(3):  # trimmed least squares: the flat bottom, not the toes
        a, b = np.polyfit(x[sel], y[sel], 1)
        r = np.abs(y - (a * x + b))
        sel = r <= max(2.0, 2.5 * np.median(r))
    return math.degrees(math.atan(a)), True


def _platform_row(blob: np.ndarray) -> tuple[int, bool]:
    """Row of the platform surface in a level blob: top of a flat-sided bar, else the row under the pile."""
    rows = np.flatnonzero(blob.any(axis=1))
    r_bot = rows[-1]
    left = np.argmax(blob, axis=1)
    right = blob.shape[1] - 1 - np.argmax(blob[:, ::-1], axis=1)
    ref_l, ref_r = np.median(left[r_bot - 2 : r_bot + 1]), np.median(right[r_bot - 2 : r_bot + 1])
    r = r_bot
    while r > rows[0] and abs(left[r - 1] - ref_l) <= 2 and abs(right[r - 1] - ref_r) <= 2:
        r -= 1
    if r_bot - r + 1 >= 4:
        return int(r), True
    return int(r_bot + 1), False


# ---------------------------------------------------------------- outline -> polynomial fit


def _cheb_design(t: np.ndarray, order: int) -> np.ndarray:
    return np.polynomial.chebyshev.chebvander(t, order)


def _cv_errors(t, y, max_order, block=8, folds=5, pos=None):
    """Blocked k-fold cross-validated MSE (mean, SE over folds) of each order 1..max_order, or None.

    t: fit coordinate; pos: position of each point (default t), sorted. A block is `block` point spacings
    of pos, not `block` points by index: an outline moved by half a pixel, or one column longer, keeps
    its folds, so the chosen order does not flip with the sampling.
    """
    n = t.size
    folds = min(folds, -(-n // block))  # every fold gets at least one block
    if folds < 2 or max_order < 2:
        return None
    pos = t if pos is None else np.asarray(pos, float)
    spacing = float(np.median(np.diff(pos)))
    fold = np.floor(pos / (block * spacing)).astype(int) % folds if spacing > 0 else None
    if fold is None or np.bincount(fold, minlength=folds).min() == 0:  # an outline with gaps
        fold = (np.arange(n) // block) % folds
    V = _cheb_design(t, max_order)
    # normal equations of each fold's training set, all folds at once; order k is their leading block
    onehot = fold[None, :] == np.arange(folds)[:, None]  # (folds, n): test points of each fold
    Vw = V[None, :, :] * ~onehot[:, :, None]
    Vt = Vw.transpose(0, 2, 1)
    G, g = Vt @ V, Vt @ y  # batched BLAS products: several times faster than einsum here
    n_test = onehot.sum(axis=1)
    cv = np.empty((max_order, folds))
    for i, k in enumerate(range(1, max_order + 1)):
        try:
            c = np.linalg.solve(G[:, : k + 1, : k + 1], g[:, : k + 1, None])[:, :, 0]  # (folds, k + 1)
        except np.linalg.LinAlgError:  # a degenerate fold: its least-squares solution
            c = np.stack([np.linalg.lstsq(V[~te, : k + 1], y[~te], rcond=None)[0] for te in onehot])
        pred = np.einsum("nj,nj->n", V[:, : k + 1], c[fold])  # each point by the fit that left it out
        cv[i] = np.bincount(fold, weights=(pred - y) ** 2, minlength=folds) / n_test
    return cv.mean(axis=1), cv.std(axis=1, ddof=1) / math.sqrt(folds)


def _order_from_cv(cv) -> int:
    """The one-standard-error rule: the lowest order whose CV error is within one SE of the best."""
    if cv is None:
        return 1
    mean, se = cv
    best = int(np.argmin(mean))
    return int(np.flatnonzero(mean <= mean[best] + se[best])[0]) + 1


def _weights_from_cv(cv, n_points: int, max_order: int, block: int = 8) -> np.ndarray:
    if cv is None:
        w = np.zeros(max(max_order, 1))
        w[0] = 1.0
        return w
    mean = np.maximum(cv[0], 1e-12)
    w = (mean / mean.min()) ** (-0.5 * n_points / block)
    return w / w.sum()


def order_weights(t, y, max_order, block=8, folds=5) -> np.ndarray:
    """Weights of orders 1..max_order: (CV MSE / best CV MSE)^(-n_eff/2), n_eff = points / block.

    A pseudo-likelihood with the CV error as the residual variance and one independent point per
    block of neighbouring outline points (roughness correlates them); continuous in the data.
    """
    return _weights_from_cv(_cv_errors(t, y, max_order, block, folds), t.size, max_order, block)


def _runs(flag: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges [i, j] of consecutive True values."""
    d = np.diff(np.concatenate([[0], flag.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1))


def _poly(t, v, order, dt):
    c, *_ = np.linalg.lstsq(_cheb_design(t, order), v, rcond=None)
    C = np.polynomial.chebyshev
    return (C.chebval(t, c), C.chebval(t, C.chebder(c, 1)) * dt, C.chebval(t, C.chebder(c, 2)) * dt**2)


def _interval_slope(u, v, d1, kept, slope_rule="points"):
    """Mean slope over the linear intervals: a least-squares line through each interval's outline points,
    the intervals weighted by their number of points (as the mean of y' over them); slope_rule "paper" is
    the paper's mean of the fit's y' over the intervals instead.

    Within an interval the fit is straight (|y''| < eps), so y' there is the slope of a line; its mean
    over the interval is the fit's chord between the interval's ends, where a polynomial fit is least
    certain (at the end of the fitted range its variance is order + 1 times its mean over the points):
    on a rough outline a curved fit tilts that chord. The least-squares line through the interval's own
    points estimates the same slope with the least variance, whatever order found the interval.
    """
    if slope_rule == "paper":
        return float(np.mean(np.concatenate([d1[i : j + 1] for i, j in kept])))
    num = den = 0.0
    for i, j in kept:
        n = j - i + 1
        if n >= 3 and u[j] > u[i]:
            uu = u[i : j + 1] - u[i : j + 1].mean()
            slope = float(np.dot(uu, v[i : j + 1]) / np.dot(uu, uu))
        else:
            slope = float(np.mean(d1[i : j + 1]))
        num += n * slope
        den += n
    return num / den


def _linear_intervals(u, v, d1, d2, eps, min_frac, side, line, slope_rule="points"):
    """The paper's rule: runs with |y''| < eps wider than min_frac of the base; their mean slope
    (`_interval_slope`, a line through each run's points v over u).

    Returns (slope, used mask, kept runs, warnings). eps is relaxed x2 ... x32 until a run qualifies.
    """
    warnings = []
    kept, used_eps, runs, ext = [], eps, [], []
    for k in range(6):
        used_eps = eps * 2**k
        runs = _runs(np.abs(d2) < used_eps)
        ext = [u[j] - u[i] for i, j in runs]
        kept = [r for r, e in zip(runs, ext) if e > min_frac * REF_WIDTH]
        if kept or eps == 0:
            break
    if kept and used_eps > eps:
        warnings.append(
            f"{side} flank: no linear interval spans {min_frac:.0%} of the base width at "
            f"eps={eps:g}; used eps={used_eps:g}"
        )
    elif not kept and runs:
        kept = [runs[int(np.argmax(ext))]]
        warnings.append(
            f"{side} flank: no linear interval spans {min_frac:.0%} of the base width even at "
            f"eps={used_eps:g} (longest {max(ext) / REF_WIDTH:.0%}); used the longest interval"
        )
    used = np.zeros(u.size, bool)
    for i, j in kept:
        used[i : j + 1] = True
    if used.any():
        return _interval_slope(u, v, d1, kept, slope_rule), used, kept, warnings
    warnings.append(f"{side} flank: no stretch with |y''| < eps={eps:g}; used the straight-line fit")
    return float(line), used, kept, warnings


ORDER_RULES = ("cv", "average")
# how the slope of the linear intervals is taken: "points", a line through the interval's outline points
# (default: least variance); "paper", the mean of the fit's y' over them (the paper's wording, sec. 3.1)
SLOPE_RULES = ("points", "paper")


def _fit_flank(
    x,
    y,
    line_x,
    line_y,
    *,
    base_w,
    eps,
    min_frac,
    max_order,
    side,
    warnings,
    order_rule="cv",
    slope_rule="points",
):
    """Fit one flank (x, y: distance from apex and height, px) and average y' over its linear intervals.

    line_x, line_y: the whole half-outline, for the straight-line comparison fit. order_rule "cv" is the
    paper's single polynomial (order by cross-validation); "average" weights the angle of every order by
    `order_weights`, so one pixel more or less on a rough outline cannot flip the order and the angle.
    """
    s = REF_WIDTH / base_w
    u, v = x * s, y * s
    lo, hi = u.min(), u.max()
    t = (2 * u - lo - hi) / (hi - lo)
    dt = 2 / (hi - lo)
    top = min(max_order, max(1, u.size // 10))
    cv = _cv_errors(t, v, top, pos=u)
    order = _order_from_cv(cv)
    fit, d1, d2 = _poly(t, v, order, dt)
    r2 = 1 - np.sum((v - fit) ** 2) / np.sum((v - v.mean()) ** 2)
    line = np.polyfit(line_x * s, line_y * s, 1)[0]
    slope, used, kept, notes = _linear_intervals(u, v, d1, d2, eps, min_frac, side, line, slope_rule)
    warnings.extend(notes)
    angle = math.degrees(math.atan(abs(slope)))
    if order_rule == "average":
        w = _weights_from_cv(cv, t.size, top)
        angles = []
        for k in range(1, top + 1):
            if k == order:
                angles.append(angle)
                continue
            _, e1, e2 = _poly(t, v, k, dt)
            angles.append(
                math.degrees(
                    math.atan(abs(_linear_intervals(u, v, e1, e2, eps, min_frac, side, line, slope_rule)[0]))
                )
            )
        angle = float(np.dot(w, angles))
    return FlankFit(
        x=x,
        y=y,
        fit=fit / s,
        used=used,
        order=order,
        r2=float(r2),
        angle_deg=angle,
        line_deg=math.degrees(math.atan(abs(line))),
        intervals=[(float(x[i]), float(x[j])) for i, j in kept],
    )


SHAPES = ("cone", "frustum", "irregular")
FRUSTUM_DROP = 0.85  # a top lower than this fraction of where the flank lines meet is a flat top
PEAK_DIP = 0.2  # a dip of this fraction of the height below a flank's running maximum: a second peak


def classify_shape(cols, h, apex, base_width, resolution, slope_band=SLOPE_BAND):
    """cone | frustum | irregular, and each flank's extent: {side: (x_lo, x_hi, top height)}, reason.

    Frustum: the straight lines through 20-70 % of each flank meet well above the top (the top is lower
    than FRUSTUM_DROP of their meeting height), the top 5 % of the height spans over 15 % of the base and
    over half the width of the top 30 % (a plateau, not a rounded top: a parabola gives 41 %);
    each flank then ends at its shoulder (the outermost column above slope_band[1] of the height).
    Irregular: walking up a flank from its toe, the outline dips PEAK_DIP of the height below its running
    maximum over at least 5 % of the base before the apex (a second peak, a crater; a pit between two
    grains is narrower), or a flank line does not rise towards the apex;
    that flank ends at its own peak. A cone keeps the split at the apex.
    """
    hm = float(h.max())
    limits = {"left": (float(cols[0]), apex, hm), "right": (apex, float(cols[-1]), hm)}
    reasons = []
    lines = {}
    for side, half in (("left", cols <= apex), ("right", cols >= apex)):
        sel = half & (h >= 0.2 * hm) & (h <= 0.7 * hm)
        if sel.sum() >= 5 and np.ptp(cols[sel]) > 0:
            lines[side] = np.polyfit(cols[sel], h[sel], 1)
    shape = "cone"
    if len(lines) == 2 and lines["left"][0] > 0 > lines["right"][0]:
        (aL, bL), (aR, bR) = lines["left"], lines["right"]
        xi = (bR - bL) / (aL - aR)
        h_int = aL * xi + bL
        top, mid = cols[h >= 0.95 * hm], cols[h >= 0.7 * hm]
        if hm < FRUSTUM_DROP * h_int and np.ptp(top) > 0.15 * base_width and np.ptp(top) > 0.5 * np.ptp(mid):
            shape = "frustum"
            reasons.append(
                f"flat top {np.ptp(top) / base_width:.0%} of the base wide, "
                f"{hm / h_int:.0%} of the height where the flank lines meet"
            )
            high = np.flatnonzero(h >= slope_band[1] * hm)
            limits = {
                "left": (float(cols[0]), float(cols[high[0]]), hm),
                "right": (float(cols[high[-1]]), float(cols[-1]), hm),
            }
    else:
        shape = "irregular"
        reasons.append("a flank does not rise towards the apex")
    if shape == "cone":
        dip = max(PEAK_DIP * hm, 3 * resolution)
        for side in ("left", "right"):
            idx = np.flatnonzero(cols <= apex) if side == "left" else np.flatnonzero(cols >= apex)[::-1]
            if idx.size < 3:
                continue
            hh = h[idx]
            run = np.maximum.accumulate(hh)
            low = np.flatnonzero(run - hh > dip)
            if low.size:  # a valley, not a pit between two grains: it must span 5 % of the base
                gap = np.flatnonzero(np.diff(low) > 1)
                end = low[gap[0]] if gap.size else low[-1]
                if abs(float(cols[idx[end]] - cols[idx[low[0]]])) < 0.05 * base_width:
                    low = low[:0]
            if low.size:
                j = idx[int(np.argmax(hh[: low[0]]))]  # the flank's own peak, before the dip
                shape = "irregular"
                reasons.append(
                    f"{side} flank dips {float((run - hh)[low[0]]) / hm:.0%} of the height "
                    f"below its own peak before the apex"
                )
                limits[side] = (
                    (float(cols[0]), float(cols[j]), float(h[j]))
                    if side == "left"
                    else (float(cols[j]), float(cols[-1]), float(h[j]))
                )
    return shape, limits, "; ".join(reasons)


# ---------------------------------------------------------------- public API


def measure_outline(
    x: np.ndarray,
    h: np.ndarray,
    *,
    base_width: float | None = None,
    resolution: float = 1.0,
    eps: float = DEFAULT_EPS,
    min_interval_frac: float = 0.3,
    max_order: int = DEFAULT_MAX_ORDER,
    slope_band: tuple[float, float] = SLOPE_BAND,
    order_rule: str = "cv",
    slope_rule: str = "points",
    warnings: list | None = None,
    classify: bool | str = True,
) -> PileAngles:
    """The paper's angles from an upper outline: heights h above the platform at increasing positions x.

    Any length unit (image px, or metres of an outline computed from grain coordinates); `resolution`
    is the sampling step in that unit (heights below it are the platform line), `base_width` the pile's
    base (default: the extent of x). ε holds where the base is 1000 wide, whatever the unit.
    classify=False skips the cone / frustum / irregular test and splits the outline at its apex;
    classify="flank" takes each flank from its toe to its shoulder (the outermost point above
    slope_band[1] of the height), as for a frustum, whatever the top looks like.
    """
    if order_rule not in ORDER_RULES:
        raise UserError(f"order rule {order_rule!r}: use one of {', '.join(ORDER_RULES)}")
    if slope_rule not in SLOPE_RULES:
        raise UserError(f"slope rule {slope_rule!r}: use one of {', '.join(SLOPE_RULES)}")
    warnings = warnings if warnings is not None else []
    res = PileAngles(file=None, ok=False, eps=eps, warnings=warnings)
    x, h = np.asarray(x, float), np.asarray(h, float)
    if base_width is None:  # the extent of the pile: everything above zero height
        pos = x[h > 0]
        base_width = float(pos[-1] - pos[0] + resolution) if pos.size else math.nan
    keep = h > resolution  # crop away the platform line itself
    cols, h = x[keep], h[keep]
    if cols.size < _MIN_POINTS:
        warnings.append(f"too few outline points ({cols.size} < {_MIN_POINTS})")
        return res
    # The apex is the outline's top, softly weighted: on a flat or twin-peaked top it moves smoothly with
    # the outline instead of jumping from one bump to another when one of them grows by half a pixel.
    hm = h.max()
    tau = max(2.0 * resolution, APEX_TAU * hm)
    w = np.exp((h - hm) / tau)
    apex = float(np.sum(w * cols) / np.sum(w))
    shape, limits, why = _flank_limits(cols, h, apex, base_width, resolution, slope_band, classify)
    res.shape = shape
    if shape != "cone" and classify is True:
        warnings.append(
            f"pile shape {shape}: {why}; flank angles measured from the toe to "
            + ("the shoulder of the flat top" if shape == "frustum" else "each flank's own peak")
        )
    fits = {}
    for side in ("left", "right"):
        lo, hi, top_h = limits[side]
        on = (cols >= lo) & (cols <= hi)
        sel = on & (h >= slope_band[0] * hm) & (h <= slope_band[1] * top_h)
        if sel.sum() < _MIN_POINTS:
            warnings.append(f"too few outline points on the {side} flank ({int(sel.sum())} < {_MIN_POINTS})")
            continue
        end = hi if side == "left" else lo  # the flank's top end: apex, shoulder or its own peak
        xs = cols[sel]
        u = (end - xs) if side == "left" else (xs - end)
        order = np.argsort(u)
        # the 30 % rule is relative to the base; on a frustum or a lone flank, to twice the flank's extent
        ref_w = base_width if shape == "cone" else 2.0 * float(np.ptp(cols[on]) + resolution)
        f = _fit_flank(
            u[order],
            h[sel][order],
            np.abs(cols[on] - end),
            h[on],
            base_w=ref_w,
            eps=eps,
            min_frac=min_interval_frac,
            max_order=max_order,
            side=side,
            warnings=warnings,
            order_rule=order_rule,
            slope_rule=slope_rule,
        )
        f.x = xs[order]
        if side == "left":
            f.intervals = [(end - b, end - a) for a, b in f.intervals]
        else:
            f.intervals = [(end + a, end + b) for a, b in f.intervals]
        fits[side] = f
    _set_flanks(res, fits, warnings)
    return res


def _flank_limits(cols, h, apex, base_width, resolution, slope_band, classify) -> tuple[str, dict, str]:
    """(shape, {side: (from, to, top height)}, why) for measure_outline's `classify` choice."""
    hm = h.max()
    if classify == "flank":
        high = np.flatnonzero(h >= slope_band[1] * hm)
        limits = {
            "left": (float(cols[0]), float(cols[high[0]]), hm),
            "right": (float(cols[high[-1]]), float(cols[-1]), hm),
        }
        return "frustum", limits, ""
    if classify:
        return classify_shape(cols, h, apex, base_width, resolution, slope_band)
    # the caller knows the outline is one pile's symmetric profile: split at the apex
    return "cone", {"left": (float(cols[0]), apex, hm), "right": (apex, float(cols[-1]), hm)}, ""


def _set_flanks(res: PileAngles, fits: dict, warnings: list) -> None:
    """The flank fits into the result: each side's angles and R², the mean of the flanks measured."""
    res.left_fit, res.right_fit = fits.get("left"), fits.get("right")
    for side, f in fits.items():
        setattr(res, f"{side}_deg", f.angle_deg)
        setattr(res, f"line_{side}_deg", f.line_deg)
        setattr(res, f"r2_{side}", f.r2)
    res.poly_order = [fits[s].order if s in fits else None for s in ("left", "right")]
    if fits:
        res.mean_deg = float(np.mean([f.angle_deg for f in fits.values()]))
        res.r2 = float(min(f.r2 for f in fits.values()))
        res.ok = True
        if len(fits) == 1:
            warnings.append("only one flank measured; mean_deg is that flank alone")


def _border_cuts(cols, h, width, warnings) -> tuple[list, list]:
    """Sides whose outline meets the image border: (flank cut: refused, only the toe cut: measured).

    The toe is cut when the outline's height at the border is at most TOE_CUT_FRAC of the pile's."""
    cut, toe_cut = [], []
    for side, c, ends in (
        ("left", cols[0] == 0, h[:3]),
        ("right", cols[-1] == width - 1, h[-3:]),
    ):
        if not c:
            continue
        frac = float(np.median(ends)) / max(float(h.max()), 1.0)
        if frac <= TOE_CUT_FRAC:
            toe_cut.append(side)
            warnings.append(
                f"pile foot runs out of the {side} image border at {frac:.0%} of the height: the {side} "
                "flank is measured above it; the base width is a lower bound (no traditional angle)"
            )
        else:
            cut.append(side)
            warnings.append(
                f"pile cut by the {side} image border at {frac:.0%} of the height: that flank is "
                "incomplete; no angle given for it"
            )
    return cut, toe_cut


def _set_scale(
    res: PileAngles, mm_per_px, platform_width_mm, plat_w: float, plat_seen: bool, warnings
) -> None:
    """The image scale: --mm-per-px, else the platform's width (the pile's base when no platform was seen);
    both given and 5 % apart: a warning, --mm-per-px used. Sets the mm fields of `res`."""
    if platform_width_mm is not None:
        if not plat_seen:
            warnings.append(
                "scale from --platform-width-mm taken on the pile's base: no platform band was seen"
            )
        scale = platform_width_mm / plat_w
        if mm_per_px is None:
            mm_per_px = scale
        elif abs(scale / mm_per_px - 1) > 0.05:
            warnings.append(
                f"wrong scale? --mm-per-px {mm_per_px:g} and --platform-width-mm give "
                f"{scale:.4g} mm/px ({scale / mm_per_px - 1:+.0%}); used --mm-per-px"
            )
    if mm_per_px is not None:
        res.mm_per_px = float(mm_per_px)
        res.px_per_mm = 1.0 / float(mm_per_px)
        res.height_mm, res.base_width_mm = res.height_px * mm_per_px, res.base_width_px * mm_per_px


# the flank results measure_mask takes over from measure_outline
_FLANK_FIELDS = (
    "left_deg",
    "right_deg",
    "mean_deg",
    "r2",
    "line_left_deg",
    "line_right_deg",
    "r2_left",
    "r2_right",
    "poly_order",
    "left_fit",
    "right_fit",
    "ok",
    "shape",
)


def _drop_cut_flanks(res: PileAngles, cut: list, toe_cut: list) -> None:
    """No made-up angle: a flank that leaves the frame is not given; the traditional angle needs the whole
    base (no cut, not even of a toe)."""
    if cut or toe_cut:
        res.traditional_deg = math.nan
    if cut:
        for side in cut:
            setattr(res, f"{side}_deg", math.nan)
            setattr(res, f"line_{side}_deg", math.nan)
        kept = [v for v in (res.left_deg, res.right_deg) if math.isfinite(v)]
        res.mean_deg = float(np.mean(kept)) if kept else math.nan
        res.ok = bool(kept)


def measure_mask(
    mask: np.ndarray,
    *,
    mm_per_px: float | None = None,
    platform_row: int | None = None,
    eps: float = DEFAULT_EPS,
    min_interval_frac: float = 0.3,
    platform_width_mm: float | None = None,
    max_order: int = DEFAULT_MAX_ORDER,
    slope_band: tuple[float, float] = SLOPE_BAND,
    order_rule: str = "cv",
    slope_rule: str = "points",
    file: str | None = None,
    platform_width_px: float | None = None,
    _warnings: list | None = None,
    _one_blob: bool = False,
) -> PileAngles:
    """Repose angles of a level binary silhouette (True/nonzero = pile, rows >= platform_row ignored).

    platform_width_px: the platform's width when the caller found it (sets the scale from platform_width_mm).
    """
    warnings = list(_warnings or [])
    res = PileAngles(file=file, ok=False, eps=eps, mm_per_px=mm_per_px, warnings=warnings)
    mask = np.asarray(mask)
    blob = mask if mask.dtype == bool and _one_blob else mask > 0
    blob = blob if _one_blob else _largest_blob(blob)
    if np.count_nonzero(blob) < 50:
        warnings.append("no pile found: the image has no foreground blob (blank or wrong threshold)")
        return res
    bar = False
    if platform_row is None:
        platform_row, bar = _platform_row(blob)
    platform_row = int(platform_row)
    res.platform_row = float(platform_row)
    pile = blob[:platform_row]  # a view: the rows above the platform
    if np.count_nonzero(pile) < 50:
        warnings.append("no pile found above the platform row")
        return res

    # everything below works on the pile's bounding box, 4 px of empty margin around it: the same Canny
    # edges (a 3 x 3 aperture sees only zeros there) at a fraction of the pixels
    bx, by, bw, bh = cv2.boundingRect(pile.view(np.uint8))
    x0, y0 = max(bx - 4, 0), max(by - 4, 0)
    box = blob[y0 : by + bh + 4, x0 : bx + bw + 4].astype(np.uint8) * 255
    box[pile.shape[0] - y0 :] = 0  # the platform row and below: empty, as in the whole image
    cols = x0 + np.flatnonzero(box.any(axis=0))
    base_w = float(cols[-1] - cols[0] + 1)
    edges = cv2.Canny(box, 50, 150) > 0  # the paper's Canny contour
    has_edge, top, _ = _column_extremes(edges)
    cols = cols[has_edge[cols - x0]]
    rows = y0 + top[cols - x0]
    h = (platform_row - rows).astype(float)
    res.outline = np.stack([cols.astype(float), rows.astype(float)], axis=1)
    cut, toe_cut = _border_cuts(cols, h, pile.shape[1], warnings)
    res.base_width_lower_bound = bool(toe_cut)
    cut_top = bool(pile[0].any())
    if cut_top:
        warnings.append("pile cut by the top image border: height and apex are missing; no angle given")
    res.base_width_px, res.height_px = base_w, float(h.max())
    if platform_width_px is not None:
        plat_w = float(platform_width_px)
    elif bar:
        plat_w = float(np.count_nonzero(blob[min(platform_row + 1, blob.shape[0] - 1)]))
    else:
        plat_w = base_w
    _set_scale(res, mm_per_px, platform_width_mm, plat_w, bar or platform_width_px is not None, warnings)
    res.traditional_deg = math.degrees(math.atan(res.height_px / (base_w / 2)))

    flanks = measure_outline(
        cols.astype(float),
        h,
        base_width=base_w,
        resolution=1.0,
        eps=eps,
        min_interval_frac=min_interval_frac,
        max_order=max_order,
        slope_band=slope_band,
        order_rule=order_rule,
        slope_rule=slope_rule,
        warnings=warnings,
    )
    for f in (flanks.left_fit, flanks.right_fit):
        if f is not None:  # heights above the platform -> rows of the level image
            f.y = platform_row - f.y
            f.fit = platform_row - f.fit
    for k in _FLANK_FIELDS:
        setattr(res, k, getattr(flanks, k))
    _drop_cut_flanks(res, ["left", "right"] if cut_top else cut, toe_cut)
    res.doubtful = "; ".join(doubt_reasons(res)) if res.ok else ""
    return res


def doubt_reasons(res: PileAngles) -> list[str]:
    """Why a measured pile is to doubt: a flank's paper angle and a straight line through the same
    outline points (8-92 % of the height) differ by over DOUBT_DEG, or the image could not be levelled, or
    its platform was not seen.

    A straight flank gives the same angle both ways (within a degree on every family of bench/photos.md);
    several degrees apart, the outline is not the straight flank the method assumes.
    """
    out = []
    for side in ("left", "right"):
        a, f = getattr(res, f"{side}_deg"), getattr(res, f"{side}_fit")
        if f is None or not math.isfinite(a) or f.x.size < 3 or np.ptp(f.x) == 0:
            continue
        b = math.degrees(math.atan(abs(np.polyfit(f.x, f.y, 1)[0])))  # a line through the fitted points
        if abs(a - b) > DOUBT_DEG:
            out.append(f"{side} flank: paper angle {a:.1f} deg, a line through its fitted points {b:.1f} deg")
    for w in res.warnings:
        if "image not levelled" in w or "platform not visible" in w:
            out.append(w.split(";")[0].split(":")[0])
    return out


def measure_image(
    img_or_path,
    *,
    eps: float = DEFAULT_EPS,
    min_interval_frac: float = 0.3,
    mm_per_px: float | None = None,
    platform_width_mm: float | None = None,
    platform_row: int | None = None,
    max_order: int = DEFAULT_MAX_ORDER,
    slope_band: tuple[float, float] = SLOPE_BAND,
    order_rule: str = "cv",
    slope_rule: str = "points",
) -> PileAngles:
    """Repose angles from a photo or rendering: scene (background, level, platform, pile), then the
    outline fit.

    With `platform_row` given the image is taken as already level and that row as the platform surface.
    """
    from calib.measure import scene as scene_mod

    _check_scale(mm_per_px, platform_width_mm)
    gray, name = _load_gray(img_or_path)
    if int(gray.max()) - int(gray.min()) < 10:
        return PileAngles(
            file=name,
            ok=False,
            eps=eps,
            mm_per_px=mm_per_px,
            warnings=["no pile found: the image is blank (no contrast)"],
        )
    smooth = cv2.GaussianBlur(gray, (5, 5), 0)
    sc = scene_mod.analyse(smooth, platform_row=platform_row)
    if sc.fatal is not None or sc.pile is None:
        res = PileAngles(
            file=name,
            ok=False,
            eps=eps,
            mm_per_px=mm_per_px,
            warnings=sc.warnings + [sc.fatal or "no pile found"],
        )
        res.tilt_deg, res.level_matrix, res.scene = float(sc.tilt_deg), sc.level_matrix, sc.to_dict()
        res.shape = "none"
        return res
    plat_w = None
    if sc.platform_found and sc.platform_ends_px is not None:
        plat_w = sc.platform_ends_px[1] - sc.platform_ends_px[0] + 1
    res = measure_mask(
        sc.pile,
        mm_per_px=mm_per_px,
        platform_row=int(sc.platform_row),
        eps=eps,
        min_interval_frac=min_interval_frac,
        platform_width_mm=platform_width_mm,
        max_order=max_order,
        slope_band=slope_band,
        order_rule=order_rule,
        slope_rule=slope_rule,
        file=name,
        platform_width_px=plat_w,
        _warnings=list(sc.warnings),
        _one_blob=True,
    )
    res.tilt_deg, res.level_matrix, res.scene = float(sc.tilt_deg), sc.level_matrix, sc.to_dict()
    res.height_lower_bound = any(w.startswith("platform not visible") for w in sc.warnings)
    return res


def _check_scale(mm_per_px, platform_width_mm):
    """A scale must be a positive finite number; say which option is wrong."""
    for opt, v in (("--mm-per-px", mm_per_px), ("--platform-width-mm", platform_width_mm)):
        if v is not None and not (math.isfinite(v) and v > 0):
            raise UserError(f"{opt} {v}: a scale must be a positive number")


def save_debug_overlay(result: PileAngles, image, path) -> Path:
    """Write a PNG: outline, fitted curves, linear intervals used (thick), platform line and the angles."""
    gray, _ = _load_gray(image)
    img = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    M = result.level_matrix if result.level_matrix is not None else np.array([[1.0, 0, 0], [0, 1.0, 0]])
    inv = cv2.invertAffineTransform(M)

    def to_img(x, y):
        p = np.stack([x, y, np.ones_like(x)], axis=1) @ inv.T
        return np.round(p).astype(np.int32).reshape(-1, 1, 2)

    lw = max(1, img.shape[1] // 700)
    if result.outline is not None:
        cv2.polylines(img, [to_img(result.outline[:, 0], result.outline[:, 1])], False, (0, 200, 0), lw)
    for f in (result.left_fit, result.right_fit):
        if f is None:
            continue
        cv2.polylines(img, [to_img(f.x, f.fit)], False, (255, 80, 0), lw)
        for i, j in _runs(f.used):
            cv2.polylines(img, [to_img(f.x[i : j + 1], f.fit[i : j + 1])], False, (0, 0, 255), 4 * lw)
    if not math.isnan(result.platform_row):
        w = img.shape[1]
        cv2.polylines(
            img, [to_img(np.array([0.0, w - 1.0]), np.full(2, result.platform_row))], False, (0, 220, 220), lw
        )
    sc = result.scene or {}
    row = result.platform_row
    for key, colour in (("platform_ends_px", (0, 220, 220)), ("base_ends_px", (255, 0, 255))):
        ends = sc.get(key)
        if ends and not math.isnan(row):  # ticks at the platform's ends and at the pile's base ends
            for e in ends:
                cv2.polylines(
                    img,
                    [to_img(np.array([e, e], float), np.array([row - 15.0, row + 15.0]))],
                    False,
                    colour,
                    2 * lw,
                )
    for o in sc.get("objects", []):  # things that are not the pile, boxed in the level frame
        x, y, bw, bh = o["box_px"]
        box = to_img(np.array([x, x + bw, x + bw, x], float), np.array([y, y, y + bh, y + bh], float))
        cv2.polylines(img, [box], True, (0, 140, 255), lw)
        p = box[0, 0]
        cv2.putText(
            img,
            o["kind"],
            (int(p[0]), max(int(p[1]) - 4, 10)),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.5,
            (0, 140, 255),
            1,
            cv2.LINE_AA,
        )

    def fmt(v):
        return number(v, missing="n/a")

    lines = [
        f"left {fmt(result.left_deg)}  right {fmt(result.right_deg)}  mean {fmt(result.mean_deg)} deg",
        f"line fit L {fmt(result.line_left_deg)} R {fmt(result.line_right_deg)}  "
        f"traditional {fmt(result.traditional_deg)} deg",
        f"R2 {fmt(result.r2)}  order {result.poly_order}  eps {result.eps:g}  tilt {fmt(result.tilt_deg)} deg"
        f"  shape {result.shape}",
    ]
    if result.doubtful:  # first and in red: the warning that matters most, not lost among the others
        lines.insert(0, f"DOUBTFUL: {result.doubtful}")
    lines += result.warnings
    scale = max(img.shape[1] / 1400, 0.4)
    step = int(28 * scale)
    cv2.rectangle(img, (0, 0), (img.shape[1] - 1, step * len(lines) + step // 2), (30, 30, 30), -1)
    for k, text in enumerate(lines):
        cv2.putText(
            img,
            text,
            (10, step * (k + 1)),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.7 * scale,
            (60, 60, 255) if text.startswith("DOUBTFUL") else (255, 255, 255),
            1,
            cv2.LINE_AA,
        )
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), img):
        raise UserError(f"{out}: cannot write debug overlay; check the folder is writable")
    return out
