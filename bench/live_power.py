"""Tabulate bench/live_power.sh: per live repeat, what diagnose named (and its Holm p), what extend fitted
(the slope's 90 % interval against the truth, RMSE over its noise floor, piles), and per world the rates
the issue's done-when asks for, with binomial SEs.

usage: python bench/live_power.py WORKDIR [WORKDIR ...] [--out bench/live_power.md]
"""

from __future__ import annotations

import argparse
import json
import math
import re
from pathlib import Path

KEY = "sintering.slope_per_C"


def one(d: Path) -> dict | None:
    """One repeat's row, or None when it has not finished (no steps.txt total line)."""
    steps = (d / "steps.txt").read_text() if (d / "steps.txt").is_file() else ""
    m = re.search(r"slope (\S+) world (\S+) seed (\S+) total (\d+) s", steps)
    if not m:
        return None
    slope = float(m.group(1))
    rc = dict(re.findall(r"(\w+) rc (\d+)", steps))
    wall = sum(int(t) for t in re.findall(r" total (\d+) s", steps))  # every invocation's steps
    row = {"world": m.group(2), "seed": int(m.group(3)), "wall_s": wall, "slope": slope,
           "rc": ",".join(f"{k} {v}" for k, v in rc.items() if v != "0") or "all 0"}  # fmt: skip
    res = d / "model" / "results"
    cal = _json(res / "calibrate-measurements" / "m" / "fit.json")
    dia = _json(res / "diagnose" / "m" / "diagnosis.json")
    drop = _json(d / "model_drop" / "results" / "diagnose" / "m" / "diagnosis.json")
    if drop and drop["effects"]:
        top = drop["effects"][0]
        row.update(drop_top=top["name"], drop_p=top.get("p_holm"), drop_first=_first(top),
                   n_dropped=dia["n_rows"] - drop["n_rows"] if dia else None)  # fmt: skip
    row["cal_piles"] = cal.get("n_new_runs") if cal else None
    # the same photos with the photo's traditional angle as a second observable (model_t, m_t.csv)
    tres = d / "model_t" / "results"
    tcal = _json(tres / "calibrate-measurements" / "m_t" / "fit.json")
    tdia = _json(tres / "diagnose" / "m_t" / "diagnosis.json")
    if tcal:
        row["t_cal"] = "converged" if tcal["converged"] else "not written: " + "; ".join(tcal["reasons"])[:27]
    if tdia:
        top = tdia["effects"][0] if tdia["effects"] else {}
        row.update(t_top=top.get("name"), t_p=top.get("p_holm"), t_first=_first(top),
                   t_fit_p=tdia["base"]["gof"]["p_value"], t_sint_p=_sintering_p(tdia))  # fmt: skip
    if dia:
        top = dia["effects"][0] if dia["effects"] else {}
        row.update(
            top=top.get("name"), p_holm=top.get("p_holm"),
            first=_first(top),
            fit_p=dia["base"]["gof"]["p_value"], diag_piles=dia.get("n_new_runs"), sint_p=_sintering_p(dia),
        )  # fmt: skip
    row.update(_extend(_json(d / "model" / "extended-sintering" / "extend.json"), slope, ""))
    row.update(_extend(_json(d / "model_t" / "extended-sintering" / "extend.json"), slope, "t_"))
    return row


def _extend(ext, slope: float, pre: str) -> dict:
    """extend's slope (90 % interval against the truth), RMSE over the noise floor, piles; keys pre-fixed."""
    if not ext:
        return {}
    f = ext["fit"][KEY]
    lo, hi = f["interval"]
    out = dict(
        est=f["value"], lo=lo, hi=hi, covers=bool(lo <= slope <= hi),
        width=hi / lo if lo > 0 else math.inf, ratio=ext["rmse_after"] / ext["noise_floor"],
        ext_piles=ext["n_new_runs"], converged=ext["converged"],
        loo=(ext["loo_rmse_before"], ext["loo_rmse_after"]),
        ratio_by={ob: v["rmse"] / (v["target_rmse"] / 1.5) for ob, v in ext.get("summary_after", {}).items()},
        loo_by={ob: (b, ext["loo_rmse_after_by_observable"][ob])
                for ob, b in ext.get("loo_rmse_before_by_observable", {}).items()},
    )  # fmt: skip
    return {pre + k: v for k, v in out.items()}


