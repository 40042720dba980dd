"""`python -m deft_report --results R.jsonl [--results more.jsonl …] --out DIR [--paper-table]`."""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np

from . import FAILURE_TYPES, PLANNERS, REGIMES, SCOPES, TASKS
from .analysis import Cells, Settings, analyse
from .loader import ResultsError, load_trials
from .render import paper_table, render
from .stats import DEFAULT_BOOTSTRAP
from .views import DEFAULT_PER_ROW, ViewsError, load_views, row_views, views_section


def _json_default(o):
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


def write_cells_csv(trials, path: Path) -> None:
    """Per (condition, task, planner): trials and successes per regime and scope — every rate derives from it."""
    cells = Cells(trials)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        head = ["condition", "task", "planner", "failure_type", "k_failed", "locked", "ood"]
        for sc in SCOPES:
            head += [f"trials_{sc}"] + [f"successes_{rg}_{sc}" for rg in REGIMES]
        w.writerow(head)
        for i in range(cells.condition.size):
            row = [int(cells.condition[i]), TASKS[cells.task[i]], PLANNERS[cells.planner[i]],
                   FAILURE_TYPES[cells.failure_type[i]], int(cells.k_failed[i]), int(cells.locked[i]),
                   str(bool(cells.ood[i])).lower()]
            for sc in SCOPES:
                row += [int(cells.n[sc][i])] + [int(cells.s[(rg, sc)][i]) for rg in REGIMES]
            w.writerow(row)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m deft_report", description=(
        "Report of a `deft eval` run (docs/results-format.md): success rates with bootstrap intervals, "
        "DEFT − baseline, Mann–Whitney U with BH, χ², planning times, the paper's Table I beside the "
        "measured one, plots. Writes report.md, report.json, cells.csv and PNGs into --out."))
    ap.add_argument("--results", action="extend", nargs="+", required=True, metavar="R.jsonl",
                    help="trial JSONL file(s); shards of one run are merged (repeat or list several)")
    ap.add_argument("--out", required=True, type=Path, metavar="DIR", help="output folder (created)")
    ap.add_argument("--paper-table", action="store_true",
                    help="also print the side-by-side Table I (Markdown, all pairs and certified pairs) to stdout")
    ap.add_argument("--bootstrap", type=int, default=DEFAULT_BOOTSTRAP, metavar="B",
                    help=f"bootstrap replicates (default {DEFAULT_BOOTSTRAP})")
    ap.add_argument("--seed", type=int, default=0, help="seed of the bootstrap (default 0)")
    ap.add_argument("--min-group", type=int, default=3, metavar="M",
                    help="skip a Mann–Whitney test when a group has fewer conditions (default 3)")
    ap.add_argument("--views", type=Path, metavar="DIR",
                    help="a `deft eval views` folder: link its views of failing trials from each row")
    ap.add_argument("--views-per-row", type=int, default=DEFAULT_PER_ROW, metavar="N",
                    help=f"views linked per row and planner (default {DEFAULT_PER_ROW})")
    ap.add_argument("--no-plots", action="store_true", help="skip the PNGs")
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.bootstrap < 100:
        print("error: --bootstrap must be at least 100", file=sys.stderr)
        return 2
    if args.min_group < 1:
        print("error: --min-group must be at least 1", file=sys.stderr)
        return 2
    try:
        trials = load_trials(args.results)
    except ResultsError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    views = None
    if args.views is not None:
        try:
            index = load_views(args.views)
            rows = row_views(index, args.views, args.out, args.views_per_row)
        except ViewsError as e:
            print(f"error: views: {e}", file=sys.stderr)
            return 2
        views = views_section(index, rows)
    settings = Settings(n_boot=args.bootstrap, seed=args.seed, min_group=args.min_group)
    report = analyse(trials, settings)
    args.out.mkdir(parents=True, exist_ok=True)
    plots = {}
    if not args.no_plots:
        from .plots import make_plots
        plots = make_plots(trials, report, args.out)
    report["plots"] = plots
    if views is not None:
        report["views"] = rows
    (args.out / "report.json").write_text(json.dumps(report, indent=1, default=_json_default, allow_nan=False) + "\n")
    (args.out / "report.md").write_text(render(report, plots, views))
    write_cells_csv(trials, args.out / "cells.csv")
    for w in report["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    if args.paper_table:
        for sc in SCOPES:
            print(f"\n{'All pairs' if sc == 'all' else 'Certified pairs'}:\n")
            print(paper_table(report, sc))
    print(f"wrote {args.out / 'report.md'}, report.json, cells.csv" + (f" and {len(plots)} plots" if plots else ""),
          file=sys.stderr)
    return 0
