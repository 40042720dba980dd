"""PNG plots (matplotlib, Agg backend) from the report dictionary and the trials' planning times."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from . import PLANNERS, REGIME_SECONDS, REGIMES  # noqa: E402
from .loader import Trials  # noqa: E402

COLORS = {"deft": "#1f77b4", "deft_best_of_n": "#17becf", "deft_refine": "#9467bd", "deft_service": "#2ca02c",
          "deft_nocond": "#8c564b",
          "baseline": "#d62728", "straight_line": "#7f7f7f"}


def _errs(ivs):
    r = np.array([iv["rate"] if iv else np.nan for iv in ivs]) * 100
    lo = np.array([iv["ci_low"] if iv else np.nan for iv in ivs]) * 100
    hi = np.array([iv["ci_high"] if iv else np.nan for iv in ivs]) * 100
    return r, np.vstack([r - lo, hi - r])


def _bars(report, factor, levels, labels, title, path: Path, scope="all"):
    planners = report["planners"]
    fig, axes = plt.subplots(1, len(REGIMES), figsize=(5.5 * len(REGIMES), 4), sharey=True)
    width = 0.8 / max(1, len(planners))
    x = np.arange(len(levels))
    for ax, rg in zip(axes, REGIMES, strict=True):
        g = report["groups"][rg][scope]
        for i, p in enumerate(planners):
            ivs = [g[p][factor].get(lv) for lv in levels]
            r, e = _errs(ivs)
            ax.bar(x + (i - (len(planners) - 1) / 2) * width, r, width, yerr=e, capsize=2, label=p,
                   color=COLORS.get(p))
        ax.set_xticks(x, labels)
        ax.set_title(f"max duration {REGIME_SECONDS[rg]:g} s")
        ax.set_ylim(0, 105)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("success rate, % (95 % CI)")
    axes[-1].legend(fontsize=8, loc="lower right")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def success_vs_k(report, path: Path, scope="all"):
    fig, axes = plt.subplots(1, len(REGIMES), figsize=(5.5 * len(REGIMES), 4), sharey=True)
    ks = [str(k) for k in range(1, 8)]
    for ax, rg in zip(axes, REGIMES, strict=True):
        g = report["groups"][rg][scope]
        for i, p in enumerate(report["planners"]):
            ivs = [g[p]["k_failed"].get(k) for k in ks]
            r, e = _errs(ivs)
            xs = np.arange(1, 8) + (i - (len(report["planners"]) - 1) / 2) * 0.06
            ok = ~np.isnan(r)
            ax.errorbar(xs[ok], r[ok], yerr=e[:, ok], marker="o", ms=4, capsize=2, label=p, color=COLORS.get(p))
        ax.set_xlabel("number of failed joints k")
        ax.set_xticks(range(1, 8))
        ax.set_title(f"max duration {REGIME_SECONDS[rg]:g} s")
        ax.set_ylim(0, 105)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("success rate, % (95 % CI)")
    axes[-1].legend(fontsize=8, loc="lower left")
    fig.suptitle("Success vs number of failed joints (all pairs)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def planning_time(t: Trials, report, path: Path):
    fig, ax = plt.subplots(figsize=(7, 4))
    positive = t.planning_time_s[t.planning_time_s > 0]
    floor = float(positive.min()) if positive.size else 1e-6
    for p in report["planners"]:
        v = np.sort(np.maximum(t.planning_time_s[t.planner == PLANNERS.index(p)], floor))
        if not v.size:
            continue
        ax.step(v, np.arange(1, v.size + 1) / v.size, where="post", label=p, color=COLORS.get(p))
        ax.plot([np.median(v)], [0.5], "o", color=COLORS.get(p), ms=4)
        ax.plot([np.percentile(v, 95)], [0.95], "s", color=COLORS.get(p), ms=4)
    ax.set_xscale("log")
    ax.set_xlabel("planning time per pair, s (log)")
    ax.set_ylabel("fraction of trials")
    ax.set_title("Planning time (ECDF; ● median, ■ p95)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def make_plots(t: Trials, report: dict, out: Path) -> dict[str, str]:
    """Writes the PNGs into `out`; returns {title: file name}."""
    files = {
        "Success vs number of failed joints": "success_vs_k.png",
        "Success by failure type": "success_by_failure_type.png",
        "In domain vs out of domain": "success_id_ood.png",
        "Planning time": "planning_time.png",
    }
    success_vs_k(report, out / files["Success vs number of failed joints"])
    _bars(report, "failure_type", ["angle", "velocity", "both"], ["angle", "velocity", "both"],
          "Success by failure type (all pairs)", out / files["Success by failure type"])
    _bars(report, "ood", ["ID", "OOD"], ["in domain", "out of domain"], "In domain vs out of domain (all pairs)",
          out / files["In domain vs out of domain"])
    planning_time(t, report, out / files["Planning time"])
    return files
