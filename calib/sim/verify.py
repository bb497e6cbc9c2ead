"""Verification cases: tiny real LIGGGHTS runs of snowcal's own contact law, each against theory.

Every deck is rendered from templates/verify_*.in.j2, which import the contact-law macros of
templates/contact.j2 that the funnel deck uses, with the material and models of a study (default:
the tiny preset). Method, cases, tolerances and measured figures: docs/verification.md.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import brentq, minimize_scalar

from calib.errors import UserError
from calib.fmt import fmt
from calib.model import physics
from calib.sim.deck import render
from calib.sim.runner import first_error, launch
from calib.sim.spec import deck_context, make_spec

G = 9.81
FINE = 10  # the impact cases are also run at the study time step / FINE (engine against theory)
IMPACT_SPEED = 0.5  # m/s, about the speed of a grain leaving the tiny funnel's outlet
PULL_SPEED = 2e-6  # m/s, slow enough that normal damping adds < 0.2 % to the pull-off force
# the deck-context keys of the contact law: read from the funnel deck, written into every verify deck
LAW_KEYS = (
    "normal_model",
    "cohesion_model",
    "rolling_model",
    "limit_force",
    "model_keywords",
    "extra_properties",
)


@dataclass(frozen=True)
class Material:
    """What the cases take from a study: grain, membrane, time step and the deck's contact-law switches."""

    radius: float
    density: float
    E: float
    nu: float
    E_wall: float
    nu_wall: float
    dt: float
    timestep_fraction: float
    values: dict
    cohesion_ratio: float
    law: dict
    # coefficientRestitution the funnel deck gives LIGGGHTS (snow-snow, snow-membrane): X1, X4 unless the
    # study's [contact] restitution is "realised"
    deck_e: tuple[float, float]

    @property
    def mass(self) -> float:
        return self.density * 4.0 / 3.0 * math.pi * self.radius**3

    def pair(self, pair: str) -> tuple[float, float, float]:
        """(m*, R*, E*) of a snow-snow or snow-wall contact (the wall does not move: m* = m)."""
        R, m = self.radius, self.mass
        if pair == "snow-snow":
            return m / 2.0, R / 2.0, physics.effective_modulus(self.E, self.nu, self.E, self.nu)
        return m, R, physics.effective_modulus(self.E, self.nu, self.E_wall, self.nu_wall)


def material_from_study(study) -> Material:
    """The grain, membrane, time step and model keywords the study's funnel deck would use."""
    spec = make_spec(study)
    ctx = deck_context(spec, "verify")
    m = spec.material
    law = {k: ctx[k] for k in LAW_KEYS}
    law["wall"] = dict(ctx["wall"])
    got = (law["normal_model"], law["cohesion_model"], law["rolling_model"], law["wall"]["normal_model"])
    if got != ("hertz", "sjkr", "epsd2", "hertz") or law["extra_properties"]:
        raise UserError(
            f"study {study.name!r}: its effects change the contact law to {'/'.join(got)}; "
            "`snowcal verify` checks hertz/sjkr/epsd2: run it on the study without those effects"
        )
    return Material(
        radius=m["radius"],
        density=m["density"],
        E=m["E_snow"],
        nu=m["nu_snow"],
        E_wall=m["E_membrane"],
        nu_wall=m["nu_membrane"],
        dt=ctx["dt"],
        timestep_fraction=study.simulation["timestep_fraction"],
        values=dict(spec.values),
        cohesion_ratio=m["membrane_cohesion_ratio"],
        law=law,
        deck_e=(ctx["restitution"][0], ctx["restitution"][1]),
    )


@dataclass
class CaseResult:
    """One compared quantity. status: ok / fail (outside tolerance) / error (run failed) / info (reported
    only)."""

    case: str
    quantity: str
    unit: str
    measured: float | None
    reference: float | None
    tolerance: float | None
    tol_kind: str  # "rel" (fraction of the reference) or "abs" (in `unit`)
    status: str
    note: str = ""
    run_s: float = 0.0
    series: dict = field(default_factory=dict, repr=False)

    @property
    def deviation(self) -> float | None:
        if self.measured is None or self.reference is None:
            return None
        if self.tol_kind == "rel":
            return (self.measured - self.reference) / self.reference
        return self.measured - self.reference

    def as_dict(self) -> dict:
        d = asdict(self)
        d.pop("series")
        d["deviation"] = self.deviation
        return d


