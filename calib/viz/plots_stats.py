"""Figures for the statistics stages (matplotlib, Agg). Each function takes results and a path, returns
the path."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
from scipy import stats

from calib.model.study import PARAMETERS

_UNITS = {"_J_m3": "J/m³"}


def pyplot():
    """matplotlib.pyplot on the Agg backend, imported on first use (it is the slowest import of the
    package)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig, path) -> Path:
    """Write `fig` as a PNG (tight layout, 120 dpi), close it, return the path."""
    plt = pyplot()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def axis_label(name: str, actual: bool) -> str:
    """An axis label for a factor: coded units, or its physical unit (X0 in J/m³) and what it is."""
    if not actual:
        return f"{name} (coded)"
    if name not in PARAMETERS:
        return name
    what, suffix, _ = PARAMETERS[name]
    unit = _UNITS.get(suffix, "")
    return f"{name} {what.replace('_', ' ', 1).replace('_', '-')}" + (f" ({unit})" if unit else "")


def pareto_effects(pb, path, title: str = "Plackett–Burman effects") -> Path:
    """Pareto chart of |effect| (PBResult), with the t critical line when an error estimate exists."""
    tab = pb.table.sort_values("ss", ascending=True)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 0.4 * len(tab) + 1.5))
    colours = ["tab:red" if e > 0 else "tab:blue" for e in tab["effect"]]
    ax.barh(tab.index.astype(str), tab["effect"].abs(), color=colours)
    if pb.error_df > 0 and np.isfinite(pb.ms_error):
        crit = stats.t.ppf(1 - pb.alpha / 2, pb.error_df) * 2 * np.sqrt(pb.ms_error / pb.n_runs)
        ax.axvline(crit, ls="--", c="k", label=f"t crit (α={pb.alpha}, {pb.error_source})")
        ax.legend(loc="lower right", fontsize=8)
    ax.set_xlabel("|effect| (red positive, blue negative)")
    ax.set_title(title)
    return save(fig, path)


def qq_plot(qq, path, title: str = "Q–Q plot of residuals") -> Path:
    """Q–Q plot (paper rule QQResult): outliers red, others blue, reference line dotted."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5, 4.5))
    bad = qq.flags[qq.order]
    ax.plot(qq.z, qq.reference, ":", c="k", label="reference μ + σZ")
    ax.scatter(qq.z[~bad], qq.sorted_resid[~bad], c="tab:blue", s=18, label="normal")
    ax.scatter(qq.z[bad], qq.sorted_resid[bad], c="red", s=28, label="outlier")
    for z, u, i in zip(qq.z[bad], qq.sorted_resid[bad], qq.order[bad]):
        ax.annotate(str(i), (z, u), fontsize=7, xytext=(3, 3), textcoords="offset points")
    ax.set_xlabel("theoretical quantile Z(i)")
    ax.set_ylabel("residual")
    ax.set_title(title)
    ax.legend(fontsize=8)
    return save(fig, path)


def contour_plots(
    model,
    path,
    ranges=None,
    levels: int = 15,
    target: float | None = None,
    label: str = "predicted angle of repose (°)",
) -> Path:
    """Response contours for every factor pair, other factors at the centre (coded axes unless ranges
    given); each colour bar names the response, the target's contour is red."""
    k = len(model.factors)
    pairs = list(itertools.combinations(range(k), 2))
    ncol = min(3, len(pairs))
    nrow = int(np.ceil(len(pairs) / ncol))
    plt = pyplot()
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.6 * ncol, 4.0 * nrow), squeeze=False)
    g = np.linspace(-1, 1, 41)
    for ax, (i, j) in zip(axes.flat, pairs):
        A, B = np.meshgrid(g, g)
        X = np.zeros((A.size, k))
        X[:, i], X[:, j] = A.ravel(), B.ravel()
        Z = model.predict(X).reshape(A.shape)
        fi, fj = model.factors[i], model.factors[j]
        xa, xb = A, B
        if ranges:
            xa = (ranges[fi][0] + ranges[fi][1]) / 2 + A * (ranges[fi][1] - ranges[fi][0]) / 2
            xb = (ranges[fj][0] + ranges[fj][1]) / 2 + B * (ranges[fj][1] - ranges[fj][0]) / 2
        cs = ax.contourf(xa, xb, Z, levels=levels, cmap="viridis")
        fig.colorbar(cs, ax=ax).set_label(label, fontsize=9)
        if target is not None and Z.min() <= target <= Z.max():
            ax.contour(xa, xb, Z, levels=[target], colors="red", linewidths=1.5)
        ax.set_xlabel(axis_label(fi, bool(ranges)), fontsize=9)
        ax.set_ylabel(axis_label(fj, bool(ranges)), fontsize=9)
        ax.ticklabel_format(axis="both", style="sci", scilimits=(-3, 4))
    if target is not None:
        fig.suptitle(f"red: ŷ = target {target:g}; other factors at their centre", fontsize=10)
    for ax in list(axes.flat)[len(pairs) :]:
        ax.axis("off")
    return save(fig, path)


