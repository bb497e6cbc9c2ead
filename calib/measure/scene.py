"""Scene understanding of a pile photograph before the angle: background, platform, the pile, other objects.

Why: a real side photo has a platform band of any brightness under the pile (often reaching the bottom
border), uneven lighting, and things that are not the pile (funnel, ruler, a stray grain, a shadow). The
angle method needs a level image, the platform row and a mask of the pile alone.

Steps: a smooth background model (quadratic in x, y, fitted robustly on the border, then on every pixel
classed as background) is subtracted; anything far from it is foreground. The tilt is the strongest
near-horizontal straight edge of the foreground (the platform's top or bottom edge, or the pile's flat
base), refined by least squares. In the level frame the platform is the bottom run of foreground rows
whose left and right ends stay put (a band); its top row is the platform surface. The pile is the largest
component of the pile-coloured mask (half the pile's contrast) standing on the platform; the other
components are reported as objects.
"""

from __future__ import annotations

import functools
import math
import threading
from dataclasses import dataclass, field

import cv2
import numpy as np

_IDENT = np.array([[1.0, 0, 0], [0, 1.0, 0]])
_WORK = threading.local()


def _scratch(name: str, shape: tuple, dtype) -> np.ndarray:
    """A full-frame work array kept between calls (per thread, the last size only), contents undefined.

    A fresh array of a photo's size is new memory from the system on every call (glibc gives large blocks
    back), and the first touch of each page costs a page fault: about 40 % of the CPU time per image.
    """
    pool = getattr(_WORK, "pool", None)
    if pool is None:
        pool = _WORK.pool = {}
    a = pool.get(name)
    if a is None or a.shape != tuple(shape) or a.dtype != dtype:
        a = pool[name] = np.empty(shape, dtype)
    return a


def _beyond(a: np.ndarray, t: float, name: str) -> np.ndarray:
    """|a| > t (t >= 0) as a boolean work array `name`, without the float temporary of np.abs."""
    out = np.greater(a, t, out=_scratch(name, a.shape, bool))
    out |= np.less(a, -t, out=_scratch(name + "_neg", a.shape, bool))
    return out


MAX_TILT_DEG = 10.0


@dataclass
class SceneObject:
    """A foreground component that is not the pile (level-frame px)."""

    kind: str  # funnel | ruler | stray grain | second pile | shadow | object
    box: tuple  # (left, top, width, height)
    area_px: int

    def to_dict(self) -> dict:
        return {"kind": self.kind, "box_px": [int(v) for v in self.box], "area_px": int(self.area_px)}


@dataclass
class Scene:
    """What was found in one image; `pile` is the pile mask of the level frame, rows >= platform_row empty."""

    bright: bool = True  # pile brighter than the background
    contrast: float = math.nan  # |pile - background| grey levels
    tilt_deg: float = 0.0
    level_matrix: np.ndarray = field(default_factory=lambda: _IDENT.copy(), repr=False)
    platform_found: bool = False  # a band (plate) under the pile was seen
    platform_row: float = math.nan  # platform surface, level frame
    platform_ends_px: tuple | None = None  # (left, right) columns of the band's top, level frame
    base_ends_px: tuple | None = None  # (left, right) columns where the pile meets the platform
    objects: list = field(default_factory=list)
    pile: np.ndarray | None = field(default=None, repr=False)
    warnings: list = field(default_factory=list)
    fatal: str | None = None  # why no angle can be given (no pile, two piles)

    def to_dict(self) -> dict:
        f = lambda v: None if v is None or (isinstance(v, float) and math.isnan(v)) else float(v)  # noqa: E731
        return {
            "pile_polarity": "bright" if self.bright else "dark",
            "contrast": f(self.contrast),
            "tilt_deg": f(self.tilt_deg),
            "platform_found": self.platform_found,
            "platform_row": f(self.platform_row),
            "platform_ends_px": None
            if self.platform_ends_px is None
            else [float(v) for v in self.platform_ends_px],
            "base_ends_px": None if self.base_ends_px is None else [float(v) for v in self.base_ends_px],
            "objects": [o.to_dict() for o in self.objects],
        }


# ---------------------------------------------------------------- background


def _design(x, y):
    return np.stack([np.ones_like(x), x, y, x * x, y * y, x * y], axis=1)


def _fit_bg(gray, sel_y, sel_x):
    """Robust quadratic fit of the grey level at sample pixels; returns coefficients in unit coords."""
    H, W = gray.shape
    x, y = sel_x / W - 0.5, sel_y / H - 0.5
    v = gray[sel_y, sel_x].astype(np.float64)
    A = _design(x, y)
    keep = np.ones(v.size, bool)
    for _ in range(4):  # normal equations: 6 unknowns, a few thousand samples
        Ak = A[keep]
        c = np.linalg.solve(Ak.T @ Ak + 1e-9 * np.eye(6), Ak.T @ v[keep])
        r = v - A @ c
        s = 1.4826 * np.median(np.abs(r[keep])) + 0.5
        new = np.abs(r) < 3 * s
        if new.sum() < 12 or np.array_equal(new, keep):
            break
        keep = new
    return c, s


