"""Pile photographs made without calib's generators (synthscene, synthpile), with known flank angles.

Two families drawn from scratch, used by tests/measure/test_photo_families.py and bench/bench_photos.py:
- `polygon_photo`: a pile polygon (straight flanks, a small flat apex, a foot that runs out in a shallow
  exponential toe, often to the frame) filled with cv2.fillPoly at 4x and reduced, standing on a
  mid-grey platform band; light gradients on background and band, noise, and a real tilt of the whole
  camera (0 to 10 deg, or none).
- `grain_photo`: a pile of grain discs: a height profile with straight flanks and a long toe, its
  outline made of discs of one grain radius placed along it (a grain-scale rough outline), rendered by
  exact disc coverage in numpy; sometimes a band, sometimes the pile on a dark shelf reaching the bottom
  border; light gradients, tilts 0 to 10 deg.
Each returns (uint8 grey image, truth dict with left_deg, right_deg, tilt_deg, level, toe_to_frame,
platform_row).
The truth angles are the drawn flank slopes against the platform: a rotation of the camera keeps them.
"""

from __future__ import annotations

import math

import cv2
import numpy as np


def _rotate(img: np.ndarray, tilt_deg: float, out_size: tuple[int, int]) -> np.ndarray:
    """The camera rolled by tilt_deg: rotate a larger canvas about its centre and crop the middle."""
    H, W = img.shape
    M = cv2.getRotationMatrix2D((W / 2, H / 2), -tilt_deg, 1.0)
    r = cv2.warpAffine(img, M, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    w, h = out_size
    y0, x0 = (H - h) // 2, (W - w) // 2
    return r[y0 : y0 + h, x0 : x0 + w]


def _straight_in_frame(pts, canvas, tilt_deg, out_size, margin=3.0) -> bool:
    """Whether the canvas points (the ends of the straight flanks) lie inside the cropped, rotated frame."""
    CW, CH = canvas
    M = cv2.getRotationMatrix2D((CW / 2, CH / 2), -tilt_deg, 1.0)
    p = np.c_[np.asarray(pts, float), np.ones(len(pts))] @ M.T
    w, h = out_size
    x0, y0 = (CW - w) // 2, (CH - h) // 2
    x, y = p[:, 0] - x0, p[:, 1] - y0
    return bool(np.all((x > margin) & (x < w - 1 - margin) & (y > margin) & (y < h - 1 - margin)))


def _fit_height(apex_h, W, aL, aR, toe_frac, flat_w, room=0.8):
    """The apex height capped so that both straight flanks and the flat top span at most room x W."""
    cot = 1 / math.tan(math.radians(aL)) + 1 / math.tan(math.radians(aR))
    return min(apex_h, (room * W - flat_w) / ((1 - toe_frac) * cot))


def _toe_points(xc, base, apex_h, aL, aR, toe_frac, flat_w):
    """Canvas points where each straight flank meets its toe."""
    ht = toe_frac * apex_h
    dl = (apex_h - ht) / math.tan(math.radians(aL))
    dr = (apex_h - ht) / math.tan(math.radians(aR))
    return [(xc - flat_w / 2 - dl, base - ht), (xc + flat_w / 2 + dr, base - ht)]


def _finish(img: np.ndarray, rng, noise: float, blur: float) -> np.ndarray:
    img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), blur)
    img = img + rng.normal(0, noise, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def _profile(x, xc, apex_h, aL, aR, toe_frac, flat_w):
    """Heights of straight flanks meeting at a flat apex of width flat_w, each with an exponential toe.

    Below toe_frac of the height a flank leaves its line tangentially: h = h_t exp(-d / L) with
    L = h_t / tan(angle), so the foot runs out shallowly (a long way at a steep angle)."""
    h = np.zeros_like(x)
    for side, a in (("left", aL), ("right", aR)):
        t = math.tan(math.radians(a))
        d = (xc - flat_w / 2 - x) if side == "left" else (x - xc - flat_w / 2)
        ht = toe_frac * apex_h
        d_t = (apex_h - ht) / t  # distance from the apex edge to where the toe starts
        line = apex_h - t * np.maximum(d, 0)
        toe = ht * np.exp(-(d - d_t) * t / ht)
        hs = np.where(d <= d_t, line, toe)
        mask = (x < xc) if side == "left" else (x >= xc)
        h = np.where(mask, hs, h)
    return h


def polygon_photo(seed: int = 0, *, tilt_deg: float | None = None, size=(1200, 800)):
    """A polygon pile on a mid-grey band, light gradients, tilt; see the module docstring."""
    rng = np.random.default_rng(7_000 + seed)
    W, H = size
    tilt = float(rng.uniform(-10, 10)) if tilt_deg is None else float(tilt_deg)
    pad = int(0.25 * max(W, H))
    CW, CH = W + 2 * pad, H + 2 * pad
    ss = 4
    aL, aR = rng.uniform(24, 44), rng.uniform(24, 44)
    apex_h = rng.uniform(0.32, 0.42) * H
    base = pad + int(rng.uniform(0.66, 0.74) * H)
    xc = CW / 2 + rng.uniform(-0.04, 0.04) * W
    toe_frac = rng.uniform(0.06, 0.12)
    to_frame = rng.random() < 0.6
    flat_w = rng.uniform(0.0, 0.02) * W
    apex_h = _fit_height(apex_h, W, aL, aR, toe_frac, flat_w)
    x = np.linspace(0, CW, CW * 2)
    h = _profile(x, xc, apex_h, aL, aR, toe_frac, flat_w)
    straight = _straight_in_frame(
        _toe_points(xc, base, apex_h, aL, aR, toe_frac, flat_w), (CW, CH), tilt, size
    )
    cut = 0.3 if to_frame else 2.0  # the toe runs on until this height (px), else stops at 2 px
    keep = h > cut
    poly = np.c_[x[keep], base - h[keep]]
    poly = np.vstack([[poly[0, 0], base + 2], poly, [poly[-1, 0], base + 2]])
    mask = np.zeros((CH * ss, CW * ss), np.uint8)
    cv2.fillPoly(mask, [np.round(poly * ss).astype(np.int32)], 255)
    cover = cv2.resize(mask, (CW, CH), interpolation=cv2.INTER_AREA).astype(np.float32) / 255
    yy, xx = np.mgrid[0:CH, 0:CW].astype(np.float32)
    gx, gy = rng.uniform(-40, 40, 2)
    bg = rng.uniform(175, 215) + gx * (xx / CW - 0.5) + gy * (yy / CH - 0.5)
    dark = rng.random() < 0.7
    pile = (rng.uniform(30, 70) if dark else rng.uniform(235, 250)) + 0.3 * gx * (xx / CW - 0.5)
    band_h = int(rng.uniform(0.06, 0.14) * H)
    band_to_bottom = rng.random() < 0.3
    band = rng.uniform(105, 140) + rng.uniform(-25, 25) * (xx / CW - 0.5)
    img = bg.copy()
    rows = (yy >= base) & ((yy < base + band_h) | band_to_bottom)
    img = np.where(rows, band, img)
    img = img * (1 - cover) + pile * cover
    img = _rotate(img, tilt, (W, H))
    img = _finish(img, rng, rng.uniform(1.5, 4), rng.uniform(0.6, 1.3))
    # the toe reaches the frame when the pile's foot is still above the platform at the crop's edge
    edge_l, edge_r = pad, pad + W - 1
    foot = np.interp([edge_l, edge_r], x, h)
    return img, dict(
        family="polygon",
        left_deg=float(aL),
        right_deg=float(aR),
        tilt_deg=tilt,
        level=tilt == 0,
        toe_to_frame=bool(to_frame and (foot > 0.3).any()),
        straight_in_frame=straight,
        dark=bool(dark),
        height_px=float(apex_h),
        platform_row=base - pad,  # the first band row of a level (tilt 0) photo
    )


def grain_photo(seed: int = 0, *, tilt_deg: float | None = None, size=(1200, 800)):
    """A pile with a grain-scale rough outline (discs of one radius), long toes; see the module docstring."""
    rng = np.random.default_rng(9_000 + seed)
    W, H = size
    tilt = float(rng.uniform(-10, 10)) if tilt_deg is None else float(tilt_deg)
    pad = int(0.25 * max(W, H))
    CW, CH = W + 2 * pad, H + 2 * pad
    aL, aR = rng.uniform(26, 42), rng.uniform(26, 42)
    apex_h = rng.uniform(0.30, 0.40) * H
    base = pad + int(rng.uniform(0.68, 0.76) * H)
    xc = CW / 2 + rng.uniform(-0.04, 0.04) * W
    r = rng.uniform(2.5, 5.0)  # grain radius, px
    toe_frac = rng.uniform(0.05, 0.1)
    apex_h = _fit_height(apex_h, W, aL, aR, toe_frac, 0.0)
    x = np.arange(CW, dtype=float)
    h = _profile(x, xc, apex_h, aL, aR, toe_frac, 0.0)
    straight = _straight_in_frame(_toe_points(xc, base, apex_h, aL, aR, toe_frac, 0.0), (CW, CH), tilt, size)
    # grains: discs centred r below the profile every ~r px, with a random sink of up to one radius
    xs = np.arange(0, CW, r * rng.uniform(0.9, 1.3))
    hs = np.interp(xs, x, h) - r * (1 + rng.uniform(0, 1, xs.size))
    sel = hs > -r
    xs, hs = xs[sel], hs[sel]
    yy, xx = np.mgrid[0:CH, 0:CW].astype(np.float32)
    # a smooth body well inside the outline, then the discs
    body = np.clip((base - np.interp(xx[0], x, np.maximum(h - 2 * r, 0)))[None, :] - yy + 0.5, 0, 1)
    cover = np.where(yy < base, 1 - body, 0).astype(np.float32)
    for cx, ch in zip(xs, hs):
        cy = base - ch
        y0, y1 = int(max(cy - r - 2, 0)), int(min(cy + r + 3, CH))
        x0, x1 = int(max(cx - r - 2, 0)), int(min(cx + r + 3, CW))
        d = np.hypot(xx[y0:y1, x0:x1] - cx, yy[y0:y1, x0:x1] - cy)
        np.maximum(cover[y0:y1, x0:x1], np.clip(r - d + 0.5, 0, 1), out=cover[y0:y1, x0:x1])
    cover[yy >= base] = 0
    gx, gy = rng.uniform(-35, 35, 2)
    bright_pile = rng.random() < 0.5
    if bright_pile:  # snow on a dark backdrop
        bg = rng.uniform(35, 70) + gx * (xx / CW - 0.5) + gy * (yy / CH - 0.5)
        pile = rng.uniform(200, 235) - 0.3 * gy * (yy / CH - 0.5)
    else:
        bg = rng.uniform(185, 220) + gx * (xx / CW - 0.5) + gy * (yy / CH - 0.5)
        pile = rng.uniform(40, 80) + 0.3 * gx * (xx / CW - 0.5)
    kind = rng.choice(["band", "shelf", "none"])
    img = bg.copy()
    if kind == "band":  # mid-grey band
        img = np.where((yy >= base) & (yy < base + int(0.1 * H)), rng.uniform(110, 140), img)
    elif kind == "shelf":  # a platform face to the bottom border, half-way between pile and background
        img = np.where(yy >= base, 0.5 * (bg + pile) + rng.uniform(-10, 10), img)
    img = img * (1 - cover) + pile * cover
    img = _rotate(img, tilt, (W, H))
    img = _finish(img, rng, rng.uniform(1.5, 4), rng.uniform(0.5, 1.0))
    foot = np.interp([pad, pad + W - 1], x, h)
    return img, dict(
        family="grain",
        left_deg=float(aL),
        right_deg=float(aR),
        tilt_deg=tilt,
        level=tilt == 0,
        toe_to_frame=bool((foot > 0.5).any()),
        straight_in_frame=straight,
        platform=str(kind),
        grain_r_px=float(r),
        height_px=float(apex_h),
        platform_row=base - pad,  # the first platform row of a level (tilt 0) photo
    )
