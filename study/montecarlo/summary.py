"""What a sweep's metrics table says: distributions, the ranking against Table 2, plots, report."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from softsmc import SCHEMES, get_scheme
from study.montecarlo.config import MonteCarloConfig
from study.montecarlo.draws import EXTRA_METRICS, METRICS


def distributions(df: pd.DataFrame, schemes: tuple[str, ...]) -> pd.DataFrame:
    """Per scheme and metric: diverged fraction and quantiles over the non-diverged draws."""
    out = []
    for scheme in schemes:
        sub = df[df["scheme"] == scheme]
        for col, _, unit in METRICS + tuple((c, c, "") for c in EXTRA_METRICS):
            v = sub[col].to_numpy(dtype=float)
            ok = v[np.isfinite(v)]
            q = np.quantile(ok, [0.05, 0.25, 0.5, 0.75, 0.95]) if ok.size else [math.nan] * 5
            out.append({
                "scheme": scheme, "metric": col, "unit": unit, "draws": len(sub),
                "diverged_fraction": float(sub["diverged"].mean()) if len(sub) else math.nan,
                "finite": int(ok.size), "mean": float(ok.mean()) if ok.size else math.nan,
                "p05": q[0], "p25": q[1], "median": q[2], "p75": q[3], "p95": q[4],
            })  # fmt: skip
    return pd.DataFrame(out)


def _paper_ranking() -> list[str]:
    from softsmc.params import data_dir

    t2 = pd.read_csv(data_dir() / "paper" / "table2.csv")
    return [s for s in t2.sort_values("rmse_angle_deg")["scheme"] if s in SCHEMES and SCHEMES[s].paper]


def ranking(df: pd.DataFrame, schemes: tuple[str, ...]) -> dict:
    """Robustness ranking by angle RMSE: medians, per-draw wins, and the paper's order (Table 2).

    Keyed by scheme ids. The paper's order covers the schemes it reports (``SchemeSpec.paper``); whether it
    holds compares our order of those same schemes (an ablation or extension in the sweep takes no part)."""
    wide = df.pivot(index="draw", columns="scheme", values="rmse_q_deg")[list(schemes)]
    # a diverged run ranks last
    filled = wide.fillna(np.inf)
    winners = filled.idxmin(axis=1)
    wins = {s: float((winners == s).mean()) for s in schemes}
    # medians over all draws with diverged runs counted as worst (inf), so that a scheme is
    # not flattered by diverging exactly on the hard draws
    med = {s: float(np.median(filled[s].to_numpy())) for s in schemes}
    ours = sorted(schemes, key=lambda s: med[s])
    paper = [s for s in _paper_ranking() if s in schemes]
    beats = {}
    if "proposed" in schemes:
        for s in schemes:
            if s != "proposed":
                beats[s] = float((filled["proposed"] < filled[s]).mean())
    ours_paper = [s for s in ours if s in paper]
    return {"median_rmse_q_deg": med, "order": ours, "paper_order": paper, "win_fraction": wins,
            "proposed_beats": beats, "holds_order": bool(paper) and ours_paper == paper,
            "proposed_best": bool(ours and ours[0] == "proposed")}  # fmt: skip


def boxplot(df: pd.DataFrame, schemes: tuple[str, ...], path: Path) -> Path:
    """Box plots of each metric per scheme (SchemeSpec colours), saved as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(12, 8), dpi=100)
    labels = [get_scheme(s).label for s in schemes]
    for ax, (col, label, unit) in zip(axes.ravel(), METRICS, strict=True):
        data = []
        for s in schemes:
            v = df.loc[df["scheme"] == s, col].to_numpy(dtype=float)
            data.append(v[np.isfinite(v)])
        nonempty = [d if d.size else np.array([np.nan]) for d in data]
        bp = ax.boxplot(nonempty, patch_artist=True, whis=(5, 95), showfliers=True,
                        flierprops={"markersize": 2, "alpha": 0.4})  # fmt: skip
        ax.set_xticks(range(1, len(labels) + 1), labels, rotation=15)
        for patch, s in zip(bp["boxes"], schemes, strict=True):
            patch.set_facecolor(get_scheme(s).color)
            patch.set_alpha(0.6)
        pos = np.concatenate([d[d > 0] for d in data]) if data else np.array([])
        if pos.size and pos.max() / max(pos.min(), 1e-300) > 100:
            ax.set_yscale("log")
        ax.set_title(f"{label} ({unit})")
        ax.grid(True, alpha=0.3)
    n = df["draw"].nunique()
    fig.suptitle(f"Monte Carlo robustness: {n} draws per scheme (whiskers 5-95 %, diverged runs excluded)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def summary_markdown(df: pd.DataFrame, dist: pd.DataFrame, rank: dict, cfg: MonteCarloConfig, meta: dict) -> str:
    schemes = cfg.schemes
    lab = {s: get_scheme(s).label for s in schemes}
    lines = [
        "# Monte Carlo robustness study",
        "",
        f"{meta['draws']} draws x {len(schemes)} schemes, seed {meta['seed']}, T = {cfg.T} s, dt = {cfg.dt} s "
        f"(output decimated by {cfg.decimation}), scheduler `{meta['scheduler']}`, {meta['workers']} worker(s), "
        f"wall time {meta['wall_s']:.1f} s.",
        "",
        "Each draw randomizes: disturbance amplitude "
        f"{list(cfg.amplitude)} rad/s^2, frequency {list(cfg.frequency)} rad/s, phase, bias {list(cfg.bias)} rad/s^2, "
        f"a step {list(cfg.step)} rad/s^2 with probability {cfg.step_probability}; plant m, L, k_p within "
        f"+-{cfg.mismatch_m:.0%}/{cfg.mismatch_L:.0%}/{cfg.mismatch_kp:.0%} of the controller's nominal model; "
        f"white noise on q with sigma in {list(cfg.noise_sigma)} rad; q(0) in {list(cfg.q0)} rad.",
        "",
        "## Medians (5-95 % range) over non-diverged runs",
        "",
        "| scheme | diverged | RMSE angle (deg) | reaching time (s) | chattering (N m/s) | peak pressure (kPa) |",
        "|---|---|---|---|---|---|",
    ]
    for s in schemes:
        sub = dist[dist["scheme"] == s].set_index("metric")
        cells = []
        for col, _, _ in METRICS:
            r = sub.loc[col]
            cells.append(f"{r['median']:.3g} ({r['p05']:.3g}-{r['p95']:.3g})" if r["finite"] else "n/a")
        div = sub["diverged_fraction"].iloc[0]
        lines.append(f"| {lab[s]} | {div:.1%} | " + " | ".join(cells) + " |")
    reach_nan = df[~df["diverged"]].groupby("scheme")["reaching_time_s"].apply(lambda x: float(x.isna().mean()))
    lines += [
        "",
        "Reaching time is NaN (not counted above) when |s| never stays within the tolerance: "
        + ", ".join(f"{lab[s]} {reach_nan.get(s, math.nan):.0%}" for s in schemes) + " of non-diverged runs.",
        "",
        "## Does the paper's robustness ranking hold?",
        "",
        "Paper (Table 2, angle RMSE, one disturbance): " + " < ".join(lab[s] for s in rank["paper_order"]) + ".",
        "",
        "Monte Carlo (median angle RMSE over all draws, diverged = worst): " + " < ".join(
            f"{lab[s]} ({rank['median_rmse_q_deg'][s]:.3g} deg)" for s in rank["order"]) + ".",
        "",
        "Per-draw lowest RMSE (diverged = worst): " + ", ".join(
            f"{lab[s]} {rank['win_fraction'][s]:.0%}" for s in schemes) + ".",
        "",
    ]
    if rank["proposed_beats"]:
        lines += ["Proposed has a lower RMSE than: " + ", ".join(
            f"{lab[s]} in {v:.0%} of draws" for s, v in rank["proposed_beats"].items()) + ".", ""]
    verdict = ("**Holds**: the median ranking equals the paper's." if rank["holds_order"] else
               "**Does not hold as a full order**: the median ranking differs from the paper's.")
    best = ("The proposed scheme has the lowest median RMSE." if rank["proposed_best"] else
            f"The proposed scheme does not have the lowest median RMSE ({lab[rank['order'][0]]} does).")
    lines += [verdict + " " + best, ""]
    return "\n".join(lines)