@functools.lru_cache(maxsize=8)
def _grid_design(H: int, W: int, step: int) -> np.ndarray:
    """The design matrix of the coarse background grid of an H x W image (read-only, cached per size)."""
    ys, xs = np.arange(0, H + step, step), np.arange(0, W + step, step)
    X, Y = np.meshgrid(xs / W - 0.5, ys / H - 0.5)
    A = _design(X.ravel(), Y.ravel())
    A.flags.writeable = False
    return A


def _eval_bg(c, shape, step=8, at=None):
    """The background model on the full grid (evaluated coarsely, then resized: it is smooth).

    at=(rows, cols): the same bilinear resize on that grid of pixels only (to float32 rounding).
    """
    H, W = shape
    ys, xs = np.arange(0, H + step, step), np.arange(0, W + step, step)
    small = (_grid_design(H, W, step) @ c).reshape(ys.size, xs.size).astype(np.float32)
    off = step // 2  # resize maps pixel centres; shift so that grid node k sits at pixel k*step
    if at is not None:  # cv2.resize's INTER_LINEAR: source position (dst + 0.5) / step - 0.5
        fy, fx = ((np.asarray(a) + off + 0.5) / step - 0.5 for a in at)
        iy, ix = np.floor(fy).astype(int), np.floor(fx).astype(int)
        wy, wx = (fy - iy).astype(np.float32)[:, None], (fx - ix).astype(np.float32)
        across = small[:, ix] * (1 - wx) + small[:, ix + 1] * wx  # along x first, as cv2.resize
        return across[iy] * (1 - wy) + across[iy + 1] * wy
    big = _scratch("bg", (ys.size * step, xs.size * step), np.float32)
    cv2.resize(small, (xs.size * step, ys.size * step), dst=big, interpolation=cv2.INTER_LINEAR)
    return big[off : off + H, off : off + W] if big.shape[0] >= H + off else cv2.resize(small, (W, H))


