"""Everything in report.json, computed from validated trials (EVALUATION.md §7).

Unit of analysis: the failure condition. Trials are first summed into cells (condition, task, planner):
trials and successes per regime and scope. A rate over a set of cells is pooled (successes / trials);
its interval resamples the conditions (a cluster bootstrap), so pairs of one condition move together.
When every condition has the same number of pairs this pooled rate equals the mean of the per-condition
rates (reported beside it as `condition_mean`).

Every bootstrap draws from its own generator, seeded with (--seed, CRC32 of what it estimates), so any
number is reproducible on its own and independent of which other numbers were computed.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from . import DEFT_VARIANTS, FAILURE_TYPES, HEADLINE, PLANNERS, REGIME_SECONDS, REGIMES, SCOPES, TASKS, __version__
from .loader import Trials, describe_inputs
from .pairs import pairwise
from .paper import PAPER_ID_SHARE, PAPER_OVERALL_DIFF, PAPER_PER_CONDITION_UNCONSTRAINED, ROWS, Row
from .stats import (
    DEFAULT_BOOTSTRAP,
    benjamini_hochberg,
    bootstrap_paired_binary,
    chi2_independence,
    cluster_bootstrap,
    mann_whitney_binary,
    mann_whitney_u,
)

REFERENCES = ("baseline", "classical_service", "straight_line")  # planners every other planner is compared against
K_BINS = (("1", (1,)), ("2", (2,)), ("3", (3,)), (">=4", (4, 5, 6, 7)))  # for the Mann–Whitney tests


@dataclass(frozen=True)
class Settings:
    n_boot: int = DEFAULT_BOOTSTRAP
    seed: int = 0
    level: float = 0.95
    min_group: int = 3  # conditions per group below which a Mann–Whitney test is skipped
    fdr: float = 0.05


class Cells:
    """Trials summed per (condition, task, planner), with the condition's fields copied onto each cell."""

    def __init__(self, t: Trials):
        key = np.stack([t.condition, t.task.astype(np.int64), t.planner.astype(np.int64)], axis=1)
        uniq, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
        inv = inv.ravel()
        self.condition = uniq[:, 0]
        self.task = uniq[:, 1].astype(np.int8)
        self.planner = uniq[:, 2].astype(np.int8)
        self.failure_type = t.failure_type[first]
        self.k_failed = t.k_failed[first]
        self.locked = t.locked[first]
        self.ood = t.ood[first]
        m = uniq.shape[0]
        in_scope = {"all": np.ones(len(t), dtype=bool),
                    "certified": (t.task == TASKS.index("unconstrained")) | (t.certified == 1)}
        self.n = {sc: np.bincount(inv, weights=in_scope[sc], minlength=m) for sc in SCOPES}
        succ = {"fixed": t.success_fixed, "scaled": t.success_scaled}
        self.s = {(rg, sc): np.bincount(inv, weights=succ[rg] & in_scope[sc], minlength=m)
                  for rg in REGIMES for sc in SCOPES}

    def per_condition(self, planner: str, mask: np.ndarray, regime: str, scope: str):
        """(conditions, successes, trials) of `planner` over the cells in `mask`, summed per condition."""
        sel = mask & (self.planner == PLANNERS.index(planner)) & (self.n[scope] > 0)
        conds, inv = np.unique(self.condition[sel], return_inverse=True)
        s = np.bincount(inv, weights=self.s[(regime, scope)][sel], minlength=conds.size)
        n = np.bincount(inv, weights=self.n[scope][sel], minlength=conds.size)
        return conds, s, n


def _rng(settings: Settings, *key) -> np.random.Generator:
    return np.random.default_rng([settings.seed, zlib.crc32("/".join(map(str, key)).encode())])


