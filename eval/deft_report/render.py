"""report.md from the report dictionary of `analysis.analyse` (nothing is computed here)."""

from __future__ import annotations

from . import REGIME_SECONDS, REGIMES, SCOPES, TASKS

SCOPE_TITLE = {"all": "all pairs", "certified": "certified pairs (uncertified constrained pairs dropped)"}


def pct(x, digits=1) -> str:
    return "—" if x is None else f"{100 * x:.{digits}f} %"


def cell(iv) -> str:
    if iv is None:
        return "no trials"
    return f"{100 * iv['rate']:.1f} % [{100 * iv['ci_low']:.1f}, {100 * iv['ci_high']:.1f}]"


def diff_cell(d) -> str:
    if d is None:
        return "—"
    return f"{100 * d['diff']:+.1f} pp [{100 * d['ci_low']:+.1f}, {100 * d['ci_high']:+.1f}]"


def paper_cell(v) -> str:
    return "—" if v is None else f"{v:g} %"


def _md_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def paper_table(report: dict, scope: str) -> str:
    """The table of EVALUATION.md §7: the paper's Table I beside the measured one, both regimes."""
    header = ["hypothesis", "condition", "paper baseline", "paper DEFT"]
    for rg in REGIMES:
        header += [f"measured baseline {REGIME_SECONDS[rg]:g} s", f"measured DEFT {REGIME_SECONDS[rg]:g} s"]
    rows, last = [], None
    for r in report["table"]:
        hyp = r["hypothesis"] if r["hypothesis"] != last else ""
        last = r["hypothesis"]
        line = [hyp, r["label"], paper_cell(r["paper"]["baseline"]), paper_cell(r["paper"]["deft"])]
        for rg in REGIMES:
            m = r["measured"][rg][scope]
            line += [cell(m.get("baseline")), cell(m.get("deft"))]
        rows.append(line)
    return _md_table(header, rows)


def planners_table(report: dict) -> str:
    header = ["condition", "planner"] + [f"{REGIME_SECONDS[rg]:g} s, {sc}" for sc in SCOPES for rg in REGIMES]
    rows = []
    for r in report["table"]:
        for p in report["planners"]:
            line = [r["label"], p]
            for sc in SCOPES:
                for rg in REGIMES:
                    line.append(cell(r["measured"][rg][sc].get(p)))
            rows.append(line)
    return _md_table(header, rows)


def _per_task(by_task: dict, fmt) -> str:
    return "; ".join(f"{task} {fmt(by_task[task])}" for task in ("both",) + TASKS)


