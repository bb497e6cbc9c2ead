"""Synthetic side images of a granular pile with known flank angles, for tests and benchmarks.

The profile is two straight flanks joined by a circular cap fillet, each ending in a concave
circular run-out at the toe, cut at the platform edges (fixed-base test). On top come grain-scale
roughness, uneven lighting, blur, noise, a small camera tilt and either polarity.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass
class PileTruth:
    """Ground truth of one synthetic image (pixels, level frame before the camera tilt)."""

    left_deg: float
    right_deg: float
    base_width_px: float
    height_px: float
    platform_row: int
    tilt_deg: float
    bright: bool
    platform_bar: bool


def _toe(x, x0, alpha, rt, side):
    """Outline of a straight flank through (x0, 0) at angle alpha with a concave toe fillet of radius rt."""
    t = np.tan(alpha)
    d = side * (x - x0)  # distance inward from where the straight flank meets the ground
    h = np.maximum(d, 0.0) * t
    half = np.tan(alpha / 2)
    xg = -rt * half  # fillet tangent point on the ground, relative to x0 (outward is negative)
    inside = (d >= xg) & (d <= xg + rt * np.sin(alpha))
    h[inside] = rt - np.sqrt(np.maximum(rt**2 - (d[inside] - xg) ** 2, 0.0))
    h[d < xg] = 0.0
    return h


def pile_profile(x, *, left_deg, right_deg, x_left, x_right, cap_r, toe_r, toe_in=0.85):
    """Height above the platform at columns x; the platform spans [x_left, x_right]."""
    aL, aR = np.radians(left_deg), np.radians(right_deg)
    # straight flanks meet the ground at x0 so that the run-out reaches (nearly) the platform edge
    x0L = x_left + toe_in * toe_r * np.tan(aL / 2)
    x0R = x_right - toe_in * toe_r * np.tan(aR / 2)
    hL = _toe(x, x0L, aL, toe_r, +1)
    hR = _toe(x, x0R, aR, toe_r, -1)
    h = np.minimum(hL, hR)
    # cap fillet: circle of radius cap_r tangent to both straight flanks
    xa = (x0L * np.tan(aL) + x0R * np.tan(aR)) / (np.tan(aL) + np.tan(aR))
    ya = (xa - x0L) * np.tan(aL)
    phi = np.pi - aL - aR
    dist = cap_r / np.sin(phi / 2)
    bis = np.pi / 2 + (aL - aR) / 2  # direction of the downward bisector is -(cos bis, sin bis)
    cx, cy = xa - dist * np.cos(bis), ya - dist * np.sin(bis)
    t = cap_r / np.tan(phi / 2)
    x1, x2 = xa - t * np.cos(aL), xa + t * np.cos(aR)
    on_cap = (x >= x1) & (x <= x2)
    h[on_cap] = cy + np.sqrt(np.maximum(cap_r**2 - (x[on_cap] - cx) ** 2, 0.0))
    h[(x < x_left) | (x > x_right)] = 0.0
    return h


def roughness(rng, n, ss, grain_px, amp_px):
    """Grain-scale roughness in px on n sub-columns (ss per pixel): smoothed noise plus protruding grains."""
    k = max(int(grain_px * ss), 1)
    r = rng.normal(size=n + 2 * k)
    r = np.convolve(r, np.ones(k), mode="same")[k:-k]
    r *= amp_px / (r.std() + 1e-12)
    bumps = np.zeros(n)
    for c in rng.integers(0, n, size=int(n / (ss * grain_px * 3))):
        w = rng.uniform(0.3, 0.6) * grain_px  # grain radius in px
        xs = np.arange(max(c - int(w * ss), 0), min(c + int(w * ss) + 1, n))
        bumps[xs] = np.maximum(bumps[xs], np.sqrt(np.maximum(w**2 - ((xs - c) / ss) ** 2, 0)))
    return r + bumps


def make_pile(
    seed=0,
    *,
    left_deg=None,
    right_deg=None,
    size=(1400, 800),
    bright=None,
    tilt_deg=None,
    platform_bar=None,
    noise=None,
    blur=None,
    lighting=None,
    roughness_px=None,
    cap_frac=None,
    toe_frac=None,
):
    """Return (uint8 grayscale image, PileTruth); every unset parameter is drawn from `seed`."""
    rng = np.random.default_rng(seed)
    W, H = size
    aL = left_deg if left_deg is not None else rng.uniform(25, 55)
    aR = right_deg if right_deg is not None else float(np.clip(aL + rng.uniform(-6, 6), 25, 55))
    bright = bool(rng.integers(2)) if bright is None else bright
    tilt = rng.uniform(-2.0, 2.0) if tilt_deg is None else tilt_deg
    bar = bool(rng.random() < 0.7) if platform_bar is None else platform_bar
    noise = rng.uniform(2, 8) if noise is None else noise
    blur = rng.uniform(0.7, 2.0) if blur is None else blur
    lighting = rng.uniform(0.0, 0.25) if lighting is None else lighting
    rough = rng.uniform(0.5, 2.0) if roughness_px is None else roughness_px
    cap_frac = rng.uniform(0.03, 0.08) if cap_frac is None else cap_frac
    toe_frac = rng.uniform(0.05, 0.15) if toe_frac is None else toe_frac

    # platform width so that the pile height fits the frame
    max_h = 0.62 * H
    cot = 1 / np.tan(np.radians(aL)) + 1 / np.tan(np.radians(aR))
    wp = min(rng.uniform(0.5, 0.68) * W, max_h * cot)
    xc = W / 2 + rng.uniform(-0.05, 0.05) * W
    xl, xr = xc - wp / 2, xc + wp / 2
    base_row = int(H * 0.84)  # platform surface row in the level frame

    ss = 4  # vertical anti-aliasing by supersampling columns
    x = (np.arange(W * ss) + 0.5) / ss - 0.5
    h = pile_profile(
        x, left_deg=aL, right_deg=aR, x_left=xl, x_right=xr, cap_r=cap_frac * wp, toe_r=toe_frac * wp
    )
    rough_v = roughness(rng, W * ss, ss, rng.uniform(3, 8), rough)
    h = np.where(h > 0, np.maximum(h + rough_v * np.minimum(h / 3, 1), 0), 0)
    rows = np.arange(H)[:, None] + 0.5
    cover = np.clip(h[None, :] - (base_row - rows) + 0.5, 0, 1) * (rows < base_row)
    cover = cover.reshape(H, W, ss).mean(axis=2)
    snow = cover.astype(np.float32)
    if bar:
        thick = int(rng.uniform(15, 40))
        xs = (np.arange(W) >= xl) & (np.arange(W) <= xr)
        snow[base_row : base_row + thick, xs] = 0.85

    fg, bg = (
        (rng.uniform(190, 235), rng.uniform(20, 60))
        if bright
        else (rng.uniform(25, 70), rng.uniform(180, 230))
    )
    img = bg + (fg - bg) * snow
    yy, xx = np.mgrid[0:H, 0:W]
    gx, gy = rng.uniform(-1, 1, size=2)
    shade = (
        1
        + lighting * (gx * (xx / W - 0.5) + gy * (yy / H - 0.5))
        - 0.5 * lighting * ((xx / W - 0.5) ** 2 + (yy / H - 0.5) ** 2)
    )
    img = img * shade
    M = cv2.getRotationMatrix2D((W / 2, H / 2), tilt, 1.0)
    img = cv2.warpAffine(
        img.astype(np.float32), M, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )
    img = cv2.GaussianBlur(img, (0, 0), blur)
    img = img + rng.normal(0, noise, size=img.shape)
    img = np.clip(img, 0, 255).astype(np.uint8)
    hmax = float(h.max())
    return img, PileTruth(float(aL), float(aR), float(wp), hmax, base_row, float(tilt), bright, bar)


def make_silhouette(left_deg, right_deg, *, size=(1400, 800), platform_bar=True, seed=0):
    """Binary DEM-like silhouette (pile 255 on 0), level, with an optional white platform bar."""
    img, truth = make_pile(
        seed,
        left_deg=left_deg,
        right_deg=right_deg,
        size=size,
        bright=True,
        tilt_deg=0.0,
        platform_bar=platform_bar,
        noise=0.0,
        blur=0.3,
        lighting=0.0,
    )
    return np.where(img > 128, 255, 0).astype(np.uint8), truth