def estimate_block(cells: Cells, mask: np.ndarray, planners, settings: Settings, key: str, *, diffs: bool = True):
    """Rates of every planner × regime × scope over the cells in `mask`, and the differences of every
    planner against each reference planner (paired by condition), from one bootstrap draw of the
    conditions in `mask` (the conditions where any planner has a trial there).

    Returns (measured[regime][scope][planner], differences[regime][scope]["a-b"]); absent entries where a
    planner has no trial.
    """
    union = np.unique(cells.condition[mask & (cells.n["all"] > 0)])
    measured = {rg: {sc: {} for sc in SCOPES} for rg in REGIMES}
    differences = {rg: {sc: {} for sc in SCOPES} for rg in REGIMES}
    if union.size == 0:
        return measured, differences
    s_cols, n_cols, labels = [], [], []
    aligned = {}
    for rg in REGIMES:
        for sc in SCOPES:
            for p in planners:
                conds, s, n = cells.per_condition(p, mask, rg, sc)
                if conds.size == 0:
                    continue
                pos = np.searchsorted(union, conds)
                sf, nf = np.zeros(union.size), np.zeros(union.size)
                sf[pos], nf[pos] = s, n
                aligned[(rg, sc, p)] = (sf, nf)
                s_cols.append(sf)
                n_cols.append(nf)
                labels.append(("rate", rg, sc, p))
    pairs = []
    if diffs:
        for rg in REGIMES:
            for sc in SCOPES:
                for ref in REFERENCES:
                    if (rg, sc, ref) not in aligned:
                        continue
                    for p in planners:
                        if p == ref or (rg, sc, p) not in aligned:
                            continue
                        (sa, na), (sb, nb) = aligned[(rg, sc, p)], aligned[(rg, sc, ref)]
                        both = (na > 0) & (nb > 0)
                        if not np.any(both):
                            continue
                        j = len(s_cols)
                        s_cols += [sa * both, sb * both]
                        n_cols += [na * both, nb * both]
                        labels += [("pair", rg, sc, p), ("pair", rg, sc, ref)]
                        pairs.append((j, j + 1, rg, sc, f"{p}-{ref}", p, ref))
    rates, dd = cluster_bootstrap(np.stack(s_cols, axis=1), np.stack(n_cols, axis=1),
                                  rng=_rng(settings, "block", key), n_boot=settings.n_boot, level=settings.level,
                                  diff_pairs=[(a, b) for a, b, *_ in pairs])
    for j, lab in enumerate(labels):
        if lab[0] != "rate" or rates[j] is None:
            continue
        _, rg, sc, p = lab
        out = rates[j].as_dict()
        sf, nf = aligned[(rg, sc, p)]
        out["condition_mean"] = float(np.mean(sf[nf > 0] / nf[nf > 0]))
        measured[rg][sc][p] = out
    for (_, _, rg, sc, name, p, ref), d in zip(pairs, dd, strict=True):
        if d is not None:
            out = d.as_dict()
            out.update({"a": p, "b": ref})
            differences[rg][sc][name] = out
    return measured, differences


# --- groups -------------------------------------------------------------------------------------------

def factor_levels(cells: Cells, factor: str, *, for_tests: bool = False):
    """[(level name, cell mask)] for a grouping factor."""
    if factor == "ood":
        return [("ID", ~cells.ood), ("OOD", cells.ood)]
    if factor == "failure_type":
        return [(name, cells.failure_type == i) for i, name in enumerate(FAILURE_TYPES)]
    if factor == "k_failed":
        if for_tests:
            return [(name, np.isin(cells.k_failed, ks)) for name, ks in K_BINS]
        return [(str(k), cells.k_failed == k) for k in range(1, 8)]
    if factor == "task":
        return [(name, cells.task == i) for i, name in enumerate(TASKS)]
    raise ValueError(f"unknown factor {factor!r}")


FACTORS = ("ood", "failure_type", "k_failed", "task")


def group_rates(cells, planners, settings):
    """{regime: {scope: {planner: {factor: {level: rate interval}}}}} (plots and the groups table)."""
    out = {rg: {sc: {p: {f: {} for f in FACTORS} for p in planners} for sc in SCOPES} for rg in REGIMES}
    for f in FACTORS:
        for name, mask in factor_levels(cells, f):
            measured, _ = estimate_block(cells, mask, planners, settings, f"group:{f}={name}", diffs=False)
            for rg in REGIMES:
                for sc in SCOPES:
                    for p, iv in measured[rg][sc].items():
                        out[rg][sc][p][f][name] = iv
    return out