def headline_section(report: dict) -> list[str]:
    """The headline: what the DEFT-first service adds over its strongest classical pipeline."""
    h, pw = report.get("headline"), report.get("pairwise", {})
    if h is None and not any(pw.get(k) for k in ("deft_only_wins", "duration_ratio", "cascade_losses")):
        return []
    out = ["", "## Headline: DEFT in the service vs the classical service", ""]
    if h is not None:
        out += [f"`{h['a']}` − `{h['b']}` per row: pooled success rates and their difference [95 % bootstrap "
                "interval], paired by condition.", ""]
        header = ["condition"]
        for rg in REGIMES:
            s = f"{REGIME_SECONDS[rg]:g} s"
            header += [f"{h['a']} {s}", f"{h['b']} {s}", f"difference {s}", f"difference {s}, certified"]
        rows = []
        for r in h["rows"]:
            line = [r["label"]]
            for rg in REGIMES:
                rates = r["rates"][rg]["all"]
                line += [cell(rates[h["a"]]), cell(rates[h["b"]]), diff_cell(r["diff"][rg]["all"]),
                         diff_cell(r["diff"][rg]["certified"])]
            rows.append(line)
        out += [_md_table(header, rows), ""]
    wins = pw.get("deft_only_wins")
    if wins is not None:
        for rg in REGIMES:
            e = wins[rg]
            out.append(f"- **DEFT-only wins at {REGIME_SECONDS[rg]:g} s** (a DEFT variant valid, no classical planner "
                       f"of {', '.join(wins['classical_planners'])} valid): "
                       + _per_task(e, lambda x: f"{x['deft_only_wins']} of {x['pairs']} pairs")
                       + "; the reverse (only a classical planner valid): "
                       + _per_task(e, lambda x: str(x["classical_only_wins"]))
                       + (f". Pairs: {e['both']['listed']}" if e["both"]["listed"] else "") + ".")
    ratio = pw.get("duration_ratio")
    if ratio is not None:
        def fmt(x):
            if x["median"] is None:
                return "no pair both solve"
            return (f"median {x['median']:.3f} [{x['q25']:.3f}, {x['q75']:.3f}] over {x['pairs_both_solve']} pairs, "
                    f"{100 * x['share_a_shorter']:.0f} % shorter")
        for rg in REGIMES:
            out.append(f"- **Execution duration {ratio['a']} / {ratio['b']} at {REGIME_SECONDS[rg]:g} s** on the pairs "
                       "both solve (quartiles in brackets; < 1: DEFT's is faster to execute): "
                       + _per_task(ratio[rg], fmt) + ".")
    losses = pw.get("cascade_losses")
    if losses is not None:
        for rg in REGIMES:
            e = losses[rg]
            out.append(f"- **Pairs deft_cascade loses at {REGIME_SECONDS[rg]:g} s** (solved by "
                       f"{' or '.join(losses['against'])}, not by the cascade): "
                       + _per_task(e, lambda x: f"{x['lost']} of {x['solved_by_others']}")
                       + (f". Pairs: {e['both']['listed']}" if e["both"]["listed"] else "") + ".")
    return out


