"""Observables of a settled pile: read the dump, sector angles from the grains, silhouette, mass, density."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

N_SECTORS = 8
# OpenCV's anti-aliased filled circle covers about half a pixel more radius than asked (a 6 px disc
# thresholded at half coverage has the area of a 6.5 px one); drawn that much smaller, a grain's
# silhouette has its true size and the image outline lies on the exact one.
AA_DILATION_PX = 0.5


@dataclass
class Grains:
    """Grain centres (m), radii (m) and types of one snapshot."""

    xyz: np.ndarray
    radius: np.ndarray
    type: np.ndarray

    def __len__(self) -> int:
        return len(self.radius)

    def select(self, mask: np.ndarray) -> Grains:
        return Grains(self.xyz[mask], self.radius[mask], self.type[mask])


def read_vtk(path) -> Grains:
    """Read a LIGGGHTS `custom/vtk` dump with pyvista (legacy VTK polydata with point arrays)."""
    import pyvista as pv

    mesh = pv.read(str(path))
    n = mesh.n_points
    if n == 0:
        return Grains(np.zeros((0, 3)), np.zeros(0), np.zeros(0, dtype=int))
    radius = np.asarray(mesh.point_data["radius"], dtype=float)
    types = np.asarray(mesh.point_data["type"]).astype(int)
    return Grains(np.asarray(mesh.points, dtype=float), radius, types)


def save_npz(grains: Grains, path) -> Path:
    np.savez_compressed(path, xyz=grains.xyz, radius=grains.radius, type=grains.type)
    return Path(path)


def load_npz(path) -> Grains:
    with np.load(path) as z:
        return Grains(z["xyz"], z["radius"], z["type"])


def on_platform(grains: Grains, platform_radius: float) -> Grains:
    """Grains resting on the platform (centre above its top, within its rim)."""
    r = np.hypot(grains.xyz[:, 0], grains.xyz[:, 1])
    keep = (grains.type == 1) & (grains.xyz[:, 2] > 0.0) & (r <= platform_radius + grains.radius)
    return grains.select(keep)


def _profile(r: np.ndarray, top: np.ndarray, dr: float, r_max: float) -> tuple[np.ndarray, np.ndarray]:
    """Upper envelope h(r): highest grain top in radial bins of width dr."""
    edges = np.arange(0.0, r_max + dr, dr)
    idx = np.clip(np.digitize(r, edges) - 1, 0, len(edges) - 2)
    h = np.full(len(edges) - 1, np.nan)
    np.fmax.at(h, idx, top)
    centres = 0.5 * (edges[:-1] + edges[1:])
    return centres, h


def projected_outline(
    grains: Grains, theta: float, step: float, half_width: float
) -> tuple[np.ndarray, np.ndarray]:
    """Exact upper outline of the spheres seen side-on, looking perpendicular to azimuth theta.

    Positions u = x cos(theta) + y sin(theta) sampled every `step` over [-half_width, half_width] (and a
    step); h(u) = highest sphere surface over u (0 where no grain is): the envelope through the pile's
    depth that a camera's silhouette shows, computed from the coordinates, with no image.
    """
    n = int(math.ceil(half_width / step))
    us = step * np.arange(-n, n + 1)  # symmetric about the axis: the view from behind samples the same u
    h = np.zeros(us.size)
    if len(grains) == 0:
        return us, h
    u = grains.xyz[:, 0] * math.cos(theta) + grains.xyz[:, 1] * math.sin(theta)
    z, R = grains.xyz[:, 2], grains.radius
    centre = np.rint(u / step).astype(int) + n
    reach = int(math.ceil(float(R.max()) / step)) + 1
    for j in range(-reach, reach + 1):
        col = centre + j
        ok = (col >= 0) & (col < us.size)
        d = us[col[ok]] - u[ok]
        inside = np.abs(d) < R[ok]
        top = z[ok][inside] + np.sqrt(R[ok][inside] ** 2 - d[inside] ** 2)
        np.maximum.at(h, col[ok][inside], top)
    return us, h


@dataclass
class SectorAngles:
    """Flank angle seen from each of several azimuths, from the grain coordinates (the pile's own scatter)."""

    angles_deg: list[float]
    mean_deg: float
    sd_deg: float

    def to_dict(self) -> dict:
        return asdict(self)


def sector_angles(
    grains: Grains, platform_radius: float, n_sectors: int = N_SECTORS, px_per_grain: float = 12.0
) -> SectorAngles:
    """The paper's flank angle on the exact outlines of the pile seen from n/2 directions (n flanks).

    Sector k is the flank at azimuth 2 pi k / n: the right flank of the outline seen perpendicular to
    that azimuth (sector k + n/2 is its left flank). Sectors 0 and n/2 are the flanks of the camera view
    (along y) that `silhouette` renders: they must agree with the image method on that silhouette; the
    other sectors give the pile's scatter around the axis. The outline comes from the sphere coordinates
    alone (calib.repose.measure_outline applies the same angle definition to it, sampled as finely as
    the silhouette's pixels).
    """
    from calib.measure import repose

    if len(grains) == 0 or n_sectors % 2:
        return SectorAngles([math.nan] * n_sectors, math.nan, math.nan)
    d = 2.0 * float(np.median(grains.radius))
    step = d / px_per_grain
    r_max = float(np.max(np.hypot(grains.xyz[:, 0], grains.xyz[:, 1]) + grains.radius))
    half = max(platform_radius, r_max) + 2 * step
    angles = [math.nan] * n_sectors
    for k in range(n_sectors // 2):
        us, h = projected_outline(grains, 2 * math.pi * k / n_sectors, step, half)
        res = repose.measure_outline(us, h, resolution=step)
        angles[k], angles[k + n_sectors // 2] = res.right_deg, res.left_deg
    arr = np.array(angles, float)
    good = arr[np.isfinite(arr)]
    mean = float(good.mean()) if len(good) else math.nan
    sd = float(good.std(ddof=1)) if len(good) > 1 else math.nan
    return SectorAngles([float(a) for a in arr], mean, sd)


@dataclass
class SurfaceAngles:
    """Flank angle from the free-surface grains: line fits of the surface height h(r) in azimuth wedges."""

    mean_deg: float
    se_deg: float
    sd_deg: float
    sector_deg: list[float]
    band_m: list[float] = field(default_factory=list)  # [r_from, r_to] of the flank band fitted


def _radial_envelope(r: np.ndarray, z: np.ndarray, R: np.ndarray, step: float, n: int) -> np.ndarray:
    """Highest sphere surface over radial positions step * (0..n-1) (0 where no grain is): h(r)."""
    h = np.zeros(n)
    centre = np.rint(r / step).astype(int)
    reach = int(math.ceil(float(R.max()) / step)) + 1 if R.size else 0
    grid = step * np.arange(n)
    for j in range(-reach, reach + 1):
        col = centre + j
        ok = (col >= 0) & (col < n)
        dd = grid[col[ok]] - r[ok]
        inside = np.abs(dd) < R[ok]
        np.maximum.at(h, col[ok][inside], z[ok][inside] + np.sqrt(R[ok][inside] ** 2 - dd[inside] ** 2))
    return h


def surface_angles(
    grains: Grains, platform_radius: float, n_sectors: int = N_SECTORS, px_per_grain: float = 12.0
) -> SurfaceAngles:
    """The pile's angle from the grain coordinates of its free surface, with its own standard error.

    The free surface of each azimuth wedge (wedge k centred on azimuth 2 pi k / n, the side of
    sector_angles' sector k) is the upper envelope h_k(r) of its spheres. The wedges' mean profile,
    mirrored about the axis, is measured once by the paper's method on its flank, from the toe to the
    shoulder (repose.measure_outline, classify="flank": the rounded top is never part of it): its linear
    interval is the flank band. Each wedge's angle is a straight-line fit of h_k(r) over that one band:
    no polynomial order or linear interval can flip from wedge to wedge, so the wedges scatter only by
    their surface. Estimate: the mean over wedges; standard error: their SD / sqrt(n). On a smooth cone
    the band is the straight flank and the estimate is the cone's angle, as the camera's outline gives.
    """
    from calib.measure import repose

    nan = SurfaceAngles(math.nan, math.nan, math.nan, [math.nan] * n_sectors)
    if len(grains) < 10:
        return nan
    x, y, z = grains.xyz.T
    r = np.hypot(x, y)
    d = 2.0 * float(np.median(grains.radius))
    step = d / px_per_grain
    n = int(math.ceil((platform_radius + d) / step)) + 1
    phi = np.mod(np.arctan2(y, x) + math.pi / n_sectors, 2 * math.pi)
    sector = np.minimum((phi / (2 * math.pi) * n_sectors).astype(int), n_sectors - 1)
    prof = np.array(
        [
            _radial_envelope(r[sector == k], z[sector == k], grains.radius[sector == k], step, n)
            for k in range(n_sectors)
        ]
    )
    grid = step * np.arange(n)
    mean = prof.mean(axis=0)
    xs = np.concatenate([-grid[:0:-1], grid])
    hs = np.concatenate([mean[:0:-1], mean])
    ref = repose.measure_outline(xs, hs, resolution=step, classify="flank")
    f = ref.right_fit
    if f is None:
        return nan
    if f.intervals:  # the paper's linear interval on the pile's mean profile is the flank band
        lo, hi = min(a for a, _ in f.intervals), max(b for _, b in f.intervals)
    else:
        lo, hi = float(f.x.min()), float(f.x.max())
    band = (grid >= lo) & (grid <= hi)
    angles = []
    for k in range(n_sectors):
        ok = band & (prof[k] > 0)
        if ok.sum() < 3:
            angles.append(math.nan)
            continue
        slope = np.polyfit(grid[ok], prof[k][ok], 1)[0]
        angles.append(math.degrees(math.atan(-slope)) if slope < 0 else math.nan)
    arr = np.array(angles, float)
    good = arr[np.isfinite(arr)]
    if good.size < 2:
        return SurfaceAngles(
            float(good.mean()) if good.size else math.nan,
            math.nan,
            math.nan,
            [float(a) for a in arr],
            [float(lo), float(hi)],
        )
    sd = float(good.std(ddof=1))
    return SurfaceAngles(
        float(good.mean()), sd / math.sqrt(good.size), sd, [float(a) for a in arr], [float(lo), float(hi)]
    )


def pile_volume(grains: Grains, platform_radius: float) -> float:
    """Volume under the azimuthally averaged upper envelope (m3), for the bulk density."""
    if len(grains) == 0:
        return 0.0
    x, y, z = grains.xyz.T
    r = np.hypot(x, y)
    dr = 2.0 * float(np.median(grains.radius))
    phi = np.mod(np.arctan2(y, x), 2 * np.pi)
    sector = np.minimum((phi / (2 * np.pi) * N_SECTORS).astype(int), N_SECTORS - 1)
    profiles = []
    for s in range(N_SECTORS):
        m = sector == s
        rc, h = _profile(r[m], z[m] + grains.radius[m], dr, platform_radius + dr)
        profiles.append(np.nan_to_num(h, nan=0.0))
    h = np.mean(profiles, axis=0)
    return float(np.sum(2 * np.pi * rc * h * dr))


def silhouette(
    grains: Grains,
    platform_radius: float,
    platform_thickness: float,
    px_per_grain: float = 12.0,
    margin_grains: float = 3.0,
) -> tuple[np.ndarray, float, int]:
    """Side view along y as a camera would see it: white grains and platform on black.

    Returns (uint8 image, mm per pixel, platform top row).
    """
    import cv2

    d = 2.0 * float(np.median(grains.radius)) if len(grains) else 2.0 * platform_radius / 20
    m_per_px = d / px_per_grain
    half_w = platform_radius + margin_grains * d
    top = float(np.max(grains.xyz[:, 2] + grains.radius)) if len(grains) else d
    height = top + margin_grains * d
    thick = min(platform_thickness, 2 * d)
    W = int(math.ceil(2 * half_w / m_per_px))
    H = int(math.ceil((height + thick + margin_grains * d) / m_per_px))
    img = np.zeros((H, W), np.uint8)
    row0 = int(round(height / m_per_px))  # z = 0 (platform top)
    col = lambda xv: (xv + half_w) / m_per_px  # noqa: E731
    cv2.rectangle(
        img,
        (int(round(col(-platform_radius))), row0),
        (int(round(col(platform_radius))), row0 + int(round(thick / m_per_px))),
        255,
        -1,
    )
    shift = 4  # sub-pixel drawing
    for (xv, _, zv), rv in zip(grains.xyz, grains.radius):
        c = (int(round(col(xv) * 2**shift)), int(round((row0 - zv / m_per_px) * 2**shift)))
        r_px = max(rv / m_per_px - AA_DILATION_PX, 0.5)
        cv2.circle(img, c, int(round(r_px * 2**shift)), 255, -1, lineType=cv2.LINE_AA, shift=shift)
    return img, m_per_px * 1000.0, row0


@dataclass
class PileObservables:
    """What one settled pile shows: angles, height, mass kept, bulk density, discharge time."""

    n_inserted: int
    n_kept: int
    n_in_funnel: int
    mass_kept_g: float
    height_mm: float
    bulk_density_kg_m3: float
    sector: SectorAngles
    left_deg: float = math.nan
    right_deg: float = math.nan
    mean_deg: float = math.nan
    image_r2: float = math.nan
    traditional_deg: float = math.nan
    discharge_s: float = math.nan
    warnings: list[str] = field(default_factory=list)
    surface: SurfaceAngles | None = None

    def to_dict(self) -> dict:
        d = asdict(self)
        d["sector_deg"] = d.pop("sector")["angles_deg"]
        d["sector_mean_deg"] = self.sector.mean_deg
        d["sector_sd_deg"] = self.sector.sd_deg
        s = d.pop("surface") or {}
        d["surface_deg"] = s.get("mean_deg", math.nan)
        d["surface_se_deg"] = s.get("se_deg", math.nan)
        d["surface_sd_deg"] = s.get("sd_deg", math.nan)
        d["surface_sector_deg"] = s.get("sector_deg", [])
        d["surface_band_mm"] = [1000.0 * v for v in s.get("band_m", [])]
        return d


def discharge_time(series: np.ndarray, release_time: float, n_inserted: int, left: float = 0.01) -> float:
    """Seconds from opening the outlet until at most `left` of the grains remain in the funnel."""
    if series.size == 0:
        return math.nan
    t, in_funnel = series[:, 0], series[:, 3]
    done = (t >= release_time) & (in_funnel <= left * n_inserted)
    return float(t[done][0] - release_time) if done.any() else math.nan


def read_series(path) -> np.ndarray:
    """The run's time series: time_s atoms on_platform in_funnel ke_J rke_J vmax_m_s."""
    p = Path(path)
    if not p.is_file():
        return np.zeros((0, 7))
    rows = []
    for line in p.read_text(errors="replace").splitlines():
        parts = line.split()
        if len(parts) == 7 and not line.startswith("#"):
            try:
                rows.append([float(v) for v in parts])
            except ValueError:
                continue
    return np.array(rows) if rows else np.zeros((0, 7))