def ascent_plot(path_df, responses, target: float, path) -> Path:
    """Steepest-ascent step vs response with the target line."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.8))
    ax.plot(path_df["step"], responses, "o-", label="response")
    ax.axhline(target, ls="--", c="red", label=f"target {target:g}")
    ax.set_xlabel("step")
    ax.set_ylabel("response")
    ax.legend()
    return save(fig, path)


def _actual_map(extents, name: str):
    """coded -> actual for one factor, read off the level set's extents table (None without actual
    columns): the table holds coded and actual values of the same extremes."""
    cols = ("level_min", "level_max", "band_min", "band_max")
    if extents is None or name not in extents.index or f"{cols[0]}_actual" not in extents.columns:
        return None
    c = np.array([extents.loc[name, k] for k in cols], float)
    a = np.array([extents.loc[name, f"{k}_actual"] for k in cols], float)
    ok = np.isfinite(c) & np.isfinite(a)
    if ok.sum() < 2 or np.ptp(c[ok]) < 1e-9:
        return None
    slope, icpt = np.polyfit(c[ok], a[ok], 1)
    return lambda x: icpt + slope * np.asarray(x, float)


def level_set_plot(ls, path) -> Path:
    """Pairwise scatter of the level set ŷ = target (dark) over the prediction-interval band (light), in
    physical units where the extents give them (X0 in J/m³), else coded."""
    f = list(ls.points.columns)
    pairs = list(itertools.combinations(range(len(f)), 2))
    ncol = min(3, len(pairs))
    nrow = int(np.ceil(len(pairs) / ncol))
    plt = pyplot()
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.4 * ncol, 4.0 * nrow), squeeze=False)
    band = ls.band.sample(min(len(ls.band), 4000), random_state=0) if len(ls.band) else ls.band
    maps = {n: _actual_map(getattr(ls, "extents", None), n) for n in f}
    conv = {n: (maps[n] or (lambda x: np.asarray(x, float))) for n in f}
    for ax, (i, j) in zip(axes.flat, pairs):
        a, b = f[i], f[j]
        ax.scatter(
            conv[a](band[a]),
            conv[b](band[b]),
            s=2,
            c="0.8",
            label=f"target in {100 * (1 - ls.alpha):.0f} % PI",
        )
        ax.scatter(conv[a](ls.points[a]), conv[b](ls.points[b]), s=3, c="tab:red", label=f"ŷ = {ls.target:g}")
        ax.set_xlabel(axis_label(a, maps[a] is not None), fontsize=9)
        ax.set_ylabel(axis_label(b, maps[b] is not None), fontsize=9)
        ax.ticklabel_format(axis="both", style="sci", scilimits=(-3, 4))
    axes.flat[0].legend(fontsize=8, markerscale=3)
    for ax in list(axes.flat)[len(pairs) :]:
        ax.axis("off")
    return save(fig, path)
