"""Observables of a settled pile: read the dump, sector angles from the grains, silhouette, mass, density."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

N_SECTORS = 8


@dataclass
class Grains:
    """Grain centres (m), radii (m) and types of one snapshot."""

    xyz: np.ndarray
    radius: np.ndarray
    type: np.ndarray

    def __len__(self) -> int:
        return len(self.radius)

    def select(self, mask: np.ndarray) -> "Grains":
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


def flank_angle(r: np.ndarray, h: np.ndarray, lo: float = 0.15, hi: float = 0.9, floor: float = 0.0) -> float:
    """Angle (deg) of a line fitted to the envelope where it lies between lo and hi of its height.

    `floor` (m) also excludes the envelope below it: a single layer of grains at the toe is no flank.
    """
    ok = np.isfinite(h)
    if ok.sum() < 3:
        return math.nan
    hmax = np.nanmax(h)
    sel = ok & (h >= max(lo * hmax, floor)) & (h <= hi * hmax)
    if sel.sum() < 3:
        return math.nan
    slope = np.polyfit(r[sel], h[sel], 1)[0]
    return math.degrees(math.atan(-slope))


@dataclass
class SectorAngles:
    """Flank angle seen from each of several azimuths, from the grain coordinates (the pile's own scatter)."""

    angles_deg: list[float]
    mean_deg: float
    sd_deg: float

    def to_dict(self) -> dict:
        return asdict(self)


def sector_angles(grains: Grains, platform_radius: float, n_sectors: int = N_SECTORS) -> SectorAngles:
    """Half-silhouettes of the pile seen from n azimuths, each line-fitted from the coordinates.

    For azimuth k the grains with u = x cos(th_k) + y sin(th_k) > 0 are projected on the vertical plane
    through the axis (the flank a camera at 90 degrees to th_k sees on that side); the envelope of grain
    tops against u, in bins of one grain radius, is fitted between 15 % and 90 % of its height and above
    1.5 grain diameters (the lone grains of the run-out are no flank).
    A straight-line fit, not the image method's linear intervals: an independent estimate.
    """
    if len(grains) == 0:
        return SectorAngles([math.nan] * n_sectors, math.nan, math.nan)
    x, y, z = grains.xyz.T
    top = z + grains.radius
    R = float(np.median(grains.radius))
    angles = []
    for k in range(n_sectors):
        th = 2 * np.pi * k / n_sectors
        u = x * np.cos(th) + y * np.sin(th)
        m = u > 0
        uc, h = _profile(u[m], top[m], R, platform_radius + 2 * R)
        angles.append(flank_angle(uc, h, floor=3.0 * R))
    arr = np.array(angles)
    good = arr[np.isfinite(arr)]
    mean = float(good.mean()) if len(good) else math.nan
    sd = float(good.std(ddof=1)) if len(good) > 1 else math.nan
    return SectorAngles([float(a) for a in arr], mean, sd)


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


def silhouette(grains: Grains, platform_radius: float, platform_thickness: float,
               px_per_grain: float = 12.0, margin_grains: float = 3.0) -> tuple[np.ndarray, float, int]:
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
    cv2.rectangle(img, (int(round(col(-platform_radius))), row0),
                  (int(round(col(platform_radius))), row0 + int(round(thick / m_per_px))), 255, -1)
    shift = 4  # sub-pixel drawing
    for (xv, _, zv), rv in zip(grains.xyz, grains.radius):
        c = (int(round(col(xv) * 2**shift)), int(round((row0 - zv / m_per_px) * 2**shift)))
        cv2.circle(img, c, int(round(rv / m_per_px * 2**shift)), 255, -1, lineType=cv2.LINE_AA, shift=shift)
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

    def to_dict(self) -> dict:
        d = asdict(self)
        d["sector_deg"] = d.pop("sector")["angles_deg"]
        d["sector_mean_deg"] = self.sector.mean_deg
        d["sector_sd_deg"] = self.sector.sd_deg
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
