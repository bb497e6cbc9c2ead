"""Pile pictures for the report: the run of a model at a measured condition, its overlay, a 3D view.

A run is found by its spec, not its cache key: the key also hashes the LIGGGHTS binary and the deck,
so a recorded study moved to another machine would lose its piles. The 3D view is rendered off-screen
with pyvista (VTK's EGL or OSMesa window, in a subprocess so a missing GL driver cannot take the report
down); when that fails, a matplotlib 3D scatter of the same grains is drawn instead and the caption
says so.
"""

from __future__ import annotations

import base64
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from calib.measure.observables import read_vtk
from calib.sim.conditions import spec_for

_DROP = ("timeout_s", "study_name")


def _canon(d: dict) -> str:
    d = {k: v for k, v in d.items() if k not in _DROP}
    return json.dumps(d, sort_keys=True, default=float)


class RunIndex:
    """Recorded runs of one or more `runs/` folders, looked up by their spec."""

    def __init__(self, runs_dirs):
        self._by_spec: dict[str, Path] = {}
        for rd in runs_dirs:
            rd = Path(rd)
            if not rd.is_dir():
                continue
            for sp in sorted(rd.glob("*/spec.json")):
                if sp.parent.name.startswith("."):
                    continue
                try:
                    self._by_spec.setdefault(_canon(json.loads(sp.read_text())), sp.parent)
                except (OSError, ValueError):
                    continue

    def __len__(self):
        return len(self._by_spec)

    def find(self, spec) -> Path | None:
        return self._by_spec.get(_canon(spec.to_dict()))


def given(cond: dict) -> dict:
    """Condition values a row gives (blank / NaN / null mean "the study's value")."""
    out = {}
    for k, v in (cond or {}).items():
        if v is None or v == "" or (isinstance(v, float) and math.isnan(v)):
            continue
        out[k] = v
    return out


def find_pile(
    index: RunIndex, study, cond: dict, values: dict | None, effects: dict | None, replicates=range(4)
) -> Path | None:
    """The run folder of the model (values, effects) at this condition, first replicate recorded."""
    for r in replicates:
        try:
            spec = spec_for(study, given(cond), values, effects, replicate=r)
        except Exception:  # a condition the current code refuses: no pile to show, never a crash
            return None
        hit = index.find(spec)
        if hit is not None:
            return hit
    return None


def run_facts(run_dir: Path) -> dict:
    """Status and the headline observables of a recorded run (empty dict when unreadable)."""
    try:
        r = json.loads((Path(run_dir) / "result.json").read_text())
    except (OSError, ValueError):
        return {}
    o = r.get("observables") or {}
    return {
        "status": r.get("status"),
        "sector_mean_deg": o.get("sector_mean_deg", o.get("mean_deg")),
        "height_mm": o.get("height_mm"),
        "n_kept": o.get("n_kept"),
        "seed": r.get("seed"),
    }


# ---- images ----------------------------------------------------------------------------------------


