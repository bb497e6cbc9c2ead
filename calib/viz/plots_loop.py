"""Plots of the report's loop sections (compare, diagnose, extend per measurement set) as PNG data URIs.

Drawn from the read-only views of the loop's results (calib.validate.results: CompareRow, Candidate,
ObservableSummary; this package sits below it and only calls their attributes); "outside the band" means
|z| > BAND_Z, z = (measured - predicted) / sigma, sigma^2 = sd^2 + sem^2.
"""

from __future__ import annotations

import base64
import io
import math

import numpy as np

BAND_Z = 2.0


def num(v) -> float:
    """A finite float or NaN (None, strings, bools and non-finite values give NaN)."""
    if isinstance(v, bool) or v is None:
        return math.nan
    try:
        f = float(v)
    except (TypeError, ValueError):
        return math.nan
    return f if math.isfinite(f) else math.nan


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def fig_uri(fig, dpi: int = 80) -> str:
    """A matplotlib figure as a PNG data URI (closed afterwards)."""
    plt = _plt()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def obs_keys(col: str) -> dict:
    """Keys of one observable in a compare row (the naming of calib.validate.compare.summarise)."""
    base = col.removesuffix("_deg").removesuffix("_mm").removesuffix("_g").removesuffix("_s")
    unit = col[len(base) :]
    return {
        "measured": f"{base}_measured{unit}",
        "predicted": f"{base}_predicted{unit}",
        "sem": f"{base}_predicted_sem{unit}",
        "sigma": f"{base}_sigma{unit}",
        "z": f"{base}_z",
    }


def row_arrays(rows: list, col: str) -> dict:
    """measured, predicted, sem, sd (measured's own SD), z of one observable over the rows (CompareRow)."""
    y, f, sem, sig, z = (
        np.array([num(r.value(col, part)) for r in rows])
        for part in ("measured", "predicted", "sem", "sigma", "z")
    )
    with np.errstate(invalid="ignore"):
        sd = np.sqrt(np.clip(sig**2 - np.nan_to_num(sem) ** 2, 0, None))
    return {"y": y, "f": f, "sem": sem, "sd": sd, "z": z}


def plot_per_condition(rows: list, observables: list[str], after: list[tuple[str, list]]) -> str:
    """Measured (± its SD) and predicted (± SEM) per row and observable; after each extension too."""
    plt = _plt()
    n = len(observables)
    fig, axes = plt.subplots(n, 1, figsize=(7.5, 2.4 * n + 0.4), squeeze=False)
    x = np.arange(len(rows))
    labels = [str(r.label(i)) for i, r in enumerate(rows)]
    for j, col in enumerate(observables):
        ax = axes[j, 0]
        a = row_arrays(rows, col)
        bad = np.isfinite(a["z"]) & (np.abs(a["z"]) > BAND_Z)
        for i in np.where(bad)[0]:
            ax.axvspan(i - 0.45, i + 0.45, color="#fde2e2", zorder=0)
        ax.errorbar(
            x - 0.15, a["y"], yerr=a["sd"], fmt="s", color="k", ms=4, capsize=2, label="measured ± SD"
        )
        ax.errorbar(x, a["f"], yerr=a["sem"], fmt="o", color="C0", ms=4, capsize=2, label="model ± SEM")
        for k, (name, rws) in enumerate(after):
            b = row_arrays(rws, col) if len(rws) == len(rows) else None
            if b is not None:
                ax.errorbar(
                    x + 0.15 * (k + 1),
                    b["f"],
                    yerr=b["sem"],
                    fmt="^",
                    color=f"C{k + 1}",
                    ms=4,
                    capsize=2,
                    label=f"with {name} ± SEM",
                )
        ax.set_ylabel(col, fontsize=8)
        ax.set_xticks(x, labels if j == n - 1 else [""] * len(x), rotation=45, ha="right", fontsize=7)
        ax.tick_params(labelsize=7)
        if j == 0:
            ax.legend(fontsize=7, ncol=3, loc="best")
            ax.set_title(f"red columns: |z| > {BAND_Z:g} for the model as compared", fontsize=8)
    fig.tight_layout()
    return fig_uri(fig)