def mann_whitney_tests(cells, planners, settings):
    """Mann–Whitney U between levels of each factor over per-condition rates; BH across all tests run."""
    tests = []
    for p in planners:
        for rg in REGIMES:
            for sc in SCOPES:
                for f in FACTORS:
                    levels = factor_levels(cells, f, for_tests=True)
                    rates = {}
                    for name, mask in levels:
                        _, s, n = cells.per_condition(p, mask, rg, sc)
                        rates[name] = s / n
                    names = [name for name, _ in levels]
                    for i in range(len(names)):
                        for j in range(i + 1, len(names)):
                            a, b = names[i], names[j]
                            ra, rb = rates[a], rates[b]
                            entry = {"planner": p, "regime": rg, "scope": sc, "factor": f, "group_a": a,
                                     "group_b": b, "n_a": int(ra.size), "n_b": int(rb.size)}
                            if ra.size < settings.min_group or rb.size < settings.min_group:
                                entry["skipped"] = f"fewer than {settings.min_group} conditions in a group"
                            else:
                                r = mann_whitney_u(ra, rb)
                                entry.update({"mean_a": float(ra.mean()), "mean_b": float(rb.mean()),
                                              "median_a": float(np.median(ra)), "median_b": float(np.median(rb)),
                                              "u": r.u, "effect": r.effect, "p": r.p_value, "method": r.method})
                            tests.append(entry)
    run = [e for e in tests if "p" in e]
    q = benjamini_hochberg([e["p"] for e in run])
    for e, qi in zip(run, q, strict=True):
        e["q"] = float(qi)
        e["significant"] = bool(qi < settings.fdr)
    return {
        "family": "all Mann–Whitney tests below (every planner, regime, scope and factor), BH-adjusted together",
        "fdr": settings.fdr,
        "n_tests": len(run),
        "n_skipped": len(tests) - len(run),
        "n_significant": int(sum(e["significant"] for e in run)),
        "tests": tests,
    }


# --- per-condition comparison (the paper's "significant in 95.24 % of conditions") -------------------

