"""Plots of compare / diagnose / extend (matplotlib, Agg), drawn from their result objects
(calib.validate.results; read by attribute)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from calib.viz.plots_stats import pyplot


def compare_plots(result, meas, folder) -> list[Path]:
    """Predicted vs measured per observable, and residual vs every varied condition/covariate."""
    plt = pyplot()
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    ev = result.arrays
    y, f, sig, sem = ev["y"], ev["f"], ev["sigma"], ev["sem"]
    out = []
    obs = result.observables
    fig, axes = plt.subplots(1, len(obs), figsize=(4.5 * len(obs), 4), squeeze=False)
    for j, o in enumerate(obs):
        ax = axes[0, j]
        ax.errorbar(y[:, j], f[:, j], xerr=ev["sd"][:, j], yerr=sem[:, j], fmt="o", ms=4)
        m = np.isfinite(y[:, j]) & np.isfinite(f[:, j])
        if m.any():
            lo, hi = np.nanmin([y[m, j], f[m, j]]), np.nanmax([y[m, j], f[m, j]])
            ax.plot([lo, hi], [lo, hi], "k--", lw=1)
        ax.set_xlabel(f"measured {o}")
        ax.set_ylabel(f"predicted {o}")
        s = result.by_observable[o]
        ax.set_title(f"RMSE {s['rmse']:.2f}, bias {s['bias']:+.2f}")
    fig.tight_layout()
    p = folder / "predicted_vs_measured.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    out.append(p)
    cols = meas.varied_columns()
    if cols:
        fig, axes = plt.subplots(len(obs), len(cols), figsize=(4 * len(cols), 3.2 * len(obs)), squeeze=False)
        for j, o in enumerate(obs):
            z = (y[:, j] - f[:, j]) / sig[:, j]
            for k, c in enumerate(cols):
                ax = axes[j, k]
                v = meas.column_values(c)
                try:
                    x = np.array(v, float)
                    ax.plot(x, z, "o")
                except (TypeError, ValueError):
                    labels = sorted(set(map(str, v)))
                    ax.plot([labels.index(str(a)) for a in v], z, "o")
                    ax.set_xticks(range(len(labels)), labels)
                ax.axhline(0, color="k", lw=1)
                ax.set_xlabel(c)
                ax.set_ylabel(f"z of {o}")
        fig.tight_layout()
        p = folder / "residuals_vs_conditions.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        out.append(p)
    return out


def diagnosis_plot(result, path) -> Path:
    """Bar chart of -log10 p (nested) and -dBIC per candidate, with the 0.01 line."""
    plt = pyplot()
    eff = result.effects
    names = [e["name"] for e in eff]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    lp = [-np.log10(max(e["p_holm"], 1e-300)) if np.isfinite(e["p_holm"]) else 0 for e in eff]
    axes[0].barh(names, lp, color=["C3" if e["significant"] else "C0" for e in eff])
    axes[0].axvline(2, color="k", ls="--", lw=1)
    axes[0].set_xlabel("-log10 p (Holm); dashed: p = 0.01")
    axes[1].barh(names, [-e["delta_bic"] for e in eff])
    axes[1].set_xlabel("-dBIC (larger = better than the base model)")
    axes[0].invert_yaxis()
    axes[1].invert_yaxis()
    skipped = ", ".join(x["name"] for x in result.skipped)
    fig.suptitle(
        f"{Path(result.measurements or '').name}: {'?' if result.n_rows is None else result.n_rows} rows"
        + (f"; not evaluated (probe runs failed): {skipped}" if skipped else ""),
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def extend_plot(result, path) -> Path:
    """RMSE before and after the effect, all rows and leave-one-condition-out, one panel per observable
    (each in its own unit, with its 1.5 x noise floor line)."""
    plt = pyplot()
    sb, sa = result.summary_before or {}, result.summary_after or {}
    lb, la = result.loo_rmse_before_by_observable or {}, result.loo_rmse_after_by_observable or {}
    obs = [o for o in sb if o in sa] or [result.observable]
    fig, axes = plt.subplots(1, len(obs), figsize=(5 * len(obs), 3.6), squeeze=False)
    labels = ["all rows", "leave-one-condition-out"]
    x = np.arange(2)
    for ax, o in zip(axes[0], obs):
        if o in sb:
            b = [sb[o].get("rmse", np.nan), lb.get(o, np.nan)]
            a = [sa[o].get("rmse", np.nan), la.get(o, np.nan)]
            target = sb[o].get("target_rmse")
        else:  # an older result: the first observable only
            b, a = [result.rmse_before, result.loo_rmse_before], [result.rmse_after, result.loo_rmse_after]
            target = result.target_rmse
        b, a = [np.nan if v is None else v for v in b], [np.nan if v is None else v for v in a]
        ax.bar(x - 0.2, b, 0.4, label="before")
        ax.bar(x + 0.2, a, 0.4, label=f"with {result.effect}")
        if target is not None and np.isfinite(target):
            ax.axhline(target, color="k", ls="--", lw=1, label="1.5 x noise floor")
        ax.set_xticks(x, labels)
        ax.set_ylabel(f"RMSE of {o}")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)
