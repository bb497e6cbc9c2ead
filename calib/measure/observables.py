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
    """DEM-pile flank angle per side from the exact outlines: line fits over one common flank band."""

    mean_deg: float
    se_deg: float
    sd_deg: float
    sector_deg: list[float]
    band_m: list[float] = field(default_factory=list)  # [r_from, r_to] of the flank band fitted


FOOT_PASSES = 4  # line fit, then refit up to where the line is one grain high (3 times)
SUB_VIEWS = 8  # camera azimuths averaged per side (over its own 360 / n_sectors degrees)


def _flank_band(us: np.ndarray, h: np.ndarray, step: float) -> list[tuple[float, float]]:
    """(inner, outer) |u| of the paper's linear interval on each flank of one exact outline."""
    from calib.measure import repose

    res = repose.measure_outline(us, h, resolution=step)
    out = []
    for f in (res.right_fit, res.left_fit):
        if f is None or f.x.size == 0:
            continue
        ends = [abs(v) for ab in f.intervals for v in ab] or [abs(float(f.x.min())), abs(float(f.x.max()))]
        out.append((min(ends), max(ends)))
    return out


def surface_angles(
    grains: Grains,
    platform_radius: float,
    n_sectors: int = N_SECTORS,
    px_per_grain: float = 12.0,
    sub_views: int = SUB_VIEWS,
) -> SurfaceAngles:
    """A low-scatter DEM angle per side of the pile, estimating what a camera reads, with its standard error.

    What: side k (azimuth 2 pi k / n, the side of sector_angles' sector k) is seen by `sub_views` cameras
    whose flank azimuths cover its own 360 / n degrees (no camera is shared between sides). For each
    camera the exact outline of the spheres (projected_outline: the silhouette a camera renders, from the
    coordinates) is fitted by a straight line over one flank band, common to the pile; side k's angle is
    the mean of its cameras' slopes. The band is the median, over the n exact views of sector_angles, of
    where the paper's linear interval starts and ends (|u| from the axis). Estimate: the mean over sides;
    SE: their SD / sqrt(n) (sides treated as independent); SD: over the n sides.

    Why: on grain-rough piles most of sector_angles' side-to-side scatter is the paper's method itself,
    not the pile: its polynomial order and linear interval flip from view to view on a few grains, and a
    curved flank then reads several degrees apart (60 grains across: sector SD 2.2 deg, any fixed-band
    line fit 0.3-0.5 deg). A fixed band removes that flip; the band taken where the paper's intervals lie
    keeps the expected value on what the camera's method reads, and the silhouette (not a mean surface)
    keeps the grain-envelope geometry the camera sees. Each side uses only its own cameras, so real
    asymmetry of the pile stays in the side-to-side SD (an azimuthal cos(m phi) change of the angle is
    kept to sin(m pi / n) / (m pi / n): 0.90 for m = 2 with 8 sides; bench/surface.md).
    """
    nan = SurfaceAngles(math.nan, math.nan, math.nan, [math.nan] * n_sectors)
    if len(grains) < 10 or n_sectors % 2 or sub_views < 1:
        return nan
    d = 2.0 * float(np.median(grains.radius))
    step = d / px_per_grain
    r_max = float(np.max(np.hypot(grains.xyz[:, 0], grains.xyz[:, 1]) + grains.radius))
    half = max(platform_radius, r_max) + 2 * step
    m_views = n_sectors // 2 * sub_views  # camera azimuths over half a turn; each gives two flanks
    # flank j (0 .. 2 m_views - 1) at azimuth pi j / m_views: right flank of view j, left of view j - m
    halves = [np.zeros(0)] * (2 * m_views)
    ends = []
    for j in range(m_views):
        us, h = projected_outline(grains, math.pi * j / m_views, step, half)
        c = (us.size - 1) // 2
        halves[j], halves[j + m_views] = h[c:], h[c::-1]
        if j % sub_views == 0:  # the n / 2 views of sector_angles
            ends += _flank_band(us, h, step)
    if not ends:
        return nan
    lo, hi = float(np.median([a for a, _ in ends])), float(np.median([b for _, b in ends]))
    x = us[c:]
    band = (x >= lo) & (x <= hi)
    slopes = np.full(2 * m_views, math.nan)
    for j, h in enumerate(halves):
        ok = band & (h > step)
        for _ in range(FOOT_PASSES):
            if ok.sum() < 3:
                break
            b, a = np.polyfit(x[ok], h[ok], 1)
            slopes[j] = b
            if b >= 0:
                break
            # the flank ends where its line comes down to one grain layer: beyond, grains lie on the platform
            toe = (d - a) / b
            ok = band & (h > step) & (x <= toe)
    with np.errstate(invalid="ignore"):
        flank = np.degrees(np.arctan(-slopes))
    flank[~(slopes < 0)] = math.nan
    side = (np.arange(2 * m_views) + sub_views // 2) // sub_views % n_sectors
    angles = []
    for k in range(n_sectors):
        v = flank[side == k]
        v = v[np.isfinite(v)]
        angles.append(float(v.mean()) if v.size else math.nan)
    arr = np.array(angles)
    good = arr[np.isfinite(arr)]
    mean = float(good.mean()) if good.size else math.nan
    sd = float(good.std(ddof=1)) if good.size > 1 else math.nan
    return SurfaceAngles(mean, sd / math.sqrt(good.size) if good.size > 1 else math.nan, sd, angles, [lo, hi])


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
