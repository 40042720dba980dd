"""End to end: synthetic JSONL → `python -m deft_report` → report.md, report.json, cells.csv, PNGs; numbers
in report.json recomputed by hand from the records."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import base_record, write_lines
from deft_report.analysis import Settings, analyse
from deft_report.cli import main
from deft_report.loader import load_trials
from deft_report.paper import ROWS
from deft_report.synthetic import DEFAULT_P, synthetic_meta, synthetic_trials, write_jsonl

EVAL_DIR = Path(__file__).resolve().parents[1]
PLANNERS = ("deft", "deft_refine", "baseline", "straight_line")


@pytest.fixture(scope="module")
def records():
    p = dict(DEFAULT_P, deft_refine={"unconstrained": 0.97, "constrained": 0.6})
    return synthetic_trials(60, 6, planners=PLANNERS, seed=3, p_success=p)


@pytest.fixture(scope="module")
def run(records, tmp_path_factory):
    d = tmp_path_factory.mktemp("report")
    path = write_jsonl(records, d / "results.jsonl", synthetic_meta(records, seed=3))
    out = d / "out"
    rc = main(["--results", str(path), "--out", str(out), "--bootstrap", "400"])
    assert rc == 0
    return out, json.loads((out / "report.json").read_text())


def _rate(records, planner, keep, regime="fixed", scope="all"):
    sel = [r for r in records if r["planner"] == planner and keep(r)
           and (scope == "all" or r["task"] == "unconstrained" or r["certified"])]
    return sum(r[f"success_{regime}"] for r in sel) / len(sel), len(sel)


ROW_FILTERS = {  # the documented definitions, written independently of deft_report.paper
    "angle": lambda r: r["failure_type"] in ("angle", "both"),
    "velocity": lambda r: r["failure_type"] == "velocity",
    "in_domain": lambda r: not r["ood"],
    "out_of_domain": lambda r: r["ood"],
    "constrained": lambda r: r["task"] == "constrained",
    "unconstrained": lambda r: r["task"] == "unconstrained",
    "all": lambda r: True,
}


def test_files_are_written(run):
    out, rep = run
    for name in ("report.md", "report.json", "cells.csv", "success_vs_k.png", "success_by_failure_type.png",
                 "success_id_ood.png", "planning_time.png"):
        assert (out / name).stat().st_size > 100, name
    for png in out.glob("*.png"):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert set(rep["plots"].values()) == {p.name for p in out.glob("*.png")}
    md = (out / "report.md").read_text()
    assert "## Table I, side by side — all pairs" in md
    assert "| H.1 arbitrary failures | angle failure | 48.2 % | 84.3 %" in md
    for fname in rep["plots"].values():
        assert f"]({fname})" in md


def test_table_rows_follow_their_definitions(run, records):
    _, rep = run
    table = {r["key"]: r for r in rep["table"]}
    assert list(table) == [r.key for r in ROWS]
    assert table["angle"]["paper"] == {"baseline": 48.2, "deft": 84.3}
    assert table["in_domain"]["paper"] == {"baseline": None, "deft": 78.33}
    for key, keep in ROW_FILTERS.items():
        for regime in ("fixed", "scaled"):
            for scope in ("all", "certified"):
                for planner in PLANNERS:
                    expect, n = _rate(records, planner, keep, regime, scope)
                    got = table[key]["measured"][regime][scope][planner]
                    assert got["rate"] == pytest.approx(expect), (key, regime, scope, planner)
                    assert got["n_trials"] == n
                    assert got["ci_low"] <= got["rate"] <= got["ci_high"]
        assert table[key]["verdict"]["all"].startswith(table[key]["label"].capitalize())


def test_differences_and_counts(run, records):
    _, rep = run
    d = rep["differences"]["fixed"]["all"]["deft-baseline"]
    def every(r):
        return True

    assert d["diff"] == pytest.approx(_rate(records, "deft", every)[0] - _rate(records, "baseline", every)[0])
    assert d["ci_low"] < d["diff"] < d["ci_high"] and d["ci_low"] > 0  # DEFT 0.95/0.55 vs baseline 0.45/0.30
    assert set(rep["differences"]["scaled"]["certified"]) >= {"deft-baseline", "deft_refine-baseline",
                                                               "deft-straight_line", "baseline-straight_line"}
    c = rep["counts"]
    assert c["trials"] == len(records) and c["conditions"] == 60 and c["pairs"] == 360
    assert c["planners"] == {p: 360 for p in PLANNERS}
    constrained = {(r["condition"], r["pair"]): r["certified"] for r in records if r["task"] == "constrained"}
    assert c["constrained_pairs"] == len(constrained) and c["certified_pairs"] == sum(constrained.values())
    assert sum(c["failure_type_conditions"].values()) == 60 == c["id_conditions"] + c["ood_conditions"]


def test_group_tests_and_chi2(run, records):
    _, rep = run
    mw = rep["mann_whitney"]
    run_tests = [e for e in mw["tests"] if "p" in e]
    assert mw["n_tests"] == len(run_tests) > 0
    assert all(e["q"] >= e["p"] - 1e-15 for e in run_tests)
    # per planner × regime × scope: 1 (ood) + 3 (failure type pairs) + 6 (k bins pairs) + 1 (task)
    assert len(mw["tests"]) == len(PLANNERS) * 2 * 2 * 11
    task = next(e for e in run_tests
                if (e["planner"], e["regime"], e["scope"], e["factor"]) == ("deft", "fixed", "all", "task"))
    assert task["mean_a"] > task["mean_b"] and task["significant"]  # 0.95 vs 0.55: unconstrained is easier
    chi = next(e for e in rep["chi2"]
               if (e["regime"], e["scope"], e["task"], e["label"]) == ("fixed", "all", "both", "deft vs baseline"))
    k_d = sum(r["success_fixed"] for r in records if r["planner"] == "deft")
    k_b = sum(r["success_fixed"] for r in records if r["planner"] == "baseline")
    assert chi["table"] == [[k_d, 360 - k_d], [k_b, 360 - k_b]]
    assert chi["p"] < 1e-10
    pt = rep["planning_time"]["baseline"]["both"]
    times = [r["planning_time_s"] for r in records if r["planner"] == "baseline"]
    assert pt["median_s"] == pytest.approx(np.median(times)) and pt["p95_s"] == pytest.approx(np.percentile(times, 95))


def test_cells_csv_sums_to_trials(run, records):
    out, _ = run
    rows = list(csv.DictReader(open(out / "cells.csv")))
    assert sum(int(r["trials_all"]) for r in rows) == len(records)
    assert sum(int(r["successes_fixed_all"]) for r in rows) == sum(r["success_fixed"] for r in records)


def test_shards_give_the_same_report_as_one_file(records, tmp_path):
    one = load_trials([write_jsonl(records, tmp_path / "all.jsonl")])
    a = write_jsonl([r for r in records if r["condition"] % 2 == 0], tmp_path / "s0.jsonl")
    b = write_jsonl([r for r in records if r["condition"] % 2 == 1], tmp_path / "s1.jsonl")
    two = load_trials([a, b])
    s = Settings(n_boot=200, seed=1)
    ra, rb = analyse(one, s), analyse(two, s)
    assert ra["table"] == rb["table"] and ra["mann_whitney"] == rb["mann_whitney"]


def test_a_planner_missing_on_some_conditions(records, tmp_path):
    """straight_line ran only on conditions ≥ 30: its rates use those, differences the shared conditions."""
    recs = [r for r in records if not (r["planner"] == "straight_line" and r["condition"] < 30)]
    t = load_trials([write_jsonl(recs, tmp_path / "r.jsonl")])
    assert any("planner straight_line has 180 trials but 360" in w for w in t.warnings)
    rep = analyse(t, Settings(n_boot=200))
    row = next(r for r in rep["table"] if r["key"] == "all")
    sl = row["measured"]["fixed"]["all"]["straight_line"]
    assert sl["n_conditions"] == 30
    assert sl["rate"] == pytest.approx(_rate(recs, "straight_line", lambda r: True)[0])
    d = row["diffs"]["fixed"]["all"]["deft-straight_line"]
    assert d["n_conditions"] == 30
    assert d["rate_a"] == pytest.approx(_rate(recs, "deft", lambda r: r["condition"] >= 30)[0])
    assert d["rate_b"] == pytest.approx(sl["rate"])
    assert row["measured"]["fixed"]["all"]["deft"]["n_conditions"] == 60


def test_same_seed_same_numbers_other_seed_other_intervals(records, tmp_path):
    t = load_trials([write_jsonl(records, tmp_path / "r.jsonl")])
    a, b = analyse(t, Settings(n_boot=200, seed=5)), analyse(t, Settings(n_boot=200, seed=5))
    c = analyse(t, Settings(n_boot=200, seed=6))
    assert a["table"] == b["table"]
    ia, ic = a["table"][0]["measured"]["fixed"]["all"]["deft"], c["table"][0]["measured"]["fixed"]["all"]["deft"]
    assert ia["rate"] == ic["rate"] and (ia["ci_low"], ia["ci_high"]) != (ic["ci_low"], ic["ci_high"])


def _handmade(tmp_path):
    """8 conditions × 4 pairs; DEFT always succeeds, the baseline never; half 'both', half 'velocity'."""
    recs = []
    for c in range(8):
        ft = "both" if c < 4 else "velocity"
        for p in range(4):
            for planner, ok in (("deft", True), ("baseline", False)):
                over = dict(condition=c, pair=p, seed=100 * c + p, planner=planner, failure_type=ft,
                            locked=0, ood=c % 2 == 1, task="unconstrained" if p < 2 else "constrained",
                            certified=None if p < 2 else p == 2)
                if not ok:
                    over.update(success_fixed=False, success_scaled=False, failed_checks_fixed=["positions"],
                                failed_checks_scaled=["positions"], duration_s=None)
                recs.append(base_record(**over))
    return write_lines(tmp_path / "hand.jsonl", recs)


def test_handmade_extremes(tmp_path):
    rep = analyse(load_trials([_handmade(tmp_path)]), Settings(n_boot=200))
    table = {r["key"]: r for r in rep["table"]}
    # 'both' counts as an angle failure, not as a velocity failure
    assert table["angle"]["measured"]["fixed"]["all"]["deft"]["n_trials"] == 16
    assert table["velocity"]["measured"]["fixed"]["all"]["baseline"]["n_trials"] == 16
    assert table["constrained"]["measured"]["fixed"]["certified"]["deft"]["n_trials"] == 8  # pair 3 uncertified
    d = table["all"]["diffs"]["fixed"]["all"]["deft-baseline"]
    assert (d["diff"], d["ci_low"], d["ci_high"]) == (1.0, 1.0, 1.0)
    assert "DEFT beats the paper's 84.3 %" in table["angle"]["verdict"]["all"]
    assert "weaker than the paper's" in table["angle"]["verdict"]["all"]
    assert "straight line" not in table["angle"]["verdict"]["all"]  # not run: nothing claimed
    pc = rep["per_condition"]["fixed"]["both/all"]
    assert pc["n_conditions"] == 8 and pc["median_diff"] == 1.0


def test_paper_table_flag_prints_and_errors_exit_2(tmp_path, capsys):
    path = _handmade(tmp_path)
    assert main(["--results", str(path), "--out", str(tmp_path / "o"), "--paper-table", "--no-plots",
                 "--bootstrap", "200"]) == 0
    printed = capsys.readouterr().out
    assert "| hypothesis | condition | paper baseline | paper DEFT | measured baseline 5 s" in printed
    assert "| H.3 primitives | constrained | 30.93 % | 46.42 % |" in printed
    assert not list((tmp_path / "o").glob("*.png"))
    bad = write_lines(tmp_path / "bad.jsonl", [base_record(task="sideways")])
    assert main(["--results", str(bad), "--out", str(tmp_path / "o2")]) == 2
    err = capsys.readouterr().err
    assert f"{bad}:1: field 'task'" in err
    assert not (tmp_path / "o2").exists()


def test_module_entry_point(tmp_path):
    path = _handmade(tmp_path)
    res = subprocess.run([sys.executable, "-m", "deft_report", "--results", str(path), "--out", str(tmp_path / "m"),
                          "--no-plots", "--bootstrap", "100"], cwd=EVAL_DIR, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert json.loads((tmp_path / "m" / "report.json").read_text())["schema"] == "deft-report/1"