def _sintering_p(dia: dict) -> float | None:
    """sintering's Holm p in a diagnosis, first or not."""
    return next((e.get("p_holm") for e in dia["effects"] if e["name"] == "sintering"), None)


def _first(top: dict) -> bool:
    return bool(top.get("name") == "sintering" and top.get("significant") and top["p_holm"] < 0.01)


def _json(p: Path):
    return json.loads(p.read_text()) if p.is_file() else None


def _rate(rows, key) -> str:
    v = [bool(r[key]) for r in rows if key in r]
    if not v:
        return "-"
    p, n = sum(v) / len(v), len(v)
    return f"{sum(v)}/{n} = {p:.2f} ± {math.sqrt(max(p * (1 - p), 1 / n) / n):.2f}"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("work", nargs="+")
    ap.add_argument("--out", default=str(Path(__file__).with_name("live_power.md")))
    ap.add_argument("--plot", help="also draw the p values and the slope intervals into this PNG")
    a = ap.parse_args()
    dirs = [d for w in a.work for d in sorted(Path(w).iterdir()) if d.is_dir()]
    rows = [r for d in dirs if (r := one(d))]
    f = lambda v, s="{:.3g}": "-" if v is None else s.format(v)  # noqa: E731
    out = [
        "| world | slope /degC | seed | calibrate piles | diagnose: first (Holm p) | base fit p | "
        "diagnose piles | doubtful photos dropped: first (Holm p), rows out | "
        "+ traditional angle: first (Holm p) | its base fit p | its calibrate | "
        "extend slope (90 % interval) | covers | hi/lo | RMSE / floor | extend piles | LOO before → after | "
        "wall s | exit codes |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        loo = r.get("loo")
        out.append(
            f"| {r['world']} | {r['slope']:g} | {r['seed']} | {f(r.get('cal_piles'), '{}')} | "
            f"{r.get('top', '-')} "
            f"({f(r.get('p_holm'), '{:.2g}')}) | {f(r.get('fit_p'), '{:.2g}')} | "
            f"{f(r.get('diag_piles'), '{}')} | {r.get('drop_top', '-')} ({f(r.get('drop_p'), '{:.2g}')}), "
            f"{f(r.get('n_dropped'), '{}')} | "
            f"{r.get('t_top', '-')} ({f(r.get('t_p'), '{:.2g}')}) | {f(r.get('t_fit_p'), '{:.2g}')} | "
            f"{r.get('t_cal', '-')} | "
            f"{f(r.get('est'), '{:.3f}')} ({f(r.get('lo'), '{:.3f}')}–{f(r.get('hi'), '{:.3f}')}) | "
            f"{r.get('covers', '-')} | {f(r.get('width'), '{:.1f}')} | {f(r.get('ratio'), '{:.2f}')} | "
            f"{f(r.get('ext_piles'), '{}')} | {'-' if not loo else f'{loo[0]:.2f} → {loo[1]:.2f}'} | "
            f"{r['wall_s']} | {r['rc']} |"
        )
    out += ["", "With the traditional angle, extend --add sintering (model_t):", "",
            "| world | slope /degC | seed | slope (90 % interval) | covers | hi/lo | RMSE / floor: angle | "
            "traditional angle | new piles | LOO traditional angle before → after |",
            "|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        if "t_est" in r:
            trad = r["t_ratio_by"].get("angle_traditional_deg")
            out.append(
                f"| {r['world']} | {r['slope']:g} | {r['seed']} | "
                f"{r['t_est']:.3f} ({r['t_lo']:.3f}–{r['t_hi']:.3f}) | "
                f"{r['t_covers']} | {r['t_width']:.1f} | {r['t_ratio']:.2f} | {f(trad, '{:.2f}')} | "
                f"{r['t_ext_piles']} | {_loo(r, 'angle_traditional_deg')} |"
            )
    out += ["", "| world | slope /degC | repeats | sintering first at Holm p < 0.01 (slope 0: a size) | "
            "the same, doubtful photos dropped | the same, + the traditional angle | "
            "extend covers | hi/lo <= 3 | RMSE <= 1.15 x floor | extend piles <= 100 | "
            "+ traditional angle: extend covers | hi/lo <= 3 | RMSE <= 1.15 x floor | piles <= 100 |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for w, sl in sorted({(r["world"], r["slope"]) for r in rows}):
        rs = [r for r in rows if r["world"] == w and r["slope"] == sl]
        for r in rs:
            for pre in ("", "t_"):
                if pre + "width" in r:
                    r[pre + "narrow"] = r[pre + "width"] <= 3
                    r[pre + "near_floor"] = r[pre + "ratio"] <= 1.15
                    if pre == "t_":  # both observables of the photo within 1.15 x their floor
                        r["t_near_floor"] = max(r["t_ratio_by"].values(), default=r["t_ratio"]) <= 1.15
                    r[pre + "cheap"] = r[pre + "ext_piles"] <= 100
        out.append(
            f"| {w} | {sl:g} | {len(rs)} | {_rate(rs, 'first')} | {_rate(rs, 'drop_first')} | "
            f"{_rate(rs, 't_first')} | "
            f"{_rate(rs, 'covers')} | "
            f"{_rate(rs, 'narrow')} | "
            f"{_rate(rs, 'near_floor')} | {_rate(rs, 'cheap')} | "
            f"{_rate(rs, 't_covers')} | {_rate(rs, 't_narrow')} | {_rate(rs, 't_near_floor')} | "
            f"{_rate(rs, 't_cheap')} |"
        )
    Path(a.out).write_text("\n".join(out) + "\n")
    print("\n".join(out))
    if a.plot:
        _plot(rows, a.plot)


def _loo(r: dict, ob: str) -> str:
    """The traditional-angle extend's leave-one-condition-out RMSE of `ob`, before -> after."""
    loo = r.get("t_loo_by", {}).get(ob)
    return "-" if loo is None else f"{loo[0]:.2f} → {loo[1]:.2f}"


def _plot(rows, png: str) -> None:
    """Left: sintering's Holm p per set, the flank angle alone and with the traditional angle; right:
    extend's slope and its 90 % interval per set against the truth."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.8))
    rs = sorted(rows, key=lambda r: (r["slope"], r["world"], r["seed"]))
    for i, r in enumerate(rs):
        c = "tab:blue" if r["slope"] > 0 else "tab:gray"
        for key, mk in (("sint_p", "o"), ("t_sint_p", "s")):
            if r.get(key) is not None:
                a1.scatter(i, max(r[key], 1e-9), marker=mk, color=c, facecolors="none" if mk == "o" else c)
    a1.axhline(0.01, color="k", lw=0.8, ls="--")
    a1.set_yscale("log")
    a1.set_xticks(range(len(rs)), [f"{r['world'][0]}{r['seed']}" for r in rs], rotation=90, fontsize=7)
    a1.set_ylabel("sintering's Holm p")
    a1.set_title("diagnose: open o flank angle alone, filled s + traditional angle;\nblue slope 0.04, grey 0",
                 fontsize=8)  # fmt: skip
    ext = [r for r in rs if "t_est" in r or "est" in r]
    for i, r in enumerate(ext):
        pre = "t_" if "t_est" in r else ""
        est, lo, hi = r[pre + "est"], r[pre + "lo"], r[pre + "hi"]
        a2.errorbar(i, est, yerr=[[est - lo], [hi - est]], fmt="s" if pre else "o",
                    color="tab:blue" if pre else "tab:orange", capsize=3)  # fmt: skip
    if ext:
        a2.axhline(ext[0]["slope"], color="k", lw=0.8, ls="--")
    a2.set_xticks(range(len(ext)), [f"{r['world'][0]}{r['seed']}" for r in ext], rotation=90, fontsize=7)
    a2.set_ylabel("sintering slope /degC (90 % interval)")
    a2.set_title("extend --add sintering: blue s with the traditional angle,\norange o flank angle alone; "
                 "dashed: the truth", fontsize=8)  # fmt: skip
    fig.tight_layout()
    fig.savefig(png, dpi=110)


if __name__ == "__main__":
    main()
