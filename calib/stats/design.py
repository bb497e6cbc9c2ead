"""Experimental designs as DataFrames: Plackett–Burman, foldover, definitive screening, CCD; coding and
bounds."""

from __future__ import annotations

import itertools

import numpy as np
import pandas as pd

from calib.errors import UserError
from calib.model.seeds import is_prime

# Plackett & Burman (1946) first row for N = 12; rows 2..11 are cyclic right-shifts, row 12 all minus.
PB12_GENERATOR = (1, 1, -1, 1, 1, 1, -1, -1, -1, 1, -1)


def _finish(df: pd.DataFrame, seed: int | None) -> pd.DataFrame:
    """Add std_order (1..N) and run_order (= std_order, or a random permutation when seed is given)."""
    df = df.reset_index(drop=True)
    df.insert(0, "std_order", np.arange(1, len(df) + 1))
    order = np.arange(1, len(df) + 1)
    if seed is not None:
        order = np.random.default_rng(seed).permutation(order)
    df.insert(0, "run_order", order)
    return df


def pb12_matrix() -> np.ndarray:
    """The 12 x 11 Plackett–Burman matrix of ±1 built from the published generator."""
    g = np.array(PB12_GENERATOR)
    rows = [np.roll(g, s) for s in range(11)]
    rows.append(-np.ones(11, dtype=int))
    return np.array(rows, dtype=int)


def plackett_burman(factors: list[str], seed: int | None = None) -> pd.DataFrame:
    """12-run PB design: the first len(factors) columns for the factors, the rest as dummy columns d1,
    d2, …"""
    if not 1 <= len(factors) <= 11:
        raise UserError(f"--factors: PB12 takes 1 to 11 factors, got {len(factors)}")
    m = pb12_matrix()
    names = list(factors) + [f"d{i + 1}" for i in range(11 - len(factors))]
    return _finish(pd.DataFrame(m, columns=names), seed)


def dummy_columns(design: pd.DataFrame) -> list[str]:
    """Names of the dummy (unused) columns d1, d2, … of a PB design."""
    return [c for c in design.columns if c.startswith("d") and c[1:].isdigit()]


def foldover(design: pd.DataFrame, seed: int | None = None) -> pd.DataFrame:
    """Full foldover: the design followed by its mirror image (all signs flipped); main effects clear of
    2FI."""
    cols = [c for c in design.columns if c not in ("run_order", "std_order")]
    base = design[cols].reset_index(drop=True)
    return _finish(pd.concat([base, -base], ignore_index=True), seed)


def conference_matrix(order: int) -> np.ndarray:
    """Paley conference matrix C (zero diagonal, ±1 elsewhere, CᵀC = (order−1)I) for order−1 prime."""
    q = order - 1
    if not is_prime(q) or q == 2:
        raise UserError(
            f"conference matrix of order {order} not available (need order−1 an odd prime); "
            "use fewer/more factors"
        )
    residues = {(x * x) % q for x in range(1, q)}
    chi = np.array([0] + [1 if r in residues else -1 for r in range(1, q)])
    Q = np.array([[chi[(j - i) % q] for j in range(q)] for i in range(q)])
    C = np.zeros((order, order), dtype=int)
    C[0, 1:] = 1
    C[1:, 0] = -1 if q % 4 == 3 else 1
    C[1:, 1:] = Q
    return C


def definitive_screening(factors: list[str], seed: int | None = None) -> pd.DataFrame:
    """Jones & Nachtsheim (2011) DSD: rows [C; −C; 0] of a conference matrix, 2m+1 runs (m even) or 2m+3
    (m odd)."""
    m = len(factors)
    if m < 3:
        raise UserError(f"--factors: a definitive screening design needs at least 3 factors, got {m}")
    order = m if m % 2 == 0 else m + 1
    C = conference_matrix(order)[:, :m]
    rows = np.vstack([C, -C, np.zeros((1, m), dtype=int)])
    return _finish(pd.DataFrame(rows, columns=list(factors)), seed)


SCREENING_DESIGNS = ("pb", "foldover", "dsd")