def plot_residuals(
    rows: list, observables: list[str], varied: dict[str, list], after: list[tuple[str, list]]
) -> str | None:
    """z of every observable against every varied condition and covariate, band |z| <= 2 shaded."""
    if not varied:
        return None
    plt = _plt()
    cols = list(varied)
    fig, axes = plt.subplots(
        len(observables),
        len(cols),
        figsize=(3.0 * len(cols) + 0.6, 2.3 * len(observables) + 0.3),
        squeeze=False,
    )
    for j, o in enumerate(observables):
        z = row_arrays(rows, o)["z"]
        zs_after = [(name, row_arrays(rws, o)["z"]) for name, rws in after if len(rws) == len(rows)]
        for k, c in enumerate(cols):
            ax = axes[j, k]
            v = varied[c]
            xs = np.array([num(x) for x in v])
            if not np.isfinite(xs).any():
                labels = sorted({str(x) for x in v})
                xs = np.array([labels.index(str(x)) for x in v], float)
                ax.set_xticks(range(len(labels)), labels, fontsize=7)
            ax.axhspan(-BAND_Z, BAND_Z, color="#e8f0e8", zorder=0)
            ax.axhline(0, color="k", lw=0.8)
            bad = np.isfinite(z) & (np.abs(z) > BAND_Z)
            ax.plot(xs[~bad], z[~bad], "o", color="C0", ms=4, label="model")
            ax.plot(xs[bad], z[bad], "o", color="C3", ms=5, label=f"|z| > {BAND_Z:g}")
            for m, (name, za) in enumerate(zs_after):
                ax.plot(xs, za, "^", mfc="none", color=f"C{m + 1}", ms=5, label=f"with {name}")
            ax.set_xlabel(c, fontsize=8)
            ax.set_ylabel(f"z of {o}", fontsize=8)
            ax.tick_params(labelsize=7)
            if j == 0 and k == 0:
                ax.legend(fontsize=6)
    fig.tight_layout()
    return fig_uri(fig)


def plot_rmse_fall(before: dict, after: dict, effect: str) -> str | None:
    """RMSE per observable before and after the extension, each in its own unit, with its target (before
    and after: observable -> ObservableSummary)."""
    obs = [o for o in before if o in after]
    if not obs:
        return None
    plt = _plt()
    fig, axes = plt.subplots(1, len(obs), figsize=(2.3 * len(obs) + 0.6, 2.6), squeeze=False)
    for k, o in enumerate(obs):
        ax = axes[0, k]
        b, a = num(before[o].rmse), num(after[o].rmse)
        ax.bar([0, 1], [b, a], color=["C0", "C1"])
        t = num(before[o].target_rmse if before[o].has("target_rmse") else after[o].target_rmse)
        if math.isfinite(t):
            ax.axhline(t, color="k", ls="--", lw=1)
        ax.set_xticks([0, 1], ["before", f"+{effect}"], fontsize=7)
        ax.set_title(f"RMSE {o}", fontsize=8)
        ax.tick_params(labelsize=7)
    fig.suptitle("dashed: target 1.5 × noise floor", fontsize=7)
    fig.tight_layout()
    return fig_uri(fig)


def plot_ranking(effects: list) -> str | None:
    """-log10 Holm p and -ΔBIC per candidate (Candidate views; red: significant)."""
    if not effects:
        return None
    plt = _plt()
    names = [str(e.name if e.has("name") else "?") for e in effects]
    p = [num(e.ranking_p()) for e in effects]
    lp = [-math.log10(max(v, 1e-300)) if math.isfinite(v) else 0.0 for v in p]
    db = [-num(e.delta_bic) if math.isfinite(num(e.delta_bic)) else 0.0 for e in effects]
    fig, axes = plt.subplots(1, 2, figsize=(7.5, 0.35 * len(names) + 1.2))
    axes[0].barh(names, lp, color=["C3" if e.significant else "C0" for e in effects])
    axes[0].axvline(2, color="k", ls="--", lw=1)
    axes[0].set_xlabel("-log10 p (Holm); dashed p = 0.01", fontsize=8)
    axes[1].barh(names, db, color="C2")
    axes[1].set_xlabel("-ΔBIC (larger: better than the base model)", fontsize=8)
    for ax in axes:
        ax.invert_yaxis()
        ax.tick_params(labelsize=7)
    fig.tight_layout()
    return fig_uri(fig)


# ---- sections -----------------------------------------------------------------------------------------
