"""Plots of `snowcal verify`: impact velocity, spin decay under rolling friction, SJKR force-overlap."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from calib.sim.verify import sjkr_net_force


def _legend(ax) -> None:
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)


def verify_plot(results, path) -> Path:
    """One figure with three panels from the recorded series of the cases that ran (missing ones left
    blank)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by_case = {r.case: r for r in results if r.series}
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    ax = axes[0]
    for name, style in (
        ("impact_grain", "-"),
        ("impact_grain_study_dt", "o--"),
        ("impact_grain_nolimit", ":"),
    ):
        r = by_case.get(name)
        if r:
            s = r.series
            t0 = s["t"][np.argmax(s["gap"] < 0)] if (s["gap"] < 0).any() else 0.0
            ax.plot((s["t"] - t0) * 1e3, s["vn"], style, ms=3, label=name)
    ax.set(
        xlabel="time from first contact (ms)",
        ylabel="relative normal velocity (m/s)",
        title="grain-grain impact",
        xlim=(-0.05, 0.3),
    )
    _legend(ax)
    ax = axes[1]
    for name in ("roll_grain", "roll_wall"):
        r = by_case.get(name)
        if r:
            ax.plot(r.series["t"] * 1e3, r.series["omega"], label=f"{name}: lever {r.measured:.4f} R")
    ax.set(xlabel="time (ms)", ylabel="spin (rad/s)", title="epsd2 rolling friction: spin decay")
    _legend(ax)
    ax = axes[2]
    for name in ("pulloff_grain", "pulloff_wall"):
        r = by_case.get(name)
        if r:
            s = r.series
            d = np.linspace(0.0, float(s["overlap"].max()), 200)
            ax.plot(s["overlap"] * 1e6, s["force"] * 1e6, label=f"{name} (LIGGGHTS)")
            R = r.series.get("radius")
            if R:
                th = [sjkr_net_force(x, s["k"], R, s["E_star"], s["wall"]) for x in d]
                ax.plot(d * 1e6, np.array(th) * 1e6, "k:", lw=1)
            ax.axhline(r.reference * 1e6, color="grey", lw=0.8, ls="--")
    ax.set(
        xlabel="overlap (um)", ylabel="attraction (uN)", title="SJKR pull-off (dotted: theory, dashed: rule)"
    )
    _legend(ax)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