def screening_design(kind: str, factors: list[str], seed: int | None = None) -> pd.DataFrame:
    """The screening design named `kind`: pb (Plackett–Burman 12), foldover (PB 24) or dsd (definitive
    screening)."""
    if kind == "pb":
        return plackett_burman(factors, seed)
    if kind == "foldover":
        return foldover(plackett_burman(factors), seed)
    if kind == "dsd":
        return definitive_screening(factors, seed)
    raise UserError(f"--design {kind}: use {', '.join(SCREENING_DESIGNS[:-1])} or {SCREENING_DESIGNS[-1]}")


def ccd_alpha(k: int, alpha: str | float = "rotatable", n_centre: int = 14) -> float:
    """Axial distance: 'rotatable' (2^k)^(1/4), 'orthogonal' (QF/4)^(1/4) with Q=(√(F+T)−√F)², T=2k+n0,
    'face' 1, or a number."""
    F = 2**k
    if isinstance(alpha, (int, float)) and not isinstance(alpha, bool):
        if alpha <= 0:
            raise UserError(f"--axial must be positive, got {alpha}")
        return float(alpha)
    name = str(alpha).lower()
    if name == "rotatable":
        return F**0.25
    if name == "orthogonal":
        T = 2 * k + n_centre
        Q = (np.sqrt(F + T) - np.sqrt(F)) ** 2
        return float((Q * F / 4) ** 0.25)
    if name == "face":
        return 1.0
    try:
        return ccd_alpha(k, float(name), n_centre)
    except ValueError:
        raise UserError(f"--axial: use rotatable, orthogonal, face or a number, got {alpha!r}") from None


def central_composite(
    factors: list[str], n_centre: int = 14, alpha: str | float = "rotatable", seed: int | None = None
) -> pd.DataFrame:
    """CCD: 2^k factorial, 2k axial at ±α, n_centre centre runs; a `point_type` column says which."""
    k = len(factors)
    if k < 2:
        raise UserError(f"--factors: a CCD needs at least 2 factors, got {k}")
    if n_centre < 0:
        raise UserError(f"--centre must be ≥ 0, got {n_centre}")
    a = ccd_alpha(k, alpha, n_centre)
    fact = np.array(list(itertools.product([-1.0, 1.0], repeat=k)))[:, ::-1]  # Yates order: A changes fastest
    axial = np.zeros((2 * k, k))
    for i in range(k):
        axial[2 * i, i], axial[2 * i + 1, i] = -a, a
    centre = np.zeros((n_centre, k))
    df = pd.DataFrame(np.vstack([fact, axial, centre]), columns=list(factors))
    df["point_type"] = ["factorial"] * len(fact) + ["axial"] * len(axial) + ["centre"] * n_centre
    return _finish(df, seed)


def _check_ranges(ranges: dict[str, tuple[float, float]]) -> None:
    for f, (lo, hi) in ranges.items():
        if not lo < hi:
            raise UserError(f"--ranges: {f} low {lo} must be below high {hi}")


def to_actual(coded: pd.DataFrame, ranges: dict[str, tuple[float, float]]) -> pd.DataFrame:
    """Coded (−1 = low, +1 = high) → actual units for the columns named in ranges; other columns kept."""
    _check_ranges(ranges)
    out = coded.copy()
    for f, (lo, hi) in ranges.items():
        out[f] = (lo + hi) / 2 + coded[f].astype(float) * (hi - lo) / 2
    return out


def to_coded(actual: pd.DataFrame, ranges: dict[str, tuple[float, float]]) -> pd.DataFrame:
    """Actual units → coded for the columns named in ranges; other columns kept."""
    _check_ranges(ranges)
    out = actual.copy()
    for f, (lo, hi) in ranges.items():
        out[f] = (actual[f].astype(float) - (lo + hi) / 2) / ((hi - lo) / 2)
    return out