def per_condition_comparison(t: Trials, a: str, b: str, settings: Settings):
    """Per condition: Mann–Whitney U on the pair outcomes of A vs B (same pairs), BH across conditions, and
    a bootstrap interval (over pairs, paired) of the difference in success rate; summarized."""
    out = {}
    pa, pb = PLANNERS.index(a), PLANNERS.index(b)
    base = int(t.pair.max()) + 1
    for rg in REGIMES:
        succ = t.success_fixed if rg == "fixed" else t.success_scaled
        out[rg] = {}
        for task_name in ("unconstrained", "constrained", "both"):
            for sc in SCOPES:
                m = np.ones(len(t), dtype=bool) if task_name == "both" else t.task == TASKS.index(task_name)
                if sc == "certified":
                    m &= (t.task == TASKS.index("unconstrained")) | (t.certified == 1)
                ia = np.flatnonzero(m & (t.planner == pa))
                ib = np.flatnonzero(m & (t.planner == pb))
                ka = t.condition[ia] * base + t.pair[ia]
                kb = t.condition[ib] * base + t.pair[ib]
                common, xa, xb = np.intersect1d(ka, kb, return_indices=True)
                entry = {"a": a, "b": b, "n_conditions": 0}
                out[rg][f"{task_name}/{sc}"] = entry
                if not common.size:
                    continue
                _, inv = np.unique(common // base, return_inverse=True)
                oa, ob = succ[ia[xa]].astype(np.int64), succ[ib[xb]].astype(np.int64)
                n = np.bincount(inv)
                k_a, k_b = np.bincount(inv, weights=oa), np.bincount(inv, weights=ob)
                minus = np.bincount(inv, weights=(oa - ob) == -1).astype(np.int64)
                plus = np.bincount(inv, weights=(oa - ob) == 1).astype(np.int64)
                _, p = mann_whitney_binary(k_a, n, k_b, n)
                q = benjamini_hochberg(p)
                diffs, los, his = bootstrap_paired_binary(
                    minus, n - minus - plus, plus, rng=_rng(settings, "per-condition", a, b, rg, task_name, sc),
                    n_boot=min(settings.n_boot, 1000), level=settings.level)
                sig = q < settings.fdr
                entry.update({
                    "n_conditions": int(n.size),
                    "pairs_per_condition_median": float(np.median(n)),
                    "share_significant_a_better": float(np.mean(sig & (diffs > 0))),
                    "share_significant_b_better": float(np.mean(sig & (diffs < 0))),
                    "share_ci_excludes_zero_a_better": float(np.mean(los > 0)),
                    "median_diff": float(np.median(diffs)),
                    "median_ci_low": float(np.median(los)),
                    "median_ci_high": float(np.median(his)),
                })
    return out


# --- χ² ------------------------------------------------------------------------------------------------

def chi2_tests(t: Trials, planners, settings):
    out = []
    for rg in REGIMES:
        succ = t.success_fixed if rg == "fixed" else t.success_scaled
        for sc in SCOPES:
            for task_name in ("both", "unconstrained", "constrained"):
                m = np.ones(len(t), dtype=bool) if task_name == "both" else t.task == TASKS.index(task_name)
                if sc == "certified":
                    m &= (t.task == TASKS.index("unconstrained")) | (t.certified == 1)
                sets = [("all planners", list(planners))]
                if "deft" in planners and "baseline" in planners:
                    sets.append(("deft vs baseline", ["deft", "baseline"]))
                for label, ps in sets:
                    table = []
                    for p in ps:
                        sel = m & (t.planner == PLANNERS.index(p))
                        k = int(np.sum(succ[sel]))
                        table.append([k, int(sel.sum()) - k])
                    entry = {"regime": rg, "scope": sc, "task": task_name, "planners": ps, "label": label,
                             "table": table}
                    try:
                        r = chi2_independence(table)
                        entry.update({"statistic": r.statistic, "dof": r.dof, "p": r.p_value})
                    except ValueError as e:
                        entry["skipped"] = str(e)
                    out.append(entry)
    return out


# --- planning time -------------------------------------------------------------------------------------

def planning_times(t: Trials, planners):
    out = {}
    for p in planners:
        out[p] = {}
        for task_name in ("both",) + TASKS:
            m = t.planner == PLANNERS.index(p)
            if task_name != "both":
                m &= t.task == TASKS.index(task_name)
            v = t.planning_time_s[m]
            if v.size:
                out[p][task_name] = {"n": int(v.size), "median_s": float(np.median(v)),
                                     "p95_s": float(np.percentile(v, 95)), "mean_s": float(v.mean()),
                                     "max_s": float(v.max())}
    return out


# --- the table and its sentences -----------------------------------------------------------------------

def _pct(x):
    return None if x is None else 100.0 * x


def _rel(iv: dict, paper: float) -> str:
    lo, hi = 100 * iv["ci_low"], 100 * iv["ci_high"]
    if lo > paper:
        return "above"
    if hi < paper:
        return "below"
    return "consistent"


def _fmt_iv(iv: dict) -> str:
    return f"{100 * iv['rate']:.1f} % [{100 * iv['ci_low']:.1f}, {100 * iv['ci_high']:.1f}]"


def _fmt_diff(d: dict) -> str:
    return f"{100 * d['diff']:+.1f} pp [{100 * d['ci_low']:+.1f}, {100 * d['ci_high']:+.1f}]"


def row_sentence(row: Row, entry: dict, scope: str, mwu: dict | None) -> str:
    """One sentence (or two) saying where measured DEFT beats the paper on this row and where not."""
    meas = entry["measured"]
    deft = {rg: meas[rg][scope].get("deft") for rg in REGIMES}
    if deft["fixed"] is None:
        return (f"{row.label}: DEFT was not measured on this row, so nothing can be said against the paper's "
                f"{row.paper_deft} %.")
    words = {"above": "beats", "below": "falls short of", "consistent": "is consistent with"}
    rel = {rg: _rel(deft[rg], row.paper_deft) if deft[rg] else None for rg in REGIMES}
    at = {rg: f"at {REGIME_SECONDS[rg]:g} s ({_fmt_iv(deft[rg])})" if deft[rg] else "" for rg in REGIMES}
    if rel["scaled"] is None or rel["scaled"] == rel["fixed"]:
        s = f"{row.label.capitalize()}: DEFT {words[rel['fixed']]} the paper's {row.paper_deft} % {at['fixed']}"
        s += f" and {at['scaled']}." if rel["scaled"] else "."
    else:
        s = (f"{row.label.capitalize()}: DEFT {words[rel['fixed']]} the paper's {row.paper_deft} % {at['fixed']} "
             f"but {words[rel['scaled']]} it {at['scaled']}.")
    base = meas["fixed"][scope].get("baseline")
    gap = entry["diffs"]["fixed"][scope].get("deft-baseline")
    if base is not None and row.paper_baseline is not None:
        rel = _rel(base, row.paper_baseline)
        bw = {"above": "stronger than", "below": "weaker than", "consistent": "as strong as"}[rel]
        s += f" Our baseline is {bw} the paper's ({_fmt_iv(base)} vs {row.paper_baseline} %)"
        if gap is not None:
            s += (f", so DEFT − baseline is {_fmt_diff(gap)} at 5 s against the paper's "
                  f"{row.paper_gap:+.1f} pp")
            if gap["ci_high"] * 100 < row.paper_gap:
                s += " — a smaller margin than the paper's"
            elif gap["ci_low"] * 100 > row.paper_gap:
                s += " — a larger margin than the paper's"
        s += "."
    elif gap is not None:
        s += f" DEFT − baseline (the paper gives none here) is {_fmt_diff(gap)} at 5 s."
    triv = entry["diffs"]["fixed"][scope].get("deft-straight_line")
    if triv is not None:
        if triv["ci_low"] > 0:
            verdict = "beats"
        elif triv["ci_high"] < 0:
            verdict = "loses to"
        else:
            verdict = "is not distinguishable from"
        s += f" Against the trivial straight line DEFT {verdict} it ({_fmt_diff(triv)} at 5 s)."
    if mwu is not None and row.key == "out_of_domain":
        s += (f" ID − OOD gap of the per-condition means {100 * (mwu['mean_a'] - mwu['mean_b']):+.1f} pp at 5 s "
              f"(Mann–Whitney p = {mwu['p']:.3g}, BH q = {mwu['q']:.3g}); the paper reports near-parity "
              f"({78.33 - 73.61:+.2f} pp).")
    if row.key == "constrained" and scope == "certified":
        s += (" (The paper's constrained pairs were not certified feasible: its numbers compare with the all-pairs "
              "table.)")
    return s


def build_table(cells: Cells, planners, settings, mwu_tests):
    table = []
    for row in ROWS:
        measured, differences = estimate_block(cells, row.predicate(cells), planners, settings, f"row:{row.key}")
        entry = {"key": row.key, "hypothesis": row.hypothesis, "label": row.label, "definition": row.definition,
                 "paper": {"baseline": row.paper_baseline, "deft": row.paper_deft},
                 "measured": measured, "diffs": differences}
        mwu = {sc: None for sc in SCOPES}
        if row.key == "out_of_domain":
            for e in mwu_tests["tests"]:
                if (e["planner"], e["regime"], e["factor"]) == ("deft", "fixed", "ood") and "q" in e:
                    mwu[e["scope"]] = e
        entry["verdict"] = {sc: row_sentence(row, entry, sc, mwu[sc]) for sc in SCOPES}
        table.append(entry)
    return table


def headline(table) -> dict | None:
    """Per row of the table: `deft_service` and `classical_service` (rates) and their difference, paired by
    condition (the table's bootstrap); None when either planner is missing."""
    a, b = HEADLINE
    if not any(r["measured"]["fixed"]["all"].get(a) and r["measured"]["fixed"]["all"].get(b) for r in table):
        return None
    rows = []
    for r in table:
        rows.append({"key": r["key"], "label": r["label"],
                     "rates": {rg: {sc: {p: r["measured"][rg][sc].get(p) for p in HEADLINE} for sc in SCOPES}
                               for rg in REGIMES},
                     "diff": {rg: {sc: r["diffs"][rg][sc].get(f"{a}-{b}") for sc in SCOPES} for rg in REGIMES}})
    return {"a": a, "b": b, "rows": rows}


# --- counts --------------------------------------------------------------------------------------------

def counts(t: Trials):
    conds, first = np.unique(t.condition, return_index=True)
    n_pairs = np.unique(np.stack([t.condition, t.pair], axis=1), axis=0).shape[0]
    constrained = t.task == TASKS.index("constrained")
    # constrained problems (condition, pair), counted once, not once per planner
    cp = np.unique(np.stack([t.condition[constrained], t.pair[constrained], t.certified[constrained]], axis=1), axis=0)
    infeasible = [m["meta"].get("infeasible_constrained_conditions") for m in t.metas]
    return {
        "trials": len(t),
        "conditions": int(conds.size),
        "pairs": int(n_pairs),
        "planners": {p: int(np.sum(t.planner == i)) for i, p in enumerate(PLANNERS) if np.any(t.planner == i)},
        "tasks_pairs": {name: int(np.unique(np.stack([t.condition[t.task == i], t.pair[t.task == i]], 1),
                                            axis=0).shape[0])
                        for i, name in enumerate(TASKS)},
        "failure_type_conditions": {name: int(np.sum(t.failure_type[first] == i))
                                    for i, name in enumerate(FAILURE_TYPES)},
        "k_failed_conditions": {str(k): int(np.sum(t.k_failed[first] == k)) for k in range(1, 8)},
        "locked_conditions": int(np.sum(t.locked[first] > 0)),
        "ood_conditions": int(np.sum(t.ood[first])),
        "id_conditions": int(np.sum(~t.ood[first])),
        "id_share_paper_percent": PAPER_ID_SHARE,
        "constrained_pairs": int(cp.shape[0]),
        "certified_pairs": int(np.sum(cp[:, 2] == 1)) if cp.size else 0,
        "infeasible_constrained_conditions": (sum(v for v in infeasible if isinstance(v, int))
                                              if any(isinstance(v, int) for v in infeasible) else None),
    }


def failed_check_counts(t: Trials, planners):
    out = {}
    for p in planners:
        out[p] = {}
        for rg in REGIMES:
            c = t.failed_checks.get((p, rg))
            out[p][rg] = dict(c.most_common()) if c else {}
    return out


def analyse(t: Trials, settings: Settings = Settings()) -> dict:
    planners = t.planners_present()
    cells = Cells(t)
    mwu = mann_whitney_tests(cells, planners, settings)
    table = build_table(cells, planners, settings, mwu)
    row_all = next(r for r in table if r["key"] == "all")
    overall, differences = row_all["measured"], row_all["diffs"]
    per_cond = {}
    if "deft" in planners and "baseline" in planners:
        per_cond = per_condition_comparison(t, "deft", "baseline", settings)
    return {
        "schema": "deft-report/1",
        "generated_by": f"deft_report {__version__}",
        "settings": {"bootstrap": settings.n_boot, "seed": settings.seed, "level": settings.level,
                     "min_group": settings.min_group, "fdr": settings.fdr},
        "inputs": describe_inputs(t),
        "warnings": list(t.warnings),
        "planners": planners,
        "deft_variants_present": [p for p in planners if p in DEFT_VARIANTS],
        "counts": counts(t),
        "definitions": {
            "estimator": "pooled success rate (successes / trials) over the trials in a row or group; 95 % "
                         "percentile bootstrap over failure conditions (clusters); differences A − B paired by "
                         "condition (conditions where both planners have trials, resampled jointly)",
            "regimes": {"fixed": "success_fixed (max_duration 5.0 s)",
                        "scaled": "success_scaled (max_duration 10.0 s)"},
            "scopes": {"all": "every trial",
                       "certified": "drops constrained pairs with certified = false; unconstrained pairs kept"},
            "rows": {r.key: r.definition for r in ROWS},
            "k_bins_for_tests": [name for name, _ in K_BINS],
            "per_condition": "per condition, Mann–Whitney U (asymptotic, ties corrected) on the pair outcomes "
                             "of DEFT vs baseline on the same pairs, BH across conditions; bootstrap interval "
                             "of the paired difference over pairs (≤ 1000 replicates)",
            "chi2": "Pearson χ² (no continuity correction) on planner × {success, failure} trial counts; trials "
                    "are treated as independent, which overstates significance when pairs of a condition "
                    "correlate — the bootstrap intervals are the primary inference",
        },
        "paper": {"overall_diff_pp": PAPER_OVERALL_DIFF,
                  "per_condition_unconstrained": PAPER_PER_CONDITION_UNCONSTRAINED},
        "headline": headline(table),
        "pairwise": pairwise(t),
        "overall": overall,
        "differences": differences,
        "table": table,
        "groups": group_rates(cells, planners, settings),
        "mann_whitney": mwu,
        "per_condition": per_cond,
        "chi2": chi2_tests(t, planners, settings),
        "planning_time": planning_times(t, planners),
        "failed_checks": failed_check_counts(t, planners),
    }
