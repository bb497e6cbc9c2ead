"""Tests for calib.geometry: STL construction, checks, and a real LIGGGHTS load."""

import math
import re
import shutil

import numpy as np
import pytest

from calib.sim import geometry as geo


def test_platform_is_closed_outward_solid(tmp_path):
    p = geo.platform_stl(tmp_path / "p.stl", 0.05, 0.005, segments=48)
    assert p == tmp_path / "p.stl"
    assert geo.check_watertight(p) and geo.outward_normals_ok(p)
    tris, _ = geo.read_stl(p)
    z = tris[..., 2]
    assert z.max() == pytest.approx(0.0) and z.min() == pytest.approx(-0.005)
    assert geo.signed_volume(tris) == pytest.approx(math.pi * 0.025**2 * 0.005, rel=0.01)


def test_flipped_or_open_meshes_fail_checks(tmp_path):
    tris = geo.platform_triangles(0.05, 0.005, 32)
    flipped = geo.write_stl(tmp_path / "flip.stl", tris[:, ::-1])
    assert geo.check_watertight(flipped) and not geo.outward_normals_ok(flipped)
    one_flipped = tris.copy()
    one_flipped[0] = one_flipped[0, ::-1]
    assert not geo.outward_normals_ok(geo.write_stl(tmp_path / "one.stl", one_flipped))
    disc = geo.write_stl(tmp_path / "disc.stl", tris[:32])  # top disc only
    assert not geo.check_watertight(disc)


def test_funnel_surface_normals_point_inward(tmp_path):
    f = geo.funnel_stl(tmp_path / "f.stl", 0.06, 0.01, 0.04, outlet_z=0.1, segments=40)
    tris, normals = geo.read_stl(f)
    assert len(tris) == 80
    assert np.allclose(normals, geo.triangle_normals(tris), atol=1e-6)
    c = tris.mean(axis=1)
    radial = c[:, :2] / np.linalg.norm(c[:, :2], axis=1, keepdims=True)
    assert np.all(np.einsum("ij,ij->i", normals[:, :2], radial) < 0)
    assert tris[..., 2].min() == pytest.approx(0.1) and tris[..., 2].max() == pytest.approx(0.14)
    r = np.linalg.norm(tris[..., :2], axis=-1)
    assert r.min() == pytest.approx(0.005) and r.max() == pytest.approx(0.03)
    assert not geo.check_watertight(f)  # open at top and bottom


@pytest.mark.parametrize("binary", [False, True])
def test_thick_funnel_is_closed_solid(tmp_path, binary):
    f = geo.funnel_stl(
        tmp_path / "fs.stl", 0.06, 0.01, 0.04, 0.1, segments=32, wall_thickness=0.002, binary=binary
    )
    assert geo.check_watertight(f) and geo.outward_normals_ok(f)


def test_bad_dimensions():
    with pytest.raises(ValueError):
        geo.platform_triangles(0.05, 0.0)
    with pytest.raises(ValueError):
        geo.funnel_triangles(0.06, -0.01, 0.04, 0.1)


DECK = """\
units           si
atom_style      granular
atom_modify     map array
boundary        f f f
newton          off
communicate     single vel yes
region          domain block -0.05 0.05 -0.05 0.05 -0.02 0.16 units box
create_box      2 domain
neighbor        0.002 bin
neigh_modify    delay 0
fix m1 all property/global youngsModulus peratomtype 2.6e7 2.6e7
fix m2 all property/global poissonsRatio peratomtype 0.3 0.3
fix m3 all property/global coefficientRestitution peratomtypepair 2 0.5 0.5 0.5 0.5
fix m4 all property/global coefficientFriction peratomtypepair 2 0.5 0.5 0.5 0.5
pair_style      gran model hertz tangential history
pair_coeff      * *
timestep        1e-5
fix             gravi all gravity 9.81 vector 0.0 0.0 -1.0
fix             platform all mesh/surface file platform.stl type 2
fix             funnel all mesh/surface file funnel.stl type 2
fix             walls all wall/gran model hertz tangential history mesh n_meshes 2 meshes platform funnel
fix             pts all particletemplate/sphere 15485863 atom_type 1 density constant 571.25 radius constant 0.00165
fix             pdd all particledistribution/discrete 32452843 1 pts 1.0
region          fill cylinder z 0.0 0.0 0.012 0.115 0.135 units box
fix             ins all insert/pack seed 49979687 distributiontemplate pdd insert_every once overlapcheck yes all_in yes particles_in_region 10 region fill
fix             integr all nve/sphere
thermo_style    custom step atoms ke
thermo          50
thermo_modify   lost ignore norm no
run             100
"""  # noqa: E501 (a LIGGGHTS deck, kept verbatim: its long fix lines are what the test runs)