def png_uri(path_or_img, max_width: int = 420) -> str | None:
    """A PNG data URI of an image file or array, shrunk to `max_width` pixels (None if unreadable)."""
    import cv2

    img = (
        cv2.imread(str(path_or_img), cv2.IMREAD_COLOR)
        if not isinstance(path_or_img, np.ndarray)
        else path_or_img
    )
    if img is None or img.size == 0:
        return None
    h, w = img.shape[:2]
    if w > max_width:
        img = cv2.resize(img, (max_width, max(1, round(h * max_width / w))), interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    return "data:image/png;base64," + base64.b64encode(buf.tobytes()).decode("ascii") if ok else None


def photo_overlay(image_path: Path, platform_mm: float | None = None) -> tuple[str | None, dict]:
    """The measured photograph measured again with the image method, with its debug overlay drawn."""
    from calib.measure import repose

    kw = {"platform_width_mm": platform_mm} if platform_mm and math.isfinite(platform_mm) else {}
    try:
        res = repose.measure_image(str(image_path), **kw)
        with tempfile.TemporaryDirectory() as tmp:
            out = repose.save_debug_overlay(res, str(image_path), Path(tmp) / "o.png")
            uri = png_uri(out)
        return uri, {"mean_deg": res.mean_deg, "left_deg": res.left_deg, "right_deg": res.right_deg}
    except Exception as err:  # an unreadable photo is shown as missing with its reason
        return png_uri(image_path), {"error": f"{type(err).__name__}: {err}"}


def pile_overlay(run_dir: Path) -> str | None:
    """The run's silhouette with the same overlay (silhouette_debug.png; the bare silhouette if absent)."""
    for name in ("silhouette_debug.png", "silhouette.png"):
        p = Path(run_dir) / name
        if p.is_file():
            return png_uri(p)
    return None


# ---- 3D view -----------------------------------------------------------------------------------------


def _platform_radius(vtk: Path) -> float | None:
    try:
        return json.loads((vtk.parent / "spec.json").read_text())["apparatus"]["platform_diameter"] / 2
    except (OSError, ValueError, KeyError, TypeError):
        return None


def render_pyvista(vtk: Path, png: Path, size=(480, 320)) -> None:
    """Grains as spheres of their radius, coloured by height, with the platform disc (off-screen)."""
    import pyvista as pv

    pv.OFF_SCREEN = True
    mesh = pv.read(str(vtk))
    mesh["height_mm"] = np.asarray(mesh.points)[:, 2] * 1000.0
    glyphs = mesh.glyph(
        scale="radius",
        factor=2.0,
        geom=pv.Sphere(radius=0.5, theta_resolution=12, phi_resolution=12),
        orient=False,
    )
    p = pv.Plotter(off_screen=True, window_size=list(size))
    p.set_background("white")
    p.add_mesh(glyphs, scalars="height_mm", cmap="viridis", show_scalar_bar=False, smooth_shading=True)
    r = _platform_radius(vtk)
    if r:
        p.add_mesh(
            pv.Cylinder(center=(0, 0, -0.0005), direction=(0, 0, 1), radius=r, height=0.001), color="#bbbbbb"
        )
    p.camera_position = "xz"
    p.camera.elevation = 25
    p.camera.azimuth = 30
    p.reset_camera()
    p.camera.zoom(1.5)
    p.screenshot(str(png))
    p.close()


def render_matplotlib(vtk: Path, png: Path) -> None:
    """Fallback 3D view: a matplotlib scatter of the grain centres, coloured by height."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = read_vtk(vtk)
    fig = plt.figure(figsize=(4.8, 3.6), dpi=100)
    ax = fig.add_subplot(projection="3d")
    xyz = g.xyz * 1000.0
    ax.scatter(xyz[:, 0], xyz[:, 1], xyz[:, 2], c=xyz[:, 2], s=6, cmap="viridis")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    fig.tight_layout()
    fig.savefig(png)
    plt.close(fig)


def view_3d(vtk: Path, timeout_s: float = 120.0) -> tuple[str | None, str]:
    """(data URI, renderer) of a 3D view of `vtk`: pyvista off-screen if it works here, else matplotlib."""
    vtk = Path(vtk)
    with tempfile.TemporaryDirectory() as tmp:
        png = Path(tmp) / "v.png"
        why = ""
        try:
            proc = subprocess.run(
                [sys.executable, "-m", "calib.viz.piles", str(vtk), str(png)],
                capture_output=True,
                text=True,
                timeout=timeout_s,
            )
            if proc.returncode == 0 and png.is_file() and png.stat().st_size > 0:
                return png_uri(png, 480), "pyvista (off-screen)"
            why = (proc.stderr.strip().splitlines() or ["no image"])[-1][:160]
        except (OSError, subprocess.TimeoutExpired) as err:
            why = str(err)[:160]
        try:
            render_matplotlib(vtk, png)
            return png_uri(png, 480), f"matplotlib scatter (no off-screen VTK renderer: {why})"
        except Exception as err:
            return None, f"no 3D view: {type(err).__name__}: {err}"


if __name__ == "__main__":  # python -m calib.viz.piles FINAL.vtk OUT.png  (used by view_3d)
    render_pyvista(Path(sys.argv[1]), Path(sys.argv[2]))