def check_bounds(
    actual: pd.DataFrame, bounds: dict[str, tuple[float, float]], mode: str = "refuse"
) -> tuple[pd.DataFrame, list[str]]:
    """Flag runs outside physical bounds (e.g. axial points below 0): 'refuse' raises UserError, 'clip'
    clips and warns."""
    if mode not in ("refuse", "clip"):
        raise ValueError("mode must be 'refuse' or 'clip'")
    out, warnings = actual.copy(), []
    for f, (lo, hi) in bounds.items():
        bad = (out[f] < lo) | (out[f] > hi)
        if not bad.any():
            continue
        vals = ", ".join(f"{v:g}" for v in out.loc[bad, f].unique())
        msg = f"{f}: {int(bad.sum())} run(s) at {vals} outside physical bounds [{lo:g}, {hi:g}]"
        if mode == "refuse":
            raise UserError(msg + "; narrow the range, use --axial face, or clip")
        out[f] = out[f].clip(lo, hi)
        warnings.append(msg + "; clipped (the design is no longer rotatable/orthogonal)")
    return out, warnings


def ascent_path(
    effects: dict[str, float],
    current: float,
    target: float,
    ranges: dict[str, tuple[float, float]],
    steps: int = 6,
    start: str = "edge",
    proportional: bool = True,
    beyond: int = 0,
) -> pd.DataFrame:
    """Steepest ascent/descent path toward target, in actual units (one row per step, factors not in
    effects at centre).

    Direction per factor = sign(effect)·sign(target − current). The factor with the largest |effect| moves
    over its whole coded range ('edge': −1 → +1 across the steps) or half of it ('centre': 0 → +1);
    the others move in proportion to |effect| (or equally when proportional=False). `beyond` more steps
    continue the line past +1 with the same spacing, outside the screening box.
    """
    _check_ranges(ranges)
    if steps < 2:
        raise UserError(f"ascent steps must be ≥ 2, got {steps}")
    missing = [f for f in effects if f not in ranges]
    if missing:
        raise UserError(f"--ranges: no range for factor(s) {', '.join(missing)}")
    if start not in ("edge", "centre"):
        raise ValueError("start must be 'edge' or 'centre'")
    if beyond < 0:
        raise UserError(f"ascent: --beyond must be ≥ 0, got {beyond}")
    sgn_t = np.sign(target - current) or 1.0
    emax = max(abs(e) for e in effects.values()) or 1.0
    s = np.linspace(-1.0 if start == "edge" else 0.0, 1.0, steps)
    s = np.concatenate([s, 1.0 + (s[1] - s[0]) * np.arange(1, beyond + 1)])
    coded = {}
    for f in ranges:
        e = effects.get(f, 0.0)
        scale = abs(e) / emax if proportional else float(e != 0)
        coded[f] = np.sign(e) * sgn_t * scale * s
    df = to_actual(pd.DataFrame(coded), ranges)
    df.insert(0, "step", np.arange(1, len(s) + 1))
    return df


def pick_ccd_ranges(path: pd.DataFrame, responses, target: float) -> dict:
    """Step whose response is closest to target; its neighbours give the CCD low/high of each moving factor.

    Returns {'best_step', 'centre', 'ranges': {factor: (low, high)}, 'warnings': [...]}.
    """
    y = np.asarray(responses, dtype=float)
    if len(y) != len(path):
        raise UserError(f"ascent: {len(y)} responses for {len(path)} steps")
    b = int(np.nanargmin(np.abs(y - target)))
    warnings = []
    if b in (0, len(path) - 1):
        warnings.append(
            f"step {b + 1} (an end of the path) is closest to {target}; "
            "the target may lie beyond the path — extend it"
        )
    lo_row, hi_row = path.iloc[max(b - 1, 0)], path.iloc[min(b + 1, len(path) - 1)]
    factors = [c for c in path.columns if c != "step"]
    ranges = {}
    for f in factors:
        a, c = float(lo_row[f]), float(hi_row[f])
        if a != c:
            ranges[f] = (min(a, c), max(a, c))
    centre = {f: float(path.iloc[b][f]) for f in factors}
    return {"best_step": b + 1, "centre": centre, "ranges": ranges, "warnings": warnings}