def _run_liggghts(workdir):
    """The deck through the package's one launcher (runner.launch), as a pile's deck runs."""
    from calib.sim.runner import launch

    (workdir / "in.deck").write_text(DECK)
    rc, _, timed_out = launch(workdir, 1, 300.0)
    assert not timed_out
    return rc, (workdir / "screen.txt").read_text(errors="replace")


def _imported(screen):
    pat = r"Import and parallelization of mesh (\w+) containing (\d+) triangle\(s\) successful"
    return {m[0]: int(m[1]) for m in re.findall(pat, screen)}


@pytest.mark.liggghts
@pytest.mark.skipif(
    shutil.which("liggghts") is None or shutil.which("mpirun") is None,
    reason="LIGGGHTS (and mpirun) not installed",
)
@pytest.mark.parametrize("wall_thickness", [None, 0.002])
def test_liggghts_loads_both_stls(tmp_path, wall_thickness):
    geo.platform_stl(tmp_path / "platform.stl", 0.05, 0.005, segments=64)
    geo.funnel_stl(tmp_path / "funnel.stl", 0.06, 0.01, 0.04, 0.1, segments=64, wall_thickness=wall_thickness)
    rc, out = _run_liggghts(tmp_path)
    assert rc == 0, out[-2000:]
    assert "ERROR" not in out and "non-manifold" not in out.lower()
    n_funnel = 128 if wall_thickness is None else 512
    assert _imported(out) == {"platform": 256, "funnel": n_funnel}
    assert re.search(r"Loop time .* for 100 steps with 10 atoms", out)


@pytest.mark.liggghts
@pytest.mark.skipif(
    shutil.which("liggghts") is None or shutil.which("mpirun") is None,
    reason="LIGGGHTS (and mpirun) not installed",
)
def test_liggghts_rejects_mesh_outside_domain(tmp_path):
    """The check above can fail: a platform wider than the box is an error."""
    geo.platform_stl(tmp_path / "platform.stl", 0.2, 0.005)
    geo.funnel_stl(tmp_path / "funnel.stl", 0.06, 0.01, 0.04, 0.1)
    rc, out = _run_liggghts(tmp_path)
    assert rc != 0 and "ERROR" in out


def _top_area(tris: np.ndarray) -> float:
    """Area of the triangles facing +z (the platform's top disc), from their cross products."""
    top = tris[np.all(np.isclose(tris[..., 2], 0.0), axis=1)]
    return float(0.5 * np.abs(np.cross(top[:, 1] - top[:, 0], top[:, 2] - top[:, 0])[:, 2]).sum())


@pytest.mark.parametrize("n", [16, 24, 32, 100])
def test_polygon_diameter_keeps_the_reference_area(n):
    """A coarser polygon has the area of the 64-gon of the recorded runs: by the closed formula and by
    summing the built disc's triangles; 64 sides return the diameter untouched (byte-identical STLs)."""
    d = 0.011
    assert geo.polygon_diameter(d, 64) == d
    ref = _top_area(geo.platform_triangles(d, 0.001, 64))
    assert ref == pytest.approx(64 / 2 * (d / 2) ** 2 * math.sin(2 * math.pi / 64), rel=1e-12)
    assert _top_area(geo.platform_triangles(geo.polygon_diameter(d, n), 0.001, n)) == pytest.approx(ref)
    assert (geo.polygon_diameter(d, n) > d) == (n < 64)


def test_write_geometry_follows_wall_segments(tmp_path, tiny_text):
    """The runner's STLs: 64-gons without the field, 24-gons (closed, outward platform) with it."""
    from calib.model.study import parse
    from calib.sim.runner import write_geometry
    from calib.sim.spec import make_spec

    counts = {}
    for name, text in (("ref", tiny_text), ("walls", tiny_text + "\n[numerics]\nwall_segments = 24\n")):
        (tmp_path / name).mkdir()
        plat, fun = write_geometry(make_spec(parse(text)), tmp_path / name)
        assert geo.outward_normals_ok(plat)
        counts[name] = (len(geo.read_stl(plat)[0]), len(geo.read_stl(fun)[0]))
    assert counts == {"ref": (256, 128), "walls": (96, 48)}