def judge(case, quantity, unit, measured, reference, tol, kind, note="", info=False, run_s=0.0):
    """The CaseResult of one measured quantity against its reference: ok, fail (outside tol) or info."""
    r = CaseResult(case, quantity, unit, float(measured), float(reference), tol, kind, "ok", note, run_s)
    if info:
        r.status = "info"
    elif not abs(r.deviation) <= tol:
        r.status = "fail"
    return r


class RunFailed(RuntimeError):
    """A verification deck did not finish; the message is LIGGGHTS' first error line."""


# --- theory -------------------------------------------------------------------------------------


def sjkr_net_force(delta: float, k: float, R: float, E_star: float, wall: bool) -> float:
    """Net attraction (SJKR k*A with LIGGGHTS' exact area, minus Hertz) of an equal pair or grain-wall."""
    R_star = R if wall else R / 2.0
    A = physics.sjkr_contact_area(delta, R, math.inf if wall else R)
    return k * A - physics.hertz_force(delta, R_star, E_star)


def sjkr_equilibrium_overlap(k: float, R: float, E_star: float, wall: bool) -> float:
    """Overlap where SJKR attraction and Hertz repulsion balance (about 2.25 times the peak overlap)."""
    R_star = R if wall else R / 2.0
    d_m = math.pi**2 * k**2 * R_star / E_star**2
    return brentq(lambda d: sjkr_net_force(d, k, R, E_star, wall), 1.2 * d_m, 10.0 * d_m, xtol=1e-16)


def sjkr_exact_peak(k: float, R: float, E_star: float, wall: bool) -> float:
    """Largest net attraction of the exact LIGGGHTS contact (lens area), found numerically."""
    d_eq = sjkr_equilibrium_overlap(k, R, E_star, wall)
    res = minimize_scalar(
        lambda d: -sjkr_net_force(d, k, R, E_star, wall),
        bounds=(0.0, d_eq),
        method="bounded",
        options={"xatol": d_eq * 1e-9},
    )
    return -float(res.fun)


# --- running a deck -----------------------------------------------------------------------------


