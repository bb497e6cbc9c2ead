"""Figures of the route's own stages (cohesion scan, main effects, ascent path, verification), matplotlib Agg.

Each function takes the stage's tables and a path and returns the path; the stage calls it, so the stage
folder holds its figures and can be inspected alone.
"""

from __future__ import annotations

import numpy as np

from calib.viz.plots_stats import pyplot, save

STATUS_COLOURS = {
    "ok": "tab:blue",
    "clogged": "tab:red",
    "run-off": "tab:orange",
    "crashed": "k",
    "timeout": "tab:purple",
}


def scan_plot(per, table, suggested: tuple | None, target: float, path):
    """Angle and status of every scan pile vs X0, the suggested X0 range shaded."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    ok = table[table["angle_deg"].notna()]
    ax.plot(per["X0_J_m3"], per["angle_deg"], "-", c="0.6", zorder=1)
    ax.scatter(ok["X0_J_m3_scan"], ok["angle_deg"], c="tab:blue", s=25, label="ok (angle)", zorder=2)
    bad = table[table["angle_deg"].isna()]
    ymin = np.nanmin(table["angle_deg"]) if ok.size else 0.0
    ymin = 0.0 if not np.isfinite(ymin) else ymin
    for st, g in bad.groupby("status"):
        ax.scatter(
            g["X0_J_m3_scan"],
            np.full(len(g), ymin - 2),
            marker="x",
            s=50,
            c=STATUS_COLOURS.get(st, "k"),
            label=f"{st} (no angle)",
            zorder=3,
        )
    if suggested is not None:
        ax.axvspan(suggested[0], suggested[1], color="tab:green", alpha=0.15, label="suggested X0 range")
    ax.axhline(target, ls="--", c="red", lw=1, label=f"target {target:g}°")
    ax.set_xlabel("X0 cohesion energy density k (J/m³)")
    ax.set_ylabel("angle of repose (°)")
    ax.set_title("Cohesion scan: status and angle vs k")
    ax.legend(fontsize=7)
    return save(fig, path)


def main_effects_plot(data, factors, path):
    """Mean angle at the low and the high level of each screening factor."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 3.8))
    for i, f in enumerate(factors):
        lo = data.loc[data[f] < 0, "angle_deg"].mean()
        hi = data.loc[data[f] > 0, "angle_deg"].mean()
        ax.plot([3 * i, 3 * i + 2], [lo, hi], "o-", c="tab:blue")
    ax.axhline(data["angle_deg"].mean(), ls=":", c="k", lw=1)
    ax.set_xticks([3 * i + 1 for i in range(len(factors))], factors)
    ax.set_ylabel("mean angle at −1 / +1 (°)")
    ax.set_title("Main effects (low → high)")
    return save(fig, path)


def ascent_path_plot(steps_df, table, target, path, best):
    """Piles and mean angle along the ascent path, failed steps marked, the CCD range shaded."""
    from matplotlib.ticker import MaxNLocator

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    ok = table[table["angle_deg"].notna()]
    ax.scatter(ok["step"], ok["angle_deg"], s=12, c="0.6", label="piles")
    ax.plot(steps_df["step"], steps_df["angle_deg"], "o-", c="tab:blue", label="mean angle")
    bad = steps_df[steps_df["angle_deg"].isna()]
    if len(bad):
        ax.scatter(
            bad["step"],
            np.full(len(bad), np.nanmin(steps_df["angle_deg"])),
            marker="x",
            c="red",
            s=60,
            label="no angle (failed)",
        )
    ax.axhline(target, ls="--", c="red", lw=1, label=f"target {target:g}°")
    ax.axvspan(
        max(best - 1, 1),
        min(best + 1, steps_df["step"].max()),
        color="tab:green",
        alpha=0.12,
        label="CCD range",
    )
    ax.set_xlabel("ascent step")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # steps are whole numbers
    ax.set_ylabel("angle of repose (°)")
    ax.set_title("Steepest ascent")
    ax.legend(fontsize=7)
    return save(fig, path)


def verification_plot(vt, target, pi, sd, path):
    """Left, right and mean angle of each verification pile against the target and the prediction interval."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    x = vt["pile"].to_numpy()
    ax.plot(x, vt["left_deg"], "v", c="tab:orange", label="left flank")
    ax.plot(x, vt["right_deg"], "^", c="tab:green", label="right flank")
    ax.plot(x, vt["angle_deg"], "o", c="tab:blue", ms=8, label="mean (left, right)")
    ax.axhline(target, ls="--", c="red", label=f"target {target:g}°")
    if sd:
        ax.axhspan(target - sd, target + sd, color="red", alpha=0.08, label=f"target ± SD {sd:g}°")
    ax.axhspan(pi["lower"], pi["upper"], color="tab:blue", alpha=0.1, label="95 % prediction interval")
    ax.set_xlabel("verification pile")
    ax.set_ylabel("angle of repose (°)")
    ax.set_xticks(x)
    ax.legend(fontsize=7)
    ax.set_title("Verification at the optimum")
    return save(fig, path)


def seek_plot(table, grid, target: float, value, verified: tuple | None, parameter: str, unit: str, path):
    """Every pile's angle vs the parameter (failed piles marked at the bottom), the surrogate and its 95 %
    band, the target, and at the value found the verification (mean, CI half-width, piles) with its CI."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.8, 4.4))
    if len(grid):
        ax.fill_between(
            grid["x"], grid["lower_deg"], grid["upper_deg"], color="0.85", label="surrogate 95 % band"
        )
        ax.plot(grid["x"], grid["fit_deg"], "-", c="0.4", lw=1, label="surrogate (local line)")
    ok = table[(table["status"] == "ok") & table["angle_deg"].notna()]
    marks = {"design": "o", "step": "s", "verify": "^"}
    for phase, g in ok.groupby("phase"):
        ax.scatter(
            g["x"], g["angle_deg"], s=22, marker=marks.get(phase, "o"), label=f"{phase} piles", zorder=3
        )
    bad = table[(table["status"] != "ok") | table["angle_deg"].isna()]
    ymin = float(np.nanmin(ok["angle_deg"])) - 3 if len(ok) else target - 10
    for st, g in bad.groupby("status"):
        ax.scatter(
            g["x"],
            np.full(len(g), ymin),
            marker="x",
            s=50,
            c=STATUS_COLOURS.get(st, "k"),
            label=f"{st} (no angle)",
        )
    ax.axhline(target, ls="--", c="red", lw=1, label=f"target {target:g}°")
    if verified is not None and value is not None and np.isfinite(verified[1]):
        mean, half, n = verified
        ax.errorbar(
            [value],
            [mean],
            yerr=[[half], [half]],
            fmt="D",
            c="k",
            capsize=5,
            zorder=4,
            label=f"verification mean, 95 % CI (n={n})",
        )
    ax.set_xlabel(f"{parameter} ({unit.lstrip('_').replace('_', '/')})")
    ax.set_ylabel("angle of repose (°)")
    ax.set_title("Seek: every pile, the surrogate, the verification")
    ax.legend(fontsize=7)
    return save(fig, path)
