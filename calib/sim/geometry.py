"""STL walls for the repose-angle apparatus, built from dimensions in meters.

Triangle normals follow the vertex order (right-hand rule). Closed solids have outward normals;
the thin funnel surface has normals pointing inward, toward the axis where the grains are.
LIGGGHTS reads ASCII STL, so ASCII is the default. The STL I/O is hand-written rather than meshio's:
meshio's binary reader drops the stored normals that `outward_normals_ok` checks, and its format
sniffing overflows on ASCII files; the preset STLs LIGGGHTS was tested with stay byte for byte.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from calib.model.study import REFERENCE_WALL_SEGMENTS as REFERENCE_SEGMENTS

# --- builders ----------------------------------------------------------------------------------


def polygon_diameter(diameter: float, segments: int) -> float:
    """Vertex-circle diameter of a `segments`-gon with the area of the reference 64-gon inscribed in a
    circle of `diameter` (0.16 % below the circle's): a coarser wall keeps the recorded runs' area."""
    if segments == REFERENCE_SEGMENTS:
        return diameter
    ref = REFERENCE_SEGMENTS * np.sin(2 * np.pi / REFERENCE_SEGMENTS)
    return float(diameter * np.sqrt(ref / (segments * np.sin(2 * np.pi / segments))))


def _ring(radius: float, z: float, segments: int) -> np.ndarray:
    t = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    return np.column_stack([radius * np.cos(t), radius * np.sin(t), np.full(segments, z)])


def _band(lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Quads between two rings (counter-clockwise seen from +z), normals pointing outward."""
    n = len(lower)
    j = (np.arange(n) + 1) % n
    i = np.arange(n)
    t1 = np.stack([lower[i], lower[j], upper[j]], axis=1)
    t2 = np.stack([lower[i], upper[j], upper[i]], axis=1)
    return np.concatenate([t1, t2])


def _annulus(inner: np.ndarray, outer: np.ndarray, up: bool) -> np.ndarray:
    """Flat ring between two coplanar rings, normal +z if `up` else -z."""
    tris = _band(inner, outer)  # inner->outer ordering gives -z for rings in a plane
    return tris[:, ::-1] if up else tris


def _disc(ring: np.ndarray, up: bool) -> np.ndarray:
    """Fan of triangles from the ring's centre, normal +z if `up` else -z."""
    n = len(ring)
    c = np.broadcast_to(ring.mean(axis=0), (n, 3))
    j = (np.arange(n) + 1) % n
    tris = np.stack([c, ring, ring[j]], axis=1)
    return tris if up else tris[:, ::-1]


def funnel_triangles(
    top_diameter: float,
    outlet_diameter: float,
    height: float,
    outlet_z: float,
    segments: int = 64,
    wall_thickness: float | None = None,
) -> np.ndarray:
    """Triangles (n, 3, 3) of a truncated-cone funnel, outlet at z = outlet_z, top at + height.

    Without `wall_thickness`: an open surface, normals pointing inward (toward the grains).
    With it: a closed solid shell of that horizontal thickness outside the surface, outward normals.
    """
    if not (top_diameter > 0 and outlet_diameter > 0 and height > 0):
        raise ValueError("funnel diameters and height must be positive")
    lo = _ring(outlet_diameter / 2.0, outlet_z, segments)
    hi = _ring(top_diameter / 2.0, outlet_z + height, segments)
    inner = _band(lo, hi)[:, ::-1]  # outward band reversed: normals face the axis
    if wall_thickness is None:
        return inner
    t = float(wall_thickness)
    lo_o = _ring(outlet_diameter / 2.0 + t, outlet_z, segments)
    hi_o = _ring(top_diameter / 2.0 + t, outlet_z + height, segments)
    return np.concatenate(
        [inner, _band(lo_o, hi_o), _annulus(hi, hi_o, up=True), _annulus(lo, lo_o, up=False)]
    )


def platform_triangles(diameter: float, thickness: float, segments: int = 64) -> np.ndarray:
    """Triangles of a closed solid cylinder: top disc at z = 0, bottom at z = -thickness."""
    if not (diameter > 0 and thickness > 0):
        raise ValueError("platform diameter and thickness must be positive")
    top = _ring(diameter / 2.0, 0.0, segments)
    bottom = _ring(diameter / 2.0, -thickness, segments)
    return np.concatenate([_disc(top, up=True), _disc(bottom, up=False), _band(bottom, top)])


def funnel_stl(
    path,
    top_diameter: float,
    outlet_diameter: float,
    height: float,
    outlet_z: float,
    segments: int = 64,
    wall_thickness: float | None = None,
    binary: bool = False,
) -> Path:
    """Write the funnel (see funnel_triangles) to `path` as STL; returns the path."""
    tris = funnel_triangles(top_diameter, outlet_diameter, height, outlet_z, segments, wall_thickness)
    return write_stl(path, tris, name="funnel", binary=binary)


def platform_stl(path, diameter: float, thickness: float, segments: int = 64, binary: bool = False) -> Path:
    """Write the closed platform cylinder (see platform_triangles) to `path`; returns the path."""
    return write_stl(path, platform_triangles(diameter, thickness, segments), name="platform", binary=binary)


# --- STL I/O -----------------------------------------------------------------------------------


def triangle_normals(tris: np.ndarray) -> np.ndarray:
    """Unit normals from vertex order (right-hand rule)."""
    n = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def write_stl(path, tris: np.ndarray, name: str = "snowcal", binary: bool = False) -> Path:
    """Write triangles (n, 3, 3) as ASCII (default) or binary STL; returns the path."""
    path = Path(path)
    tris = np.asarray(tris, dtype=float)
    normals = triangle_normals(tris)
    if binary:
        rec = np.zeros(len(tris), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
        rec["n"], rec["v"] = normals, tris
        with open(path, "wb") as fh:
            fh.write(name.encode()[:80].ljust(80, b"\0"))
            fh.write(struct.pack("<I", len(tris)))
            fh.write(rec.tobytes())
        return path
    lines = [f"solid {name}"]
    for n, t in zip(normals, tris):
        lines.append(f"facet normal {n[0]:.9e} {n[1]:.9e} {n[2]:.9e}")
        lines.append("  outer loop")
        lines.extend(f"    vertex {v[0]:.9e} {v[1]:.9e} {v[2]:.9e}" for v in t)
        lines.append("  endloop")
        lines.append("endfacet")
    lines.append(f"endsolid {name}")
    path.write_text("\n".join(lines) + "\n")
    return path


def read_stl(path) -> tuple[np.ndarray, np.ndarray]:
    """Read ASCII or binary STL: (triangles (n, 3, 3), stored normals (n, 3))."""
    data = Path(path).read_bytes()
    if len(data) >= 84:
        (count,) = struct.unpack("<I", data[80:84])
        if len(data) == 84 + 50 * count:
            rec = np.frombuffer(data[84:], dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
            return rec["v"].astype(float), rec["n"].astype(float)
    normals, verts = [], []
    for line in data.decode().splitlines():
        words = line.split()
        if words[:2] == ["facet", "normal"]:
            normals.append([float(w) for w in words[2:5]])
        elif words[:1] == ["vertex"]:
            verts.append([float(w) for w in words[1:4]])
    return np.array(verts, dtype=float).reshape(-1, 3, 3), np.array(normals, dtype=float)


# --- checks ------------------------------------------------------------------------------------


def _vertex_ids(tris: np.ndarray, decimals: int = 9) -> np.ndarray:
    pts = np.round(tris.reshape(-1, 3), decimals)
    _, ids = np.unique(pts, axis=0, return_inverse=True)
    return ids.reshape(-1, 3)


def _directed_edges(tris: np.ndarray) -> np.ndarray:
    ids = _vertex_ids(tris)
    return np.concatenate([ids[:, [0, 1]], ids[:, [1, 2]], ids[:, [2, 0]]])


def check_watertight(path) -> bool:
    """True if every edge of the STL is shared by exactly two triangles."""
    tris, _ = read_stl(path)
    edges = np.sort(_directed_edges(tris), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return bool(len(tris)) and bool(np.all(counts == 2))


def signed_volume(tris: np.ndarray) -> float:
    """Enclosed volume by the divergence theorem; positive when normals point outward."""
    return float(np.einsum("ij,ij->i", tris[:, 0], np.cross(tris[:, 1], tris[:, 2])).sum() / 6.0)


def outward_normals_ok(path, atol: float = 1e-4) -> bool:
    """True for a closed STL whose triangles are consistently ordered (each directed edge once),
    enclose a positive volume, and whose stored normals match the vertex order."""
    tris, stored = read_stl(path)
    if not check_watertight(path):
        return False
    _, counts = np.unique(_directed_edges(tris), axis=0, return_counts=True)
    if np.any(counts != 1) or signed_volume(tris) <= 0.0:
        return False
    return bool(np.allclose(stored, triangle_normals(tris), atol=atol))