def run_deck(template: str, ctx: dict, folder: Path, timeout_s: float = 300.0) -> tuple[np.ndarray, float]:
    """Render `template`, run it with one MPI rank in `folder` through the piles' launcher
    (calib.sim.runner.launch), return (series.txt as an array, wall s)."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "in.deck").write_text(render(template, {"template": template, **ctx}))
    rc, wall_s, timed_out = launch(folder, 1, timeout_s)
    if timed_out:
        raise RunFailed(f"{folder.name}: wall-clock timeout after {timeout_s:g} s")
    screen = (folder / "screen.txt").read_text(errors="replace")
    if rc != 0 or "SNOWCAL done" not in screen:
        err = first_error(folder)
        raise RunFailed(
            f"{folder.name}: {err or f'LIGGGHTS exited with code {rc}'} (see {folder}/screen.txt)"
        )
    data = np.loadtxt(folder / "series.txt", skiprows=1, ndmin=2)
    return data, wall_s


def _pairs(snow_snow: float, snow_wall: float, wall_wall: float = 0.0) -> list[float]:
    return [snow_snow, snow_wall, snow_wall, wall_wall]


def case_context(
    mat: Material,
    case: str,
    grains: list[dict],
    *,
    restitution,
    friction,
    rolling,
    cohesion,
    dt: float,
    wall: bool,
    box: list[float],
    limit_force: bool | None = None,
    **extra,
) -> dict:
    """The template context of one verification deck: material, contact law (the funnel deck's), grains."""
    law = dict(mat.law)
    if limit_force is not None:
        law["limit_force"] = limit_force
        law["wall"] = {**law["wall"], "limit_force": limit_force}
    ctx = {
        "case": case,
        "box": box,
        "skin": 0.1 * mat.radius,
        "E": [mat.E, mat.E_wall],
        "nu": [mat.nu, mat.nu_wall],
        "restitution": restitution,
        "friction": friction,
        "rolling": rolling,
        "cohesion": cohesion,
        "dt": dt,
        "grains": grains,
        "density": mat.density,
        "radius": mat.radius,
        **{k: law[k] for k in LAW_KEYS},
        "wall": {**law["wall"], "z": 0.0} if wall else None,
    }
    ctx.update(extra)
    return ctx


def _crossing(t: np.ndarray, y: np.ndarray, falling: bool) -> float:
    """Time where y first crosses zero downwards (falling) or, after that, upwards; linear interpolation."""
    below = y < 0.0
    idx = np.flatnonzero(below[1:] & ~below[:-1]) if falling else np.flatnonzero(~below[1:] & below[:-1])
    if idx.size == 0:
        raise RunFailed("no contact crossing found in the series")
    i = idx[0]
    return float(t[i] - y[i] * (t[i + 1] - t[i]) / (y[i + 1] - y[i]))


# --- cases --------------------------------------------------------------------------------------


def impact(
    mat: Material,
    folder: Path,
    pair: str,
    e_set: float,
    dt: float,
    label: str,
    limit_force: bool | None = None,
    info: bool = False,
    realised: bool = False,
) -> list[CaseResult]:
    """Head-on impact at IMPACT_SPEED without gravity: restitution and contact time against the law's exact
    solution (Hertz's analytic contact time when e = 1). `realised`: LIGGGHTS is given the input that the
    inverse of the limitForce law (physics.liggghts_restitution_input) finds for e_set, and the measured
    restitution is compared with e_set itself."""
    R, v = mat.radius, IMPACT_SPEED
    m_s, R_s, E_s = mat.pair(pair)
    wall = pair == "snow-wall"
    lf = (
        (mat.law["wall"]["limit_force"] if wall else mat.law["limit_force"])
        if limit_force is None
        else limit_force
    )
    gap = 0.05 * R
    if wall:
        grains = [{"pos": [0.0, 0.0, R + gap], "vel": [0.0, 0.0, -v]}]
        box = [-2 * R, 2 * R, -2 * R, 2 * R, -2 * R, 6 * R]
    else:
        grains = [
            {"pos": [-(R + gap / 2), 0.0, 0.0], "vel": [v / 2, 0.0, 0.0]},
            {"pos": [R + gap / 2, 0.0, 0.0], "vel": [-v / 2, 0.0, 0.0]},
        ]
        box = [-6 * R, 6 * R, -2 * R, 2 * R, -2 * R, 2 * R]
    e_target = e_set
    if realised:
        e_set = physics.deck_restitution(e_target, "realised", lf)
    e_ref, tc_ref = (
        (1.0, physics.hertz_contact_time(m_s, R_s, E_s, v))
        if e_set >= 1.0
        else physics.liggghts_hertz_impact(e_set, m_s, R_s, E_s, v, lf)
    )
    steps = int(math.ceil((gap / v + 2.5 * tc_ref) / dt))
    ctx = case_context(
        mat,
        label,
        grains,
        restitution=_pairs(e_set, e_set, 0.5),
        friction=_pairs(0.0, 0.0),
        rolling=_pairs(0.0, 0.0),
        cohesion=_pairs(0.0, 0.0),
        dt=dt,
        wall=wall,
        box=box,
        limit_force=limit_force,
        steps=steps,
    )
    data, wall_s = run_deck("verify_impact.in.j2", ctx, folder / label)
    t, g, vn = data[:, 0], data[:, 1], data[:, 2]
    t_in, t_out = _crossing(t, g, True), _crossing(t, g, False)
    e_meas = vn[-1] / v
    nsteps = tc_ref / dt
    where = f"{pair}, v = {v:g} m/s, dt = {dt:.3g} s ({nsteps:.0f} steps per contact)"
    out = []
    if e_set < 1.0:
        src = "set e" if not lf else f"law with limitForce (set e = {e_set:g})"
        if realised:
            src = f"the study's realised e (LIGGGHTS given {e_set:.5g} by the inverse of the limitForce law)"
            e_ref = e_target
        out.append(
            judge(
                label,
                "restitution",
                "-",
                e_meas,
                e_ref,
                0.02,
                "rel",
                f"{where}; reference: {src}",
                info=info,
                run_s=wall_s,
            )
        )
    ref_src = "Hertz analytic" if e_set >= 1.0 else "exact solution of the damped law"
    out.append(
        judge(
            label,
            "contact time",
            "s",
            t_out - t_in,
            tc_ref,
            0.02,
            "rel",
            f"{where}; reference: {ref_src}",
            info=info,
            run_s=wall_s,
        )
    )
    out[0].series = {"t": t, "gap": g, "vn": vn}
    return out


def slide(mat: Material, folder: Path) -> list[CaseResult]:
    """A grain on the membrane under gravity tilted by theta (= a tilted wall). A lone sphere would roll
    instead of slide, so rolling friction is set to 2 (> mu: the rolling limit holds beyond the sliding one).
    Below atan(mu) it must stick; above it, it slides with a = g (sin theta - mu cos theta): each run above
    the threshold gives mu and so the onset angle."""
    R, mu = mat.radius, mat.values["X5"]
    _, R_s, E_s = mat.pair("snow-wall")
    onset = math.degrees(math.atan(mu))
    T, every = 0.05, 5
    steps = int(math.ceil(T / mat.dt))
    results, estimates, creep = [], [], None
    run_s = 0.0
    for off in (-0.25, 0.25, 1.0, 2.0, 4.0):
        th = math.radians(onset + off)
        fn = mat.mass * G * math.cos(th)
        d0 = (3.0 * fn / (4.0 * E_s * math.sqrt(R_s))) ** (2.0 / 3.0)
        ctx = case_context(
            mat,
            "slide",
            [{"pos": [0.0, 0.0, R - d0], "vel": [0.0, 0.0, 0.0]}],
            restitution=_pairs(mat.deck_e[1], mat.deck_e[1], 0.5),
            friction=_pairs(mu, mu),
            rolling=_pairs(2.0, 2.0),
            cohesion=_pairs(0.0, 0.0),
            dt=mat.dt,
            wall=True,
            box=[-0.05, 0.05, -2 * R, 2 * R, -2 * R, 4 * R],
            gdir=[math.sin(th), 0.0, -math.cos(th)],
            every=every,
            steps=steps,
        )
        data, s = run_deck("verify_slide.in.j2", ctx, folder / f"slide_{off:+.2f}deg")
        run_s += s
        t, x = data[:, 0], data[:, 1]
        late = t >= T / 2
        if off < 0:
            creep = float(x[late].max() - x[late].min())
            continue
        a = 2.0 * np.polyfit(t[late], x[late], 2)[0]
        mu_est = (math.sin(th) - a / G) / math.cos(th)
        estimates.append(math.degrees(math.atan(mu_est)))
    results.append(
        judge(
            "slide",
            "creep at atan(mu) - 0.25 deg",
            "um",
            creep * 1e6,
            0.0,
            0.1,
            "abs",
            f"mu = {mu:g} membrane; must stick (elastic creep only) over {T / 2:g} s",
            run_s=run_s,
        )
    )
    mean = float(np.mean(estimates))
    results.append(
        judge(
            "slide",
            "onset angle",
            "deg",
            mean,
            onset,
            0.5,
            "abs",
            "from the sliding acceleration at atan(mu) + 0.25, 1, 2, 4 deg: "
            + ", ".join(f"{e:.3f}" for e in estimates),
            run_s=run_s,
        )
    )
    return results


def roll(mat: Material, folder: Path, pair: str) -> list[CaseResult]:
    """A spinning grain pressed with its weight against a fixed grain or the wall, sliding friction 0: the
    epsd2 torque slows it at I alpha = mu_r L F_n. Measures the lever L (LIGGGHTS docs: R*; EDEM: R)."""
    R, wall = mat.radius, pair == "snow-wall"
    _, R_s, E_s = mat.pair(pair)
    mu_r = mat.values["X6" if wall else "X3"]
    F = mat.mass * G
    d0 = (3.0 * F / (4.0 * E_s * math.sqrt(R_s))) ** (2.0 / 3.0)
    w0 = 10.0
    inertia = 0.4 * mat.mass * R**2
    t_stop = w0 * inertia / (mu_r * R_s * F)
    if wall:
        grains = [{"pos": [0.0, 0.0, R - d0], "vel": [0.0, 0.0, 0.0], "omega": [w0, 0.0, 0.0]}]
        press, axis, moving = [0.0, 0.0, -F], 1, 1
        box = [-2 * R, 2 * R, -2 * R, 2 * R, -2 * R, 4 * R]
    else:
        grains = [
            {"pos": [0.0, 0.0, 0.0], "vel": [0.0, 0.0, 0.0]},
            {"pos": [2 * R - d0, 0.0, 0.0], "vel": [0.0, 0.0, 0.0], "omega": [0.0, w0, 0.0]},
        ]
        press, axis, moving = [-F, 0.0, 0.0], 2, 2
        box = [-2 * R, 4 * R, -2 * R, 2 * R, -2 * R, 2 * R]
    label = f"roll_{'wall' if wall else 'grain'}"
    ctx = case_context(
        mat,
        label,
        grains,
        restitution=_pairs(*mat.deck_e, 0.5),
        friction=_pairs(0.0, 0.0),
        rolling=_pairs(mu_r, mu_r),
        cohesion=_pairs(0.0, 0.0),
        dt=mat.dt,
        wall=wall,
        box=box,
        press=press,
        axis=axis,
        moving=moving,
        every=5,
        steps=int(math.ceil(2.5 * t_stop / mat.dt)),
    )
    data, wall_s = run_deck("verify_roll.in.j2", ctx, folder / label)
    t, w = data[:, 0], data[:, 1]
    sel = (w < 0.8 * w0) & (w > 0.2 * w0)
    if sel.sum() < 5:
        raise RunFailed(f"{label}: the spin did not decay through 80 % .. 20 % of its start")
    alpha = -np.polyfit(t[sel], w[sel], 1)[0]
    lever = inertia * alpha / (mu_r * F)
    r = judge(
        label,
        "rolling lever / R",
        "-",
        lever / R,
        R_s / R,
        0.02,
        "rel",
        f"{pair}, mu_r = {mu_r:g}, F_n = weight; torque/(mu_r F_n R); LIGGGHTS docs R* = "
        f"{R_s / R:g} R, EDEM R",
        run_s=wall_s,
    )
    r.series = {"t": t, "omega": w}
    return [r]


def pulloff(mat: Material, folder: Path, pair: str) -> list[CaseResult]:
    """The grain leaves a fixed grain (or the wall) at PULL_SPEED from its cohesive equilibrium overlap; the
    largest attraction read off the contact is the pull-off force, against the JKR value 1.5 pi W R* of the
    surface energy that the k <-> gamma rule (physics.surface_energy_from_sjkr_k) reports for this k."""
    R, wall = mat.radius, pair == "snow-wall"
    _, R_s, E_s = mat.pair(pair)
    k = mat.values["X0"] * (mat.cohesion_ratio if wall else 1.0)
    gamma = physics.surface_energy_from_sjkr_k(k, R_s, E_s)
    f_rule = physics.jkr_pulloff_force(2.0 * gamma, R_s)
    d_eq = sjkr_equilibrium_overlap(k, R, E_s, wall)
    if wall:
        grains = [{"pos": [0.0, 0.0, R - d_eq], "vel": [0.0, 0.0, PULL_SPEED]}]
        axis, moving, box = 3, 1, [-2 * R, 2 * R, -2 * R, 2 * R, -2 * R, 4 * R]
    else:
        grains = [
            {"pos": [0.0, 0.0, 0.0], "vel": [0.0, 0.0, 0.0]},
            {"pos": [2 * R - d_eq, 0.0, 0.0], "vel": [PULL_SPEED, 0.0, 0.0]},
        ]
        axis, moving, box = 1, 2, [-2 * R, 4 * R, -2 * R, 2 * R, -2 * R, 2 * R]
    label = f"pulloff_{'wall' if wall else 'grain'}"
    ctx = case_context(
        mat,
        label,
        grains,
        restitution=_pairs(*mat.deck_e, 0.5),
        friction=_pairs(0.0, 0.0),
        rolling=_pairs(0.0, 0.0),
        cohesion=_pairs(k, k),
        dt=mat.dt,
        wall=wall,
        box=box,
        axis=axis,
        moving=moving,
        every=10,
        steps=int(math.ceil(1.3 * d_eq / PULL_SPEED / mat.dt)),
    )
    data, wall_s = run_deck("verify_pulloff.in.j2", ctx, folder / label)
    g, f = data[:, 1], data[:, 2]
    f_meas = float((-f).max())
    r = judge(
        label,
        "pull-off force",
        "N",
        f_meas,
        f_rule,
        0.02,
        "rel",
        f"{pair}, k = {k:.3g} J/m3 -> gamma = {gamma:.4g} J/m2 (rule 'pulloff'); exact lens-area "
        f"peak {sjkr_exact_peak(k, R, E_s, wall):.4g} N",
        run_s=wall_s,
    )
    r.series = {"overlap": -g, "force": -f, "k": k, "wall": wall, "E_star": E_s, "radius": R}
    return [r]


def energy(mat: Material, folder: Path) -> list[CaseResult]:
    """Three grains bouncing on a vertical line between two walls, no gravity, e = 1, no friction, at the
    study's time step: the kinetic energy at contact-free instants must stay within 1 % of its start."""
    R = mat.radius
    zs, vs = [2.0 * R, 5.0 * R, 8.0 * R], [-0.4, 0.3, -0.2]
    ztop = 11.0 * R
    grains = [{"pos": [0.0, 0.0, z], "vel": [0.0, 0.0, v]} for z, v in zip(zs, vs)]
    T = 0.2
    ctx = case_context(
        mat,
        "energy",
        grains,
        restitution=_pairs(1.0, 1.0, 0.5),
        friction=_pairs(0.0, 0.0),
        rolling=_pairs(0.0, 0.0),
        cohesion=_pairs(0.0, 0.0),
        dt=mat.dt,
        wall=True,
        box=[-2 * R, 2 * R, -2 * R, 2 * R, -2 * R, 13 * R],
        ztop=ztop,
        every=1,
        steps=int(math.ceil(T / mat.dt)),
    )
    data, wall_s = run_deck("verify_elastic.in.j2", ctx, folder / "energy")
    ke, z = data[:, 1], data[:, 2:]
    gaps = np.column_stack([z[:, 0] - R, np.diff(z, axis=1) - 2 * R, ztop - z[:, -1] - R])
    free = (gaps > 0).all(axis=1)
    contacts = int(((gaps[1:] < 0) & (gaps[:-1] >= 0)).sum())
    ke_free = ke[free]
    drift = float((ke_free[-1] - ke_free[0]) / ke_free[0])
    worst = float(np.abs(ke_free / ke_free[0] - 1.0).max())
    r = judge(
        "energy",
        "kinetic energy drift",
        "-",
        drift,
        0.0,
        0.01,
        "abs",
        f"{contacts} contacts in {T:g} s at dt = {mat.dt:.3g} s ({mat.timestep_fraction:g} of Rayleigh); "
        f"largest excursion {worst:.2e}",
        run_s=wall_s,
    )
    return [r]


# --- the suite ----------------------------------------------------------------------------------


def cases(mat: Material):
    """(name, callable(folder) -> results) for every case, in the order they run."""
    fine = mat.dt / FINE
    e_gg, e_gw = mat.deck_e
    x1, x4 = mat.values["X1"], mat.values["X4"]
    return [
        ("impact_grain", lambda f: impact(mat, f, "snow-snow", e_gg, fine, "impact_grain")),
        ("impact_wall", lambda f: impact(mat, f, "snow-wall", e_gw, fine, "impact_wall")),
        (
            "impact_grain_nolimit",
            lambda f: impact(mat, f, "snow-snow", e_gg, fine, "impact_grain_nolimit", limit_force=False),
        ),
        (
            "impact_grain_realised",
            lambda f: impact(mat, f, "snow-snow", x1, fine, "impact_grain_realised", realised=True),
        ),
        (
            "impact_wall_realised",
            lambda f: impact(mat, f, "snow-wall", x4, fine, "impact_wall_realised", realised=True),
        ),
        ("hertz_grain", lambda f: impact(mat, f, "snow-snow", 1.0, fine, "hertz_grain")),
        ("hertz_wall", lambda f: impact(mat, f, "snow-wall", 1.0, fine, "hertz_wall")),
        (
            "impact_grain_study_dt",
            lambda f: impact(mat, f, "snow-snow", e_gg, mat.dt, "impact_grain_study_dt", info=True),
        ),
        (
            "impact_wall_study_dt",
            lambda f: impact(mat, f, "snow-wall", e_gw, mat.dt, "impact_wall_study_dt", info=True),
        ),
        (
            "impact_grain_realised_study_dt",
            lambda f: impact(
                mat, f, "snow-snow", x1, mat.dt, "impact_grain_realised_study_dt", info=True, realised=True
            ),
        ),
        (
            "impact_wall_realised_study_dt",
            lambda f: impact(
                mat, f, "snow-wall", x4, mat.dt, "impact_wall_realised_study_dt", info=True, realised=True
            ),
        ),
        ("slide", lambda f: slide(mat, f)),
        ("roll_grain", lambda f: roll(mat, f, "snow-snow")),
        ("roll_wall", lambda f: roll(mat, f, "snow-wall")),
        ("pulloff_grain", lambda f: pulloff(mat, f, "snow-snow")),
        ("pulloff_wall", lambda f: pulloff(mat, f, "snow-wall")),
        ("energy", lambda f: energy(mat, f)),
    ]


def run_suite(mat: Material, folder: Path, only: list[str] | None = None, progress=None) -> list[CaseResult]:
    """Run every case (or those named in `only`) in sub-folders of `folder`; a failed run is a result with
    status 'error' and its reason, never dropped. `progress(name, i, n)` is called before each case."""
    todo = [(n, fn) for n, fn in cases(mat) if not only or n in only]
    out: list[CaseResult] = []
    for i, (name, fn) in enumerate(todo):
        if progress:
            progress(name, i, len(todo))
        try:
            out.extend(fn(Path(folder)))
        except RunFailed as err:
            out.append(CaseResult(name, "run", "-", None, None, None, "abs", "error", str(err)))
    return out


def case_names() -> list[str]:
    dummy = Material(
        1e-3,
        500.0,
        1e7,
        0.3,
        1e8,
        0.4,
        1e-6,
        0.2,
        {f"X{i}": 0.5 for i in range(7)},
        1.0,
        {"limit_force": True, "wall": {"limit_force": True}},
        (0.5, 0.5),
    )
    return [n for n, _ in cases(dummy)]


def passed(results: list[CaseResult]) -> bool:
    """True when no case failed its tolerance or its run."""
    return all(r.status in ("ok", "info") for r in results)


def _tol_text(r: CaseResult) -> str:
    if r.tolerance is None:
        return "-"
    return f"{100 * r.tolerance:g} %" if r.tol_kind == "rel" else f"{r.tolerance:g} {_unit(r)}".rstrip()


def _dev_text(r: CaseResult) -> str:
    d = r.deviation
    if d is None:
        return "-"
    return f"{100 * d:+.2f} %" if r.tol_kind == "rel" else f"{d:+.3g} {_unit(r)}".rstrip()


def _unit(r: CaseResult) -> str:
    return "" if r.unit == "-" else r.unit


TABLE_COLUMNS = ("case", "quantity", "unit", "measured", "reference", "deviation", "tolerance", "status")


def table_rows(results: list[CaseResult]) -> list[list[str]]:
    """Rows of text for the result table (TABLE_COLUMNS), notes left out."""
    return [
        [
            r.case,
            r.quantity,
            r.unit,
            fmt(r.measured, 5, sig=True),
            fmt(r.reference, 5, sig=True),
            _dev_text(r),
            _tol_text(r),
            r.status,
        ]
        for r in results
    ]


def markdown_table(results: list[CaseResult]) -> str:
    """The result table in markdown, one row per compared quantity, with each case's note."""
    lines = [
        "| " + " | ".join(TABLE_COLUMNS + ("conditions / reference",)) + " |",
        "|" + "---|" * (len(TABLE_COLUMNS) + 1),
    ]
    for r, row in zip(results, table_rows(results)):
        lines.append("| " + " | ".join(row + [r.note.replace("|", "/")]) + " |")
    return "\n".join(lines) + "\n"
