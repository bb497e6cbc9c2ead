"""Photo-like test images with known flank angles, made three independent ways (benchmark and tests).

- `analytic_photo`: the straight-flank profile of calib.datasets.synthpile (circular cap and toe) on a
  platform band of any brightness (edge-on plate, possibly reaching the bottom border), with tilt up to
  3 deg, a keystone perspective, vignetting and JPEG; also frustums (cut flat) and twin-peaked piles.
- `grain_photo`: a perspective render of sphere coordinates (a grain cone of known angle, or a recorded
  DEM pile) with shaded grains, a plate, vignetting and JPEG; the truth is the envelope of the projected
  spheres (no image) measured by a straight line.
- `clutter_photo`: a different profile (soft minimum of two lines, soft toe) with a funnel, a ruler,
  stray grains and a cast shadow.
Each returns (uint8 image, dict truth) with `left_deg`, `right_deg` (angles in the image's own level
frame, after the perspective), `shape` and the parameters drawn.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from calib.datasets.synthpile import pile_profile, roughness


def _keystone(W, H, rng, strength):
    """A mild homography (camera pitched / yawed): corners moved by up to `strength` of the size."""
    src = np.float32([[0, 0], [W, 0], [W, H], [0, H]])
    dx = strength * W * rng.uniform(-1, 1)
    dy = strength * H * rng.uniform(-1, 1)
    dst = np.float32([[dx, dy], [W - dx, -dy], [W + dx, H + dy], [-dx, H - dy]])
    return cv2.getPerspectiveTransform(src, dst)


def _map(P, pts):
    p = np.c_[pts, np.ones(len(pts))] @ P.T
    return p[:, :2] / p[:, 2:3]


def _angle_after(P, p0, p1, q0, q1):
    """Angle (deg) of line p0->p1 against the platform line q0->q1, both mapped by the homography P."""
    a, b = _map(P, np.array([p0, p1], float))
    c, d = _map(P, np.array([q0, q1], float))
    ang = lambda u: math.atan2(-(u[1]), u[0])  # noqa: E731  image y points down
    t = math.degrees(ang(b - a) - ang(d - c))
    t = (t + 180) % 360 - 180
    return abs(t) if abs(t) <= 90 else 180 - abs(t)


def _finish(img, rng, *, vignetting, noise, blur, jpeg):
    """Vignetting (radial darkening), blur, noise, JPEG round trip."""
    H, W = img.shape
    yy, xx = np.mgrid[0:H, 0:W]
    rr = ((xx - W / 2) ** 2 + (yy - H / 2) ** 2) / ((W / 2) ** 2 + (H / 2) ** 2)
    img = img * (1 - vignetting * rr)
    img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), blur)
    img = img + rng.normal(0, noise, size=img.shape)
    img = np.clip(img, 0, 255).astype(np.uint8)
    if jpeg:
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg)])
        img = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
    return img


def _band_level(rng, fg, bg):
    """A platform band brightness anywhere between and around the pile's and the background's."""
    return float(np.clip(bg + rng.choice([0.45, 0.6, 1.0, -0.35]) * (fg - bg) + rng.uniform(-10, 10), 5, 250))


def analytic_photo(seed=0, *, shape="cone", size=(1400, 800), bright=None, max_tilt=3.0, perspective=0.01):
    """Straight-flank pile on an edge-on platform band; shape cone | frustum | irregular."""
    rng = np.random.default_rng(seed)
    W, H = size
    aL = rng.uniform(22, 50)
    aR = float(np.clip(aL + rng.uniform(-6, 6), 20, 52))
    bright = bool(rng.integers(2)) if bright is None else bright
    tilt = rng.uniform(-max_tilt, max_tilt)
    max_h = 0.55 * H
    cot = 1 / math.tan(math.radians(aL)) + 1 / math.tan(math.radians(aR))
    wp = min(rng.uniform(0.5, 0.66) * W, max_h * cot)
    xc = W / 2 + rng.uniform(-0.04, 0.04) * W
    xl, xr = xc - wp / 2, xc + wp / 2
    base = int(H * rng.uniform(0.72, 0.8))
    ss = 4
    x = (np.arange(W * ss) + 0.5) / ss - 0.5
    cap, toe = rng.uniform(0.02, 0.06) * wp, rng.uniform(0.04, 0.1) * wp
    h = pile_profile(x, left_deg=aL, right_deg=aR, x_left=xl, x_right=xr, cap_r=cap, toe_r=toe)
    if shape == "frustum":
        h = np.minimum(h, rng.uniform(0.45, 0.65) * h.max())
    elif shape == "irregular":  # twin peaks: a lower pile on one side, the main one beside it
        split = rng.uniform(0.5, 0.6) * wp
        if rng.random() < 0.5:  # secondary on the left: its left flank is the pile's left flank
            h2 = pile_profile(
                x, left_deg=aL, right_deg=aR, x_left=xl, x_right=xl + split, cap_r=cap, toe_r=toe
            )
            h1 = pile_profile(
                x, left_deg=aL, right_deg=aR, x_left=xl + 0.3 * wp, x_right=xr, cap_r=cap, toe_r=toe
            )
        else:
            h2 = pile_profile(
                x, left_deg=aL, right_deg=aR, x_left=xr - split, x_right=xr, cap_r=cap, toe_r=toe
            )
            h1 = pile_profile(
                x, left_deg=aL, right_deg=aR, x_left=xl, x_right=xr - 0.3 * wp, cap_r=cap, toe_r=toe
            )
        h = np.maximum(h1, h2)
    rough = roughness(rng, W * ss, ss, rng.uniform(3, 7), rng.uniform(0.4, 1.5))
    h = np.where(h > 0, np.maximum(h + rough * np.minimum(h / 3, 1), 0), 0)
    rows = np.arange(H)[:, None] + 0.5
    cover = (np.clip(h[None, :] - (base - rows) + 0.5, 0, 1) * (rows < base)).reshape(H, W, ss).mean(axis=2)
    fg, bg = (
        (rng.uniform(185, 235), rng.uniform(15, 70))
        if bright
        else (rng.uniform(20, 75), rng.uniform(170, 235))
    )
    img = bg + (fg - bg) * cover
    # the platform band: an edge-on plate, as wide as the pile base or wider, maybe to the bottom border
    wide = rng.random() < 0.5
    bl, br = (xl - rng.uniform(0.05, 0.15) * W, xr + rng.uniform(0.05, 0.15) * W) if wide else (xl, xr)
    bl, br = max(bl, 0), min(br, W - 1)
    bottom = H if rng.random() < 0.5 else base + int(rng.uniform(20, 60))
    lvl = _band_level(rng, fg, bg)
    cols = (np.arange(W) >= bl) & (np.arange(W) <= br)
    img[base:bottom, cols] = lvl
    yy, xx = np.mgrid[0:H, 0:W]
    lighting = rng.uniform(0, 0.2)
    gx, gy = rng.uniform(-1, 1, 2)
    img = img * (1 + lighting * (gx * (xx / W - 0.5) + gy * (yy / H - 0.5)))
    M = cv2.getRotationMatrix2D((W / 2, H / 2), tilt, 1.0)
    P = np.vstack([M, [0, 0, 1]])
    persp = rng.random() < 0.6
    if persp:
        P = _keystone(W, H, rng, perspective) @ P
    img = cv2.warpPerspective(
        img.astype(np.float32), P, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )
    img = _finish(
        img,
        rng,
        vignetting=rng.uniform(0, 0.35),
        noise=rng.uniform(2, 6),
        blur=rng.uniform(0.7, 1.8),
        jpeg=int(rng.uniform(60, 95)) if rng.random() < 0.6 else 0,
    )
    q0, q1 = (0, base), (W, base)
    tl, tr = math.tan(math.radians(aL)), math.tan(math.radians(aR))
    left = _angle_after(P, (xl, base), (xl + 100, base - 100 * tl), q0, q1)
    right = _angle_after(P, (xr, base), (xr - 100, base - 100 * tr), q0, q1)
    return img, dict(
        family="analytic",
        shape=shape,
        left_deg=left,
        right_deg=right,
        bright=bright,
        tilt_deg=tilt,
        band_level=lvl,
        band_wide=bool(wide),
        band_to_bottom=bool(bottom == H),
        perspective=persp,
    )


def _soft_profile(x, aL, aR, xl, xr, cap_w, toe_w, plateau=None):
    """A second profile family: soft minimum of two lines (smooth cap), softplus toe; known slopes."""
    tl, tr = math.tan(math.radians(aL)), math.tan(math.radians(aR))
    a = tl * (x - xl)
    b = tr * (xr - x)
    k = cap_w
    h = -k * np.logaddexp(-a / k, -b / k)
    if plateau is not None:
        h = -k * np.logaddexp(-h / k, -plateau / k)
    h = np.clip(toe_w * np.logaddexp(0, h / toe_w) - toe_w * math.log(2), 0, None)  # softplus: a rounded toe
    h[(x < xl - 3 * toe_w) | (x > xr + 3 * toe_w)] = 0
    return h


def clutter_photo(
    seed=0, *, size=(1400, 800), objects=("funnel", "ruler", "grains", "shadow"), shape="cone", max_tilt=3.0
):
    """Soft-profile pile on a bar, with a funnel, a ruler, stray grains and a cast shadow."""
    rng = np.random.default_rng(10_000 + seed)
    W, H = size
    aL = rng.uniform(24, 50)
    aR = float(np.clip(aL + rng.uniform(-5, 5), 22, 52))
    bright = bool(rng.integers(2))
    tilt = rng.uniform(-max_tilt, max_tilt)
    base = int(H * 0.78)
    cot = 1 / math.tan(math.radians(aL)) + 1 / math.tan(math.radians(aR))
    wp = min(rng.uniform(0.45, 0.58) * W, 0.5 * H * cot)
    xc = W / 2 + rng.uniform(-0.03, 0.03) * W
    xl, xr = xc - wp / 2, xc + wp / 2
    ss = 4
    x = (np.arange(W * ss) + 0.5) / ss - 0.5
    plateau = None
    apex_h = wp / cot
    if shape == "frustum":
        plateau = rng.uniform(0.45, 0.65) * apex_h
    h = _soft_profile(x, aL, aR, xl, xr, rng.uniform(0.01, 0.03) * wp, rng.uniform(2, 6), plateau)
    # roughness: sum of random sinusoids of grain-scale wavelengths
    rough = sum(
        rng.uniform(0.2, 0.6) * np.sin(2 * np.pi * x / rng.uniform(4, 20) + rng.uniform(0, 6.3))
        for _ in range(6)
    )
    h = np.where(h > 0.5, np.maximum(h + rough, 0), 0)
    rows = np.arange(H)[:, None] + 0.5
    cover = (np.clip(h[None, :] - (base - rows) + 0.5, 0, 1) * (rows < base)).reshape(H, W, ss).mean(axis=2)
    fg, bg = (
        (rng.uniform(190, 235), rng.uniform(20, 60))
        if bright
        else (rng.uniform(25, 70), rng.uniform(175, 230))
    )
    img = bg + (fg - bg) * cover
    top = base - float(h.max())
    yy, xx = np.mgrid[0:H, 0:W]
    if "shadow" in objects:  # a soft cast shadow on the back wall, beside the pile, 30 % contrast
        sx = rng.choice([-1, 1]) * rng.uniform(0.06, 0.12) * W
        sh = np.interp(xx - sx, np.arange(W), np.clip(h.reshape(W, ss).mean(axis=1) * 0.9, 0, None))
        mask_s = ((base - yy) < sh) & (yy < base) & (cover < 0.5)
        shade = cv2.GaussianBlur(mask_s.astype(np.float32), (0, 0), 6)
        img = img - 0.3 * abs(fg - bg) * shade  # darker than the background, in either polarity
    bar_lvl = _band_level(rng, fg, bg)
    bl, br = max(xl - rng.uniform(0.05, 0.12) * W, 0), min(xr + rng.uniform(0.05, 0.12) * W, W - 1)
    thick = int(rng.uniform(18, 45))
    img[base : base + thick, int(bl) : int(br)] = bar_lvl
    if "funnel" in objects:  # a trapezoid above the apex, touching the top border
        gap = rng.uniform(25, 60)
        fb = int(top - gap)
        if fb > 30:
            w_out, w_top = rng.uniform(20, 40), rng.uniform(120, 220)
            pts = np.array([[xc - w_top, 0], [xc + w_top, 0], [xc + w_out, fb], [xc - w_out, fb]], np.int32)
            cv2.fillPoly(img, [pts], float(rng.uniform(90, 160)))
    if "ruler" in objects:  # a vertical ruler standing on the bar, beside the pile
        side = rng.choice([-1, 1])
        rx = int((xl - rng.uniform(40, 70)) if side < 0 else (xr + rng.uniform(20, 50)))
        rx = int(np.clip(rx, 5, W - 30))
        rh = int(rng.uniform(0.35, 0.6) * H)
        img[base - rh : base, rx : rx + 18] = fg * 0.9 + bg * 0.1
        for t in range(base - rh, base, 10):
            img[t : t + 2, rx : rx + (9 if (t // 10) % 5 else 16)] = bg
    if "grains" in objects:  # stray grains on the background and on the bar
        for _ in range(int(rng.integers(2, 6))):
            gx_ = rng.uniform(0.05, 0.95) * W
            gy_ = rng.uniform(0.1, 0.7) * H if rng.random() < 0.6 else base - 3
            if abs(gx_ - xc) < wp / 2 + 30 and gy_ > top - 20:
                continue
            cv2.circle(img, (int(gx_), int(gy_)), int(rng.uniform(2, 5)), float(fg), -1, cv2.LINE_AA)
    M = cv2.getRotationMatrix2D((W / 2, H / 2), tilt, 1.0)
    img = cv2.warpAffine(
        img.astype(np.float32), M, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )
    img = _finish(
        img,
        rng,
        vignetting=rng.uniform(0, 0.3),
        noise=rng.uniform(2, 6),
        blur=rng.uniform(0.7, 1.5),
        jpeg=int(rng.uniform(60, 95)) if rng.random() < 0.6 else 0,
    )
    return img, dict(
        family="clutter",
        shape=shape,
        left_deg=float(aL),
        right_deg=float(aR),
        bright=bright,
        tilt_deg=tilt,
        objects=list(objects),
    )


def grain_photo(grains, r_plat, *, seed=0, size=(1400, 800), distance=12.0, bright=None, max_tilt=3.0):
    """Perspective render of spheres (camera at `distance` platform radii along -y, at 40 % of the height).

    Shaded grains (Lambert term of a random light, per-grain albedo), a plate band under the pile,
    vignetting, JPEG. Truth: straight lines through 20-80 % of the height of the exact envelope of the
    projected discs (computed from the coordinates, no image), per flank.
    """
    rng = np.random.default_rng(20_000 + seed)
    W, H = size
    bright = bool(rng.integers(2)) if bright is None else bright
    xyz, R = grains.xyz, grains.radius
    top = float(np.max(xyz[:, 2] + R))
    D = distance * r_plat
    zc = 0.4 * top
    depth = D + xyz[:, 1]
    half_w = 1.25 * r_plat
    f = min(0.46 * W * D / half_w, 0.6 * H * D / top)  # px per m, times the distance: the pile fits the frame
    u = W / 2 + f * xyz[:, 0] / depth
    v0 = 0.74 * H  # row of z = 0 on the axis
    v = v0 - f * (xyz[:, 2] - zc) / depth - f * zc / D
    rp = f * R / depth
    fg, bg = (
        (rng.uniform(185, 235), rng.uniform(15, 70))
        if bright
        else (rng.uniform(25, 80), rng.uniform(170, 235))
    )
    img = np.full((H, W), bg, np.float32)
    yy, xx = np.mgrid[0:H, 0:W]
    gx, gy = rng.uniform(-1, 1, 2)
    img *= (1 + 0.15 * (gx * (xx / W - 0.5) + gy * (yy / H - 0.5))).astype(np.float32)
    # the plate: edge-on band from z = 0 down, as wide as the platform
    row0 = v0 - f * (0 - zc) / D - f * zc / D
    pl, pr = W / 2 - f * r_plat / D, W / 2 + f * r_plat / D
    lvl = _band_level(rng, fg, bg)
    img[int(round(row0)) : int(round(row0 + rng.uniform(20, 60))), int(round(pl)) : int(round(pr))] = lvl
    order = np.argsort(-depth)  # far to near
    light = rng.uniform(0.5, 1.0)
    albedo = rng.uniform(0.85, 1.0, size=len(R))
    sh = 4
    for i in order:
        shade = fg * albedo[i] * (light + (1 - light) * 0.5) if bright else fg / albedo[i]
        cv2.circle(
            img,
            (int(round(u[i] * 2**sh)), int(round(v[i] * 2**sh))),
            int(round(max(rp[i] - 0.5, 0.5) * 2**sh)),
            float(np.clip(shade, 0, 255)),
            -1,
            lineType=cv2.LINE_AA,
            shift=sh,
        )
    # exact envelope of the projected discs (sub-pixel columns)
    cols = np.arange(0, W, 0.5)
    env = np.full(cols.size, np.inf)
    for i in range(len(R)):
        lo, hi = np.searchsorted(cols, [u[i] - rp[i], u[i] + rp[i]])
        c = cols[lo:hi]
        env[lo:hi] = np.minimum(env[lo:hi], v[i] - np.sqrt(np.maximum(rp[i] ** 2 - (c - u[i]) ** 2, 0)))
    hgt = np.where(np.isfinite(env), row0 - env, 0.0)
    hm = hgt.max()
    apex = cols[np.argmax(hgt)]
    truth = []
    for side in (cols <= apex, cols >= apex):
        sel = side & (hgt >= 0.2 * hm) & (hgt <= 0.8 * hm)
        truth.append(math.degrees(math.atan(abs(np.polyfit(cols[sel], hgt[sel], 1)[0]))))
    tilt = rng.uniform(-max_tilt, max_tilt)
    M = cv2.getRotationMatrix2D((W / 2, H / 2), tilt, 1.0)
    img = cv2.warpAffine(img, M, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    img = _finish(
        img,
        rng,
        vignetting=rng.uniform(0, 0.3),
        noise=rng.uniform(2, 5),
        blur=rng.uniform(0.6, 1.2),
        jpeg=int(rng.uniform(65, 95)) if rng.random() < 0.6 else 0,
    )
    return img, dict(
        family="grain render",
        shape="cone",
        left_deg=truth[0],
        right_deg=truth[1],
        bright=bright,
        tilt_deg=tilt,
        band_level=lvl,
    )