def render(report: dict, plots: dict[str, str], views: list[str] | None = None) -> str:
    """report.md; `views`: the lines of the failing trials' views (`views.views_section`)."""
    c = report["counts"]
    out = ["# DEFT evaluation report", ""]
    out.append(f"Generated by {report['generated_by']} from {len(report['inputs'])} results file(s); "
               f"bootstrap {report['settings']['bootstrap']} replicates, seed {report['settings']['seed']}, "
               f"{100 * report['settings']['level']:g} % intervals.")
    out.append("")
    for inp in report["inputs"]:
        meta = inp.get("meta", {})
        desc = ", ".join(f"{k} {meta[k]}" for k in ("model", "conditions", "pairs", "seed", "git_commit") if k in meta)
        out.append(f"- `{inp['path']}`: {inp['trials']} trials" + (f" ({desc})" if desc else " (no meta sidecar)"))
    out.append("")
    infeasible = c["infeasible_constrained_conditions"]
    out.append(f"{c['trials']} trials, {c['conditions']} failure conditions, {c['pairs']} start–goal pairs "
               f"({c['tasks_pairs']['unconstrained']} unconstrained, {c['tasks_pairs']['constrained']} constrained, "
               f"{c['certified_pairs']} of the constrained certified feasible). Conditions by failure type: "
               + ", ".join(f"{k} {v}" for k, v in c["failure_type_conditions"].items())
               + f"; in domain {c['id_conditions']}, out of domain {c['ood_conditions']} (the paper: "
               f"{c['id_share_paper_percent']:g} % in domain); with a locked joint {c['locked_conditions']}. "
               f"Conditions infeasible for constrained motion (reported by the runner, excluded there): "
               f"{'unknown' if infeasible is None else infeasible}. Planners: "
               + ", ".join(f"{p} ({n} trials)" for p, n in c["planners"].items()) + ".")
    if report["warnings"]:
        out += ["", "**Warnings**", ""] + [f"- {w}" for w in report["warnings"]]
    out += headline_section(report)

    for sc in SCOPES:
        out += ["", f"## Table I, side by side — {SCOPE_TITLE[sc]}", "",
                "Measured: success rate [95 % bootstrap interval over conditions]; 5 s is the paper-comparable "
                "regime (fixed horizon), 10 s lets a damaged robot move slower.", "",
                paper_table(report, sc), "", "Where DEFT beats the paper and where not:", ""]
        out += [f"- {r['verdict'][sc]}" for r in report["table"]]

    out += ["", "## Every planner, every row", "",
            "Trivial baseline `straight_line` and the DEFT variants beside DEFT and the baseline "
            "(EVALUATION.md §6: DEFT is worth serving only where it beats the trivial baseline).", "",
            planners_table(report)]

    out += ["", "## How each row is computed", "",
            "A row's rate is the pooled success rate of the planner's trials that pass the row's filter; the "
            "interval resamples the failure conditions. Regime 5 s uses `success_fixed`, 10 s `success_scaled`. "
            "Scope *certified* drops constrained pairs with `certified = false` (unconstrained pairs stay).", ""]
    out += [f"- **{r['label']}**: {r['definition']}" for r in report["table"]]
    out += ["", "*Angle failure* includes `both` because the paper splits its 4.7k conditions into \"2.9k "
            "[that] include joint angle constraints (reduced and locked)\" and \"the rest [that] are joint velocity "
            "constraints\": with equally likely types, angle ∪ both is 2/3 of the conditions (3.1k of 4.7k), "
            "angle alone 1/3 (1.6k); the paper's 2.9k fits only the first reading."]
    out += views or []

    out += ["", "## Differences (all conditions)", "",
            "Pooled rate of A minus pooled rate of B over the conditions both ran, bootstrap resampling those "
            "conditions jointly; p is the two-sided bootstrap p-value. The paper: DEFT − baseline "
            f"{report['paper']['overall_diff_pp']['diff']} pp [{report['paper']['overall_diff_pp']['ci_low']}, "
            f"{report['paper']['overall_diff_pp']['ci_high']}].", ""]
    rows = []
    for rg in REGIMES:
        for sc in SCOPES:
            for key, d in report["differences"][rg][sc].items():
                floor = 2.0 / (report["settings"]["bootstrap"] + 1)
                p = f"≤ {floor:.2g}" if d["p_boot"] <= floor * 1.0001 else f"{d['p_boot']:.3g}"
                rows.append([f"{REGIME_SECONDS[rg]:g} s", sc, key.replace("-", " − "), diff_cell(d), p,
                             str(d["n_conditions"])])
    out.append(_md_table(["regime", "scope", "A − B", "difference [95 % CI]", "p (bootstrap)", "conditions"], rows)
               if rows else "No pair of planners to compare.")

    out += ["", "## Groups (5 s, all pairs)", ""]
    groups = report["groups"]["fixed"]["all"]
    levels = [("ood", "ID"), ("ood", "OOD")] + [("failure_type", f) for f in ("angle", "velocity", "both")] \
        + [("k_failed", str(k)) for k in range(1, 8)] + [("task", "unconstrained"), ("task", "constrained")]
    rows = []
    for f, lv in levels:
        line = [f"{f} = {lv}"]
        any_value = False
        for p in report["planners"]:
            iv = groups[p][f].get(lv)
            any_value |= iv is not None
            line.append(cell(iv) + (f" (n={iv['n_conditions']})" if iv else ""))
        if any_value:
            rows.append(line)
    out.append(_md_table(["group"] + report["planners"], rows))

    mw = report["mann_whitney"]
    out += ["", "## Mann–Whitney U between groups", "",
            f"Per-condition success rates compared between levels of a factor (number of failed joints binned "
            f"{', '.join(report['definitions']['k_bins_for_tests'])}); {mw['n_tests']} tests, "
            f"Benjamini–Hochberg across all of them (FDR {mw['fdr']:g}); {mw['n_significant']} significant; "
            f"{mw['n_skipped']} skipped (a group with fewer than {report['settings']['min_group']} conditions). "
            "The task test compares a condition's constrained rate with its unconstrained one across conditions.", ""]
    rows = []
    for e in mw["tests"]:
        if "p" not in e:
            continue
        rows.append([e["planner"], f"{REGIME_SECONDS[e['regime']]:g} s", e["scope"], e["factor"],
                     f"{e['group_a']} vs {e['group_b']}", f"{e['n_a']} / {e['n_b']}",
                     f"{100 * e['mean_a']:.1f} / {100 * e['mean_b']:.1f}", f"{e['u']:.1f}", f"{e['p']:.3g}",
                     f"{e['q']:.3g}", "yes" if e["significant"] else "no"])
    out.append(_md_table(["planner", "regime", "scope", "factor", "groups", "conditions", "mean rate %", "U",
                          "p", "BH q", "significant"], rows) if rows else "No test had enough conditions per group.")

    if report["per_condition"]:
        pc = report["paper"]["per_condition_unconstrained"]
        out += ["", "## Per condition: DEFT vs baseline", "",
                "Within each condition, DEFT's and the baseline's outcomes on the same pairs: Mann–Whitney U with "
                "BH across conditions, and the bootstrap interval of the difference (paired by pair). The paper "
                f"(unconstrained): significant in {pc['share_significant']} % of conditions, median interval "
                f"[{pc['median_ci_low']}, {pc['median_ci_high']}] %. With few pairs per condition few conditions "
                "can reach significance.", ""]
        rows = []
        for rg in REGIMES:
            for key, e in report["per_condition"][rg].items():
                if not e["n_conditions"]:
                    continue
                rows.append([f"{REGIME_SECONDS[rg]:g} s", key, str(e["n_conditions"]),
                             f"{e['pairs_per_condition_median']:g}", pct(e["share_significant_a_better"]),
                             pct(e["share_significant_b_better"]), f"{100 * e['median_diff']:+.1f}",
                             f"[{100 * e['median_ci_low']:+.1f}, {100 * e['median_ci_high']:+.1f}]"])
        out.append(_md_table(["regime", "task / scope", "conditions", "pairs each (median)",
                              "DEFT significantly better", "baseline significantly better",
                              "median difference pp", "median interval pp"], rows))

    out += ["", "## χ² test of independence, planner × success", "",
            report["definitions"]["chi2"] + ".", ""]
    rows = []
    for e in report["chi2"]:
        res = (f"{e['statistic']:.4g}", str(e["dof"]), f"{e['p']:.3g}") if "p" in e else ("—", "—", e["skipped"])
        rows.append([f"{REGIME_SECONDS[e['regime']]:g} s", e["scope"], e["task"], e["label"], *res])
    out.append(_md_table(["regime", "scope", "task", "planners", "χ²", "dof", "p"], rows))

    out += ["", "## Planning time", ""]
    rows = []
    for p, by_task in report["planning_time"].items():
        for task, v in by_task.items():
            rows.append([p, task, str(v["n"]), f"{1000 * v['median_s']:.1f}", f"{1000 * v['p95_s']:.1f}",
                         f"{1000 * v['mean_s']:.1f}", f"{1000 * v['max_s']:.1f}"])
    out.append(_md_table(["planner", "task", "trials", "median ms", "p95 ms", "mean ms", "max ms"], rows))

    out += ["", "## Why trials failed", "", "Failed checks (a trial can fail several), counted over trials.", ""]
    rows = []
    for p, by_rg in report["failed_checks"].items():
        for rg in REGIMES:
            if by_rg[rg]:
                rows.append([p, f"{REGIME_SECONDS[rg]:g} s", ", ".join(f"{k} {v}" for k, v in by_rg[rg].items())])
    out.append(_md_table(["planner", "regime", "checks (count)"], rows) if rows else "No trial failed.")

    if plots:
        out += ["", "## Plots", ""]
        for title, fname in plots.items():
            out += [f"![{title}]({fname})", ""]
    return "\n".join(out).rstrip() + "\n"