def background(gray: np.ndarray) -> tuple[np.ndarray, float]:
    """(background model image float32, noise SD): border first, then every pixel near the model.

    The image is a view of a work array that the next call in this thread overwrites.
    """
    H, W = gray.shape
    st = max(2, min(H, W) // 150)
    bt, bs = max(2, H // 16), max(2, W // 25)
    ys, xs = np.mgrid[0:bt:st, 0:W:st]
    ly, lx = np.mgrid[0 : H // 2 : st, 0:bs:st]
    sy = np.concatenate([ys.ravel(), ly.ravel(), ly.ravel()])
    sx = np.concatenate([xs.ravel(), lx.ravel(), (W - 1 - lx).ravel()])
    c, s = _fit_bg(gray, sy, sx)
    # second pass: every pixel (subsampled) that the first model calls background
    gy, gx = np.mgrid[0 : H : 3 * st, 0 : W : 3 * st]
    gy, gx = gy.ravel(), gx.ravel()
    rows, cols = np.arange(0, H, 3 * st), np.arange(0, W, 3 * st)
    near = (
        np.abs(gray[np.ix_(rows, cols)] - _eval_bg(c, gray.shape, at=(rows, cols))) < max(4 * s, 6)
    ).ravel()
    if near.sum() > 50:
        c, s = _fit_bg(gray, gy[near], gx[near])
    return _eval_bg(c, gray.shape), float(s)


# ---------------------------------------------------------------- tilt


def _grey_edges(d: np.ndarray, fg: np.ndarray, hi: float) -> np.ndarray:
    """Edges of the mask and of the grey levels (the background-subtracted image d) together.

    The grey edges hold the platform's top where a pile foot stands in front of a band of another grey
    (pile and band are one blob in the mask, and the band's top shows only beside the pile): the foot's
    lower edge and the band's exposed top are then one straight line, not a band top and a foot.
    """
    scaled = cv2.convertScaleAbs(d, alpha=127.0 / max(hi, 1.0), beta=128.0)
    e = cv2.Canny(scaled, 0.1 * 127, 0.25 * 127)
    return e | cv2.Canny(fg.astype(np.uint8) * 255, 50, 150)


def _tilt(fg: np.ndarray, edges: np.ndarray | None = None) -> tuple[float, float, float, float, float]:
    """The strongest near-horizontal edge of a mask: (tilt_deg, length_px, slope, intercept, x range start).

    Hough over +-MAX_TILT_DEG, then least squares on its pixels. The image rotated counter-clockwise by
    tilt_deg looks level. edges: the edge image to use (default: the mask's Canny edges).
    """
    e = cv2.Canny(fg.astype(np.uint8) * 255, 50, 150) if edges is None else edges
    H, W = fg.shape
    lines = cv2.HoughLines(
        e,
        1,
        math.radians(0.1),
        max(30, W // 10),
        min_theta=math.radians(90 - MAX_TILT_DEG),
        max_theta=math.radians(90 + MAX_TILT_DEG),
    )
    if lines is None or len(lines) == 0:
        return 0.0, 0.0, 0.0, 0.0, 0.0
    rho, th = lines[0][0]
    # the edge pixels within 2 px of the line lie in the rows it crosses (|sin th| > 0.99), +- 3
    ends = [(rho - x * math.cos(th)) / math.sin(th) for x in (0.0, W - 1.0)]
    r0, r1 = max(int(math.floor(min(ends))) - 3, 0), min(int(math.ceil(max(ends))) + 4, H)
    ys, xs = np.nonzero(e[r0:r1])
    ys = ys + r0
    d = xs * math.cos(th) + ys * math.sin(th) - rho
    on = np.abs(d) < 2.0
    if on.sum() < 20:
        return 0.0, 0.0, 0.0, 0.0, 0.0
    x, y = xs[on].astype(float), ys[on].astype(float)
    a, b = np.polyfit(x, y, 1)
    for _ in range(2):
        r = y - (a * x + b)
        k = np.abs(r) < 1.5
        if k.sum() < 20:
            break
        a, b = np.polyfit(x[k], y[k], 1)
    return math.degrees(math.atan(a)), float(np.ptp(x)), float(a), float(b), float(x.min())


def _tilt_vertical(fg: np.ndarray) -> tuple[float, float]:
    """Tilt from the near-vertical edges of a band's sides, when its top and bottom are hidden.

    The strongest near-vertical line, averaged with the strongest one on the other side of the
    foreground (the band's other side) when there is one: under perspective (a camera pitched over the
    plate) the two sides lean by opposite amounts, and one side alone reads that lean as a tilt.
    """
    e = cv2.Canny(fg.astype(np.uint8) * 255, 50, 150)
    H, W = fg.shape
    found = []
    for lo, hi in ((0.0, MAX_TILT_DEG), (180 - MAX_TILT_DEG, 180.0)):
        lines = cv2.HoughLines(
            e, 1, math.radians(0.1), max(30, H // 8), min_theta=math.radians(lo), max_theta=math.radians(hi)
        )
        if lines is not None and len(lines):
            found += [ln[0] for ln in lines]
    if not found:
        return 0.0, 0.0
    ys, xs = np.nonzero(e)

    def side(rho, th):  # (tilt deg, length, mean column) of the edge pixels on one line, or None
        on = np.abs(xs * math.cos(th) + ys * math.sin(th) - rho) < 2.0
        if on.sum() < 20:
            return None
        c = np.polyfit(ys[on].astype(float), xs[on].astype(float), 1)[0]
        return math.degrees(math.atan(-c)), float(np.ptp(ys[on])), float(np.mean(xs[on]))

    best = side(*found[0])
    if best is None:
        return 0.0, 0.0
    cols = np.flatnonzero(fg.any(axis=0))
    mid = 0.5 * (cols[0] + cols[-1])
    for rho, th in found[1:]:
        x_line = (rho - 0.5 * H * math.sin(th)) / math.cos(th)  # the line's column at mid-height
        if (x_line - mid) * (best[2] - mid) >= 0:
            continue  # the same side as the strongest line
        other = side(rho, th)
        if other is not None and (other[2] - mid) * (best[2] - mid) < 0 and other[1] >= 0.5 * best[1]:
            return 0.5 * (best[0] + other[0]), best[1]
        break
    return best[0], best[1]


def _refine_tilt(d: np.ndarray, a: float, b: float, x0: float, x1: float) -> float | None:
    """Sub-pixel edge rows along the line y = a x + b (full-size px) -> robust slope, as a tilt in deg.

    d: the image minus its background; |d| is taken on the rows near the line only."""
    H, W = d.shape
    xs = np.arange(max(int(x0), 0), min(int(x1) + 1, W))
    if xs.size < 20:
        return None
    yc = np.rint(a * xs + b).astype(int)
    off = np.arange(-5, 6)
    rows = yc[:, None] + off[None, :]
    ok = (rows.min(axis=1) >= 0) & (rows.max(axis=1) < H - 1)
    xs, rows = xs[ok], rows[ok]
    if xs.size < 20:
        return None
    ad = np.abs(d[rows[:, 0, None] + np.arange(off.size + 1)[None, :], xs[:, None]])  # rows k .. k + 11
    g = np.abs(ad[:, 1:] - ad[:, :-1])  # |d/dy| between row k and k + 1
    strong = g.max(axis=1) > 0.25 * float(np.median(g.max(axis=1))) + 1.0
    w = g[strong]
    y = (w * (rows[strong] + 0.5)).sum(axis=1) / np.maximum(w.sum(axis=1), 1e-9)
    x = xs[strong].astype(float)
    if x.size < 20:
        return None
    sel = np.ones(x.size, bool)
    for _ in range(3):
        p = np.polyfit(x[sel], y[sel], 1)
        r = np.abs(y - np.polyval(p, x))
        sel = r <= max(0.5, 2.5 * np.median(r))
    return math.degrees(math.atan(p[0]))


# ---------------------------------------------------------------- platform


def _band_edge(fg: np.ndarray) -> tuple[int | None, tuple | None]:
    """The band's top as a row with many background-to-foreground edges going down (its exposed top).

    A row qualifies when it holds such edges over 8 % of the width, the foreground just below it is a
    wide run, and just above it stands something narrower (the pile): a plateau's top has nothing above
    it. The lowest qualifying row wins. Returns (top row, (left, right)).
    """
    H, W = fg.shape
    lo = int(0.3 * H)
    # background above, foreground below (a & ~b is a > b for booleans), without temporaries
    edges = np.greater(fg[lo + 1 :], fg[lo:-1], out=_scratch("edges", (H - lo - 1, W), bool))
    count = np.count_nonzero(edges, axis=1)
    for j in np.flatnonzero(count >= 0.08 * W)[::-1]:
        r = lo + 1 + int(j)  # first foreground row of the band
        if r + 3 >= H or r - 4 < 0:
            continue
        below = np.flatnonzero(fg[r + 2])
        above = np.flatnonzero(fg[r - 4])
        if below.size < 0.1 * W or above.size < 5 or above.size < 0.9 * (np.ptp(above) + 1):
            continue  # the pile's cross-section just above a band is solid; a plateau's grains are not
        band = [np.flatnonzero(fg[k]) for k in range(r + 1, min(r + 7, H))]
        if len(band) < 4 or any(b.size == 0 for b in band):
            continue
        lefts, rights = [b[0] for b in band], [b[-1] for b in band]
        if np.ptp(lefts) > 2 or np.ptp(rights) > 2:
            continue  # a band has straight sides; a frustum's plateau widens downwards
        if above[0] >= below[0] - 2 and above[-1] <= below[-1] + 2 and np.ptp(above) < np.ptp(below) - 8:
            return r, (float(below[0]), float(below[-1]))
    return None, None


def _band(fg: np.ndarray) -> tuple[int | None, tuple | None, int | None]:
    """Top row and (left, right) ends of a band of constant width at the bottom of the foreground, and the
    top of its run of constant extents before the walk up its blurred corners."""
    any_r = fg.any(axis=1)
    rows = np.flatnonzero(any_r)
    if rows.size < 5:
        return None, None
    r_bot = rows[-1]
    W = fg.shape[1]
    left, right = {}, {}

    def ends(r):  # first and last foreground column of row r, in blocks of rows from the bottom up
        if r not in left:
            a = max(r - 63, 0)
            blk = fg[a : r + 1]
            left.update(zip(range(a, r + 1), np.argmax(blk, axis=1).tolist()))
            right.update(zip(range(a, r + 1), (W - 1 - np.argmax(blk[:, ::-1], axis=1)).tolist()))
        return left[r], right[r]

    ref_l = np.median([ends(k)[0] for k in range(r_bot - 2, r_bot + 1)])
    ref_r = np.median([ends(k)[1] for k in range(r_bot - 2, r_bot + 1)])
    r = r_bot
    while (
        r > rows[0] and any_r[r - 1] and abs(ends(r - 1)[0] - ref_l) <= 2 and abs(ends(r - 1)[1] - ref_r) <= 2
    ):
        r -= 1
    # a pile cut by the bottom border ends in a few rows of nearly constant extents (blur, a steep flank):
    # a band that reaches the border must be taller than that
    min_rows = 10 if r_bot >= fg.shape[0] - 2 else 4
    if r_bot - r + 1 >= min_rows and ref_r - ref_l > 20:
        # blur rounds the band's top corners, which ends the run of constant extents a row or two early:
        # go on up while both corners (4 px in) are still foreground, at most 4 rows
        run_top = int(r)
        cl, cr = int(ref_l) + 4, int(ref_r) - 4
        k = 0
        while k < 4 and r > 0 and fg[r - 1, cl] and fg[r - 1, cr]:
            r -= 1
            k += 1
        return int(r), (float(ref_l), float(ref_r)), run_top
    return None, None, None


def _half_level_top(d: np.ndarray, top: int, ends: tuple, run_top: int) -> int:
    """The band's top where its exposed part crosses half-way from the background to its own level,
    as the pile's outline is cut at half its contrast: the foreground threshold (0.15 x the image's
    contrast) reaches a row or two above a blurred edge, and the pile's height lost them. Where fewer
    than 4 columns of the band's top show beside the pile, see _overhang_row."""
    H = d.shape[0]
    if top - 4 < 0 or top + 8 > H:
        return top
    span = slice(int(round(ends[0])) + 3, int(round(ends[1])) - 2)
    level = float(np.median(d[top + 4 : top + 8, span]))  # the band's own level, under its top
    if abs(level) < 1e-6:
        return top
    s = d[:, span] * math.copysign(1.0, level)
    half = 0.5 * abs(level)
    # exposed: background over the band (neither pile polarity), the band itself 3 rows down
    exposed = (np.abs(s[top - 3]) < 0.35 * half) & (np.abs(s[top - 4]) < 0.35 * half) & (s[top + 3] >= half)
    if np.count_nonzero(exposed) < 4:
        return _overhang_row(d, top, run_top, ends)
    prof = np.median(s[top - 1 : top + 4][:, exposed], axis=1)
    mid = 0.5 * (abs(level) + float(np.median(s[top - 4, exposed])))
    above = np.flatnonzero(prof >= mid)
    return top - 1 + int(above[0]) if above.size else top


def _overhang_row(d: np.ndarray, top: int, run_top: int, ends: tuple) -> int:
    """Where grains overhang the platform's rim and hide its top corners: the lowest row whose half-level
    outline is wider than the band's straight sides (by over 0.5 px, sub-pixel). Overhanging grains rest
    on the rim, so that row is the platform's top. Read from the band's run of straight sides (run_top
    down). Where nothing overhangs, the run's top: a pile of the band's polarity covers the corners, so
    the walk up them (top) climbed into the pile. `top` where the pile is of the other polarity (its
    grains cannot be told from the band's sides that way) or the sides cannot be read. Rows are read
    over the band's span and a tenth of it each side."""
    H, W = d.shape
    if run_top - 8 < 0 or run_top + 8 > H:
        return top
    m = int(0.1 * (ends[1] - ends[0]))
    a, b = max(int(ends[0]) - m, 0), min(int(ends[1]) + m + 1, W)
    mid = slice(a + (b - a) // 3, b - (b - a) // 3)
    pile = float(np.median(d[run_top - 8 : run_top - 3, mid]))
    band = float(np.median(d[run_top + 4 : run_top + 8, mid]))
    if pile * band <= 0:  # a pile of the other polarity than the band: what widens is not its grains
        return top
    sides = {r: _half_sides(d[r, a:b]) for r in range(max(run_top - 5, 0), min(run_top + 11, H))}
    deep = [v for r, v in sides.items() if r >= run_top + 4 and v is not None]
    if len(deep) < 3:
        return top
    ref_l, ref_r = np.median(np.array(deep), axis=0)
    k = min(run_top + 3, H - 1)
    while (
        sides.get(k - 1) is not None
        and abs(sides[k - 1][0] - ref_l) <= 0.5
        and abs(sides[k - 1][1] - ref_r) <= 0.5
    ):
        k -= 1
    above = sides.get(k - 1)
    if above is None or not (above[0] < ref_l - 0.5 or above[1] > ref_r + 0.5):
        return run_top
    return k - 1 if k - 1 >= run_top - 4 else run_top


def _half_sides(row: np.ndarray) -> tuple[float, float] | None:
    """Sub-pixel columns where a row first and last crosses half its level (the median of its middle
    half); None for a row without one clear run of foreground."""
    n = row.size
    level = float(np.median(row[n // 4 : 3 * n // 4]))
    if abs(level) < 1e-6:
        return None
    s = row * math.copysign(1.0, level) - 0.5 * abs(level)
    inside = np.flatnonzero(s >= 0)
    if inside.size < 30 or inside[0] == 0 or inside[-1] == n - 1:
        return None
    a, b = int(inside[0]), int(inside[-1])
    return float(a - s[a] / (s[a] - s[a - 1])), float(b + s[b] / (s[b] - s[b + 1]))


def _edge_row(d: np.ndarray, hi: float, top: int, bottom: int) -> tuple[int | None, tuple | None]:
    """The platform surface of a level frame as the highest long horizontal grey-level edge in the lower
    part of the pile blob (rows top..bottom): where a band of pile-like grey merges with the pile in the
    mask, the band's top (exposed beside the pile, under the dark or bright foot in front of it) is still
    an edge of the grey levels. A qualifying row holds horizontal edge pixels over 25 % of the width
    (within +-1 row). Returns (row, (left, right)) or (None, None)."""
    H, W = d.shape
    lo, hi_r = max(int(top), 1), min(int(bottom) + 3, H - 1)
    if hi_r - lo < 5:
        return None, None
    sub = d[lo - 1 : hi_r + 1]
    scaled = cv2.convertScaleAbs(sub, alpha=127.0 / max(hi, 1.0), beta=128.0)
    e = cv2.Canny(scaled, 0.1 * 127, 0.25 * 127) > 0
    gy = np.abs(cv2.Sobel(sub, cv2.CV_32F, 0, 1, ksize=3))
    gx = np.abs(cv2.Sobel(sub, cv2.CV_32F, 1, 0, ksize=3))
    horiz = e & (gy > 2 * gx)
    count = horiz.sum(axis=1).astype(float)
    band = np.convolve(count, np.ones(3), mode="same")
    good = np.flatnonzero(band >= 0.25 * W)
    if good.size == 0:
        return None, None
    j0 = int(good[0])
    j = j0 + int(np.argmax(count[j0 : j0 + 3]))  # the strongest row of the first qualifying run
    cols = np.flatnonzero(horiz[max(j - 1, 0) : j + 2].any(axis=0))
    return lo - 1 + j + 1, (float(cols[0]), float(cols[-1]))  # the first row below the edge


# ---------------------------------------------------------------- components


def components(mask: np.ndarray):
    """cv2.connectedComponentsWithStats(mask, connectivity=8) on the mask's bounding box.

    Returns (n, labels of the box, stats in full-frame px, (x0, y0) of the box; the background's row of
    stats is empty). The same labels and stats, computed as labels (OpenCV) plus boxes and areas per
    component: this OpenCV's stats pass costs several times the labelling itself, and so does
    scipy's find_objects. A component's box is the bounding box of its outer border (the top level of
    findContours' two-level hierarchy: one per 8-connected component, islands in holes included),
    its label is the one under that border, its area the count of that label in the box.
    """
    x0, y0, w, h = cv2.boundingRect(mask)
    if w == 0 or h == 0:
        return 1, np.zeros((0, 0), np.int32), np.zeros((1, 5), np.int32), (0, 0)
    sub = mask[y0 : y0 + h, x0 : x0 + w]
    n, lab = cv2.connectedComponents(sub, connectivity=8, ltype=cv2.CV_32S)
    stats = np.zeros((n, 5), np.int32)  # row 0, the background, is left empty
    contours, hier = cv2.findContours(sub, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    for c, parent in zip(contours, hier[0, :, 3] if hier is not None else ()):
        if parent >= 0:
            continue  # a hole's border
        bx, by, bw, bh = cv2.boundingRect(c)
        j = int(lab[c[0, 0, 1], c[0, 0, 0]])
        stats[j] = (x0 + bx, y0 + by, bw, bh, np.count_nonzero(lab[by : by + bh, bx : bx + bw] == j))
    return n, lab, stats, (x0, y0)


# ---------------------------------------------------------------- objects


def _classify(stats_k, pile_box, pile_area, on_platform) -> str:
    x, y, w, h, a = (int(v) for v in stats_k)
    px, py, pw, ph = pile_box
    if on_platform and a >= 0.25 * pile_area and w >= 0.25 * pw:
        return "second pile"
    if h >= 3 * w and h >= 0.3 * ph:
        return "ruler"
    if y + h <= py + 0.35 * ph and x + w >= px and x <= px + pw and a >= 0.002 * pile_area:
        return "funnel"
    if a <= 0.02 * pile_area:
        return "stray grain"
    return "object"


def warp_live(d: np.ndarray, M: np.ndarray, tau: float) -> np.ndarray:
    """cv2.warpAffine(d, M) (linear, border replicated) on the output pixels that can hold a value beyond
    +-tau; the others are 0. An output row (column) is skipped when every source row (column) it samples,
    with the border replicated, lies outside the box of the pixels beyond +-tau, so it would be within
    +-tau too (bilinear weights are convex)."""
    H, W = d.shape
    lx, ly, lw, lh = cv2.boundingRect(_beyond(d, tau, "live").view(np.uint8))
    out = _scratch("level", (H, W), np.float32)
    iM = cv2.invertAffineTransform(M)

    def span(k, n, lo_live, hi_live, other_ends):
        """Output indices 0..n-1 along axis k whose source window along k meets [lo_live, hi_live]."""
        t = np.arange(n, dtype=float)
        ends = [iM[k, k] * t + iM[k, 1 - k] * o + iM[k, 2] for o in other_ends]
        lo = np.clip(np.floor(np.minimum(*ends)) - 1, 0, n - 1)
        hi = np.clip(np.floor(np.maximum(*ends)) + 2, 0, n - 1)
        need = np.flatnonzero((hi >= lo_live) & (lo <= hi_live))
        return (int(need[0]), int(need[-1]) + 1) if need.size else (n, n)

    r0, r1 = span(1, H, ly, ly + lh - 1, (0.0, W - 1.0)) if lw else (H, H)
    if r0 >= r1:
        out[...] = 0
        return out
    c0, c1 = span(0, W, lx, lx + lw - 1, (float(r0), float(r1 - 1)))
    out[:r0] = 0
    out[r1:] = 0
    out[r0:r1, :c0] = 0
    out[r0:r1, c1:] = 0
    if c0 < c1:
        sub = iM.copy()
        # output pixel (y', x') of the window is pixel (y' + r0, x' + c0) of the whole
        sub[:, 2] += iM[:, 1] * r0 + iM[:, 0] * c0
        cv2.warpAffine(
            d,
            sub,
            (c1 - c0, r1 - r0),
            dst=out[r0:r1, c0:c1],
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_REPLICATE,
        )
    return out


def _platform_under_blob(sc: Scene, pile_m: np.ndarray, d: np.ndarray, hi: float) -> int | None:
    """The platform row when no band stood out: the top edge of a band merged with the largest blob, else
    the row under that blob (with a warning when that is the bottom border). None (sc.fatal set): no blob."""
    n, lab, stats, _ = components(pile_m)
    if n <= 1:
        sc.fatal = "no pile found: no foreground blob"
        return None
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    top, bh = int(stats[k, cv2.CC_STAT_TOP]), int(stats[k, cv2.CC_STAT_HEIGHT])
    row, ends = _edge_row(d, hi, top + 0.4 * bh, top + bh)
    if row is not None and row < top + bh - 3:  # a band merged with the pile: its top edge
        sc.platform_found, sc.platform_ends_px = True, ends
        return int(row)
    if top + bh >= d.shape[0]:
        sc.warnings.append(
            "platform not visible (the pile reaches the bottom border): the height is a lower bound "
            "and the flanks are measured on the visible part"
        )
    return top + bh


def analyse(gray: np.ndarray, *, platform_row: int | None = None) -> Scene:
    """Find background, tilt, platform, pile and other objects in a smoothed grayscale image."""
    sc = _analyse(gray, platform_row, full_warp=False)
    return sc if sc is not None else _analyse(gray, platform_row, full_warp=True)


def _level(sc: Scene, d: np.ndarray, thr_low: float, hi: float, full_warp: bool):
    """The tilt, found on a half-size mask (a slope does not depend on the scale), and the levelled frame:
    (d levelled, the rotation matrix, rows skipped by warp_live). Sets sc.tilt_deg and its warnings."""
    H, W = d.shape
    M = _IDENT.copy()
    skipped = False
    small = cv2.morphologyEx(
        _beyond(d[::2, ::2], thr_low, "half").view(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)
    )
    tilt, length, a, b, x0 = _tilt(small > 0, _grey_edges(d[::2, ::2], small > 0, hi))
    length *= 2
    if length > 0:  # half-size px -> full-size px, then sub-pixel edge rows
        fine = _refine_tilt(d, a, 2 * b + 0.5, 2 * x0, 2 * x0 + length)
        tilt = fine if fine is not None and abs(fine - tilt) < 0.5 else tilt
    if length < 0.1 * W:  # no horizontal edge (a pile-coloured band as wide as the pile, to the border)
        vt, vlen = _tilt_vertical(small > 0)
        if 2 * vlen >= 0.08 * H:
            tilt, length = vt, 0.1 * W
            sc.warnings.append("platform levelled by its vertical sides (no horizontal edge seen)")
    if length < 0.1 * W:
        tilt = 0.0
        sc.warnings.append("no straight platform or base edge found; image not levelled")
    sc.tilt_deg = float(tilt)
    if abs(tilt) > 0.02:
        M = cv2.getRotationMatrix2D((W / 2, H / 2), tilt, 1.0)
        if full_warp:
            d = cv2.warpAffine(d, M, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        else:  # rows left 0 are within +-thr_low in the full warp: below every threshold used here
            d, skipped = warp_live(d, M, thr_low), True
    return d, M, skipped


def _other_objects(
    sc: Scene, stats: np.ndarray, k: int, standing: np.ndarray, d: np.ndarray, platform_row: int
):
    """Every blob but the pile (label k), classified (funnel, ruler, second pile, stray grain …), and the
    shadow: foreground of the other polarity, or of low contrast, touching the pile's surroundings; their
    warnings (a second pile is fatal)."""
    st = stats.tolist()
    areas = stats[1:, cv2.CC_STAT_AREA]
    box = tuple(int(v) for v in stats[k, :4])
    kept = []  # boxes of the objects found so far that are not stray grains
    for j in (1 + np.argsort(-stats[1:, cv2.CC_STAT_AREA], kind="stable")).tolist():  # large first
        x, y, w, h, a = st[j]
        if j == k or a < 12:
            continue
        if any(
            ox - 3 <= x and x + w <= ox + ow + 3 and oy - 3 <= y and y + h <= oy + oh + 3
            for ox, oy, ow, oh in kept
        ):
            continue  # a piece of an object already found (a ruler's marks)
        kind = _classify(st[j], box, areas[k - 1], bool(standing[j - 1]))
        sc.objects.append(SceneObject(kind, (x, y, w, h), a))
        if kind != "stray grain":
            kept.append((x, y, w, h))
    # shadow: foreground of the other polarity, or of low contrast, touching the pile's surroundings
    dp = d[:platform_row]
    other = (np.less if sc.bright else np.greater)(
        dp,
        (-0.3 if sc.bright else 0.3) * sc.contrast,
        out=_scratch("other", sc.pile.shape, bool)[: dp.shape[0]],
    )
    n_other = np.count_nonzero(other)
    if n_other > 0.05 * areas[k - 1]:
        ox, oy, ow, oh = cv2.boundingRect(other.view(np.uint8))
        sc.objects.append(SceneObject("shadow", (ox, oy, ow, oh), int(n_other)))
    kinds = [o.kind for o in sc.objects]
    if "second pile" in kinds:
        sc.fatal = "two piles: a second pile-sized blob stands on the platform; crop the image to one pile"
    for kind in ("funnel", "ruler", "shadow", "object"):
        if kind in kinds:
            sc.warnings.append(f"{kind} found beside the pile and left out")
    if "stray grain" in kinds:
        sc.warnings.append(f"{kinds.count('stray grain')} stray grain(s) left out")


def _analyse(gray: np.ndarray, platform_row: int | None, full_warp: bool) -> Scene | None:
    """analyse(); full_warp=False levels only the rows that can hold foreground (above thr_low) and
    returns None when the pile's contrast turns out so low that a skipped row might matter."""
    sc = Scene()
    H, W = gray.shape
    g = _scratch("frame", (H, W), np.float32)
    if gray.dtype == np.uint8:  # the background samples read the same values; one pass converts and subtracts
        bg, noise = background(gray)
        d = cv2.subtract(gray, bg, dst=g, dtype=cv2.CV_32F)
    else:
        g[...] = gray
        bg, noise = background(g)
        d = g
        d -= bg  # in place: one full-frame array less
    hi = float(np.percentile(np.abs(d[::4, ::4]), 99.5))
    if hi < 10:
        sc.fatal = "no pile found: the image is blank (no contrast)"
        return sc
    thr_low = max(5.0 * noise, 0.15 * hi, 6.0)
    M = _IDENT.copy()
    skipped = False  # rows of the level frame left 0 by warp_live
    if platform_row is None:
        d, M, skipped = _level(sc, d, thr_low, hi, full_warp)
    fg = _beyond(d, thr_low, "fg")
    sc.level_matrix = M
    # platform
    ends = None
    if platform_row is None:
        top, ends = _band_edge(fg)
        run_top = top
        if top is None:
            top, ends, run_top = _band(fg)
        if top is not None:
            sc.platform_found, platform_row = True, _half_level_top(d, top, ends, run_top)
            sc.platform_ends_px = ends
    # pile polarity and contrast: the foreground above the platform (or all of it)
    lim = platform_row if platform_row is not None else H
    above = fg[:lim]
    vals = d[:lim:3, ::3][above[::3, ::3]]
    if vals.size < 6:
        sc.fatal = "no pile found: nothing stands out from the background above the platform"
        return sc
    sc.bright = bool(np.median(vals) > 0)
    sign = 1.0 if sc.bright else -1.0  # s = sign * d: the pile's contrast is positive
    sc.contrast = float(np.percentile(sign * vals, 75))
    if skipped and not 0.3 * sc.contrast >= thr_low:
        return None  # the pile and shadow thresholds (0.5, 0.3 x contrast) are below the skipped rows' bound
    # s > 0.5 contrast, without forming s: -d > t is d < -t exactly
    pile_m = (np.greater if sc.bright else np.less)(
        d, (0.5 if sc.bright else -0.5) * sc.contrast, out=_scratch("mask", (H, W), bool)
    ).view(np.uint8)
    if platform_row is None:  # no band seen: under the largest blob
        platform_row = _platform_under_blob(sc, pile_m, d, hi)
        if platform_row is None:
            return sc
    sc.platform_row = float(platform_row)
    pile_m[int(platform_row) :] = 0
    n, lab, stats, (bx, by) = components(pile_m)
    if n <= 1:
        sc.fatal = "no pile found above the platform row"
        return sc
    bottoms = stats[1:, cv2.CC_STAT_TOP] + stats[1:, cv2.CC_STAT_HEIGHT]
    areas = stats[1:, cv2.CC_STAT_AREA]
    standing = bottoms >= platform_row - 3
    cand = np.flatnonzero(standing) if standing.any() else np.arange(n - 1)
    k = 1 + int(cand[np.argmax(areas[cand])])
    if areas[k - 1] < 50:
        sc.fatal = "no pile found: the largest blob has fewer than 50 px"
        return sc
    sc.pile = np.zeros((H, W), bool)
    sc.pile[by : by + lab.shape[0], bx : bx + lab.shape[1]] = lab == k
    row = sc.pile[int(platform_row) - 1]
    cols = np.flatnonzero(row)
    if cols.size:
        sc.base_ends_px = (float(cols[0]), float(cols[-1]))
    _other_objects(sc, stats, k, standing, d, int(platform_row))
    return sc
