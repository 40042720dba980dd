"""Pair-by-pair comparisons (deft_report.pairs) and the headline (analysis.headline), on
hand-built trials whose answers are known."""

import json

import numpy as np
import pytest

from conftest import base_record, write_lines
from deft_report.analysis import Settings, analyse
from deft_report.cli import main
from deft_report.loader import ResultsError, load_trials
from deft_report.pairs import MAX_LISTED, pairwise
from deft_report.synthetic import DEFAULT_P, synthetic_meta, synthetic_trials, write_jsonl


def trial(condition, pair, planner, ok5, ok10=None, duration=None, task="unconstrained", samples=1):
    ok10 = ok5 if ok10 is None else ok10
    if duration is None:
        duration = 3.0 if ok5 else (7.0 if ok10 else None)
    cf = [] if ok5 else (["duration"] if ok10 else ["self_collision"])
    cs = [] if ok10 else ["self_collision"]
    return base_record(condition=condition, pair=pair, planner=planner, task=task,
                       certified=True if task == "constrained" else None, success_fixed=ok5,
                       success_scaled=ok10, failed_checks_fixed=cf, failed_checks_scaled=cs, duration_s=duration,
                       seed=1000 * condition + pair, samples=samples)


# (condition, pair) -> {planner: (valid at 5 s, valid at 10 s, duration)}
CASES = {
    (0, 0): {"deft_service": (True, True, 2.0), "classical_service": (True, True, 4.0),
             "deft_cascade": (True, True, 4.0), "baseline": (False, False, None)},
    (0, 1): {"deft_service": (True, True, 3.0), "classical_service": (False, False, None),  # a DEFT-only win
             "deft_cascade": (True, True, 3.0), "baseline": (False, False, None)},
    (1, 0): {"deft_service": (False, True, 6.0), "classical_service": (True, True, 3.0),
             "deft_cascade": (False, True, 6.5), "baseline": (False, False, None)},  # cascade loses at 5 s only
    (1, 1): {"deft_service": (False, False, None), "classical_service": (False, False, None),
             "deft_cascade": (False, False, None), "baseline": (True, True, 4.5)},  # a classical-only win
}


def records():
    out = []
    for (c, p), by in CASES.items():
        task = "constrained" if p == 1 else "unconstrained"
        for planner, (ok5, ok10, dur) in by.items():
            out.append(trial(c, p, planner, ok5, ok10, dur, task=task, samples=0 if planner == "deft_cascade" else 1))
    return out


@pytest.fixture
def trials(tmp_path):
    return load_trials([write_lines(tmp_path / "r.jsonl", records())])


def test_deft_only_wins_count_pairs_only_a_deft_variant_solves(trials):
    w = pairwise(trials)["deft_only_wins"]
    assert w["deft_variants"] == ["deft_service", "deft_cascade"]
    assert w["classical_planners"] == ["baseline", "classical_service"]
    both = w["fixed"]["both"]
    assert (both["pairs"], both["deft_only_wins"], both["classical_only_wins"]) == (4, 1, 2)
    assert both["listed"] == [[0, 1]]
    assert both["by_variant"] == {"deft_service": 1, "deft_cascade": 1}
    assert w["fixed"]["constrained"]["deft_only_wins"] == 1 and w["fixed"]["unconstrained"]["deft_only_wins"] == 0
    # At 10 s pair (1, 0) is solved by both sides: only (1, 1) is classical-only.
    assert w["scaled"]["both"]["classical_only_wins"] == 1


def test_duration_ratio_on_pairs_both_solve(trials):
    r = pairwise(trials)["duration_ratio"]
    assert (r["a"], r["b"]) == ("deft_service", "classical_service")
    fixed = r["fixed"]["both"]
    assert fixed["pairs_both_solve"] == 1 and fixed["median"] == pytest.approx(0.5)
    scaled = r["scaled"]["both"]  # 2 / 4 and 6 / 3
    assert scaled["pairs_both_solve"] == 2 and scaled["median"] == pytest.approx(1.25)
    assert scaled["share_a_shorter"] == pytest.approx(0.5)
    assert r["fixed"]["constrained"]["median"] is None


def test_cascade_losses_name_the_pairs_it_loses(trials):
    c = pairwise(trials)["cascade_losses"]
    assert c["against"] == ["deft_service", "classical_service"]
    assert (c["fixed"]["both"]["lost"], c["fixed"]["both"]["solved_by_others"]) == (1, 3)
    assert c["fixed"]["both"]["listed"] == [[1, 0]]
    assert c["scaled"]["both"]["lost"] == 0 and c["scaled"]["unconstrained"]["lost"] == 0


def test_missing_planners_give_none(tmp_path):
    recs = [r for r in records() if r["planner"] in ("baseline", "deft_service")]
    pw = pairwise(load_trials([write_lines(tmp_path / "r.jsonl", recs)]))
    assert pw["duration_ratio"] is None and pw["cascade_losses"] is None
    assert pw["deft_only_wins"]["fixed"]["both"]["deft_only_wins"] == 2


def test_only_the_cascade_may_write_zero_samples(tmp_path):
    load_trials([write_lines(tmp_path / "a.jsonl", [trial(0, 0, "deft_cascade", True, samples=0)])])
    with pytest.raises(ResultsError, match="samples"):
        load_trials([write_lines(tmp_path / "b.jsonl", [trial(0, 0, "deft_service", True, samples=0)])])


def test_listed_pairs_are_capped(tmp_path):
    recs = []
    for c in range(MAX_LISTED + 5):
        recs += [trial(c, 0, "deft", True), trial(c, 0, "baseline", False)]
    w = pairwise(load_trials([write_lines(tmp_path / "r.jsonl", recs)]))["deft_only_wins"]
    assert w["fixed"]["both"]["deft_only_wins"] == MAX_LISTED + 5
    assert len(w["fixed"]["both"]["listed"]) == MAX_LISTED


def test_the_headline_is_deft_service_minus_classical_service_per_row(tmp_path):
    planners = ("deft_service", "deft_cascade", "classical_service", "baseline")
    p = dict(DEFAULT_P, deft_service={"unconstrained": 0.97, "constrained": 0.7},
             deft_cascade={"unconstrained": 0.97, "constrained": 0.7},
             classical_service={"unconstrained": 0.9, "constrained": 0.6})
    recs = synthetic_trials(30, 4, planners=planners, seed=5, p_success=p)
    path = write_jsonl(recs, tmp_path / "results.jsonl", synthetic_meta(recs, seed=5))
    rep = analyse(load_trials([path]), Settings(n_boot=200))
    h = rep["headline"]
    assert (h["a"], h["b"]) == ("deft_service", "classical_service")
    assert [r["key"] for r in h["rows"]] == [r["key"] for r in rep["table"]]
    all_row = next(r for r in h["rows"] if r["key"] == "all")
    for rg, col in (("fixed", "success_fixed"), ("scaled", "success_scaled")):
        rate = {q: np.mean([r[col] for r in recs if r["planner"] == q]) for q in ("deft_service", "classical_service")}
        d = all_row["diff"][rg]["all"]
        assert d["diff"] == pytest.approx(rate["deft_service"] - rate["classical_service"])
        assert d["ci_low"] <= d["diff"] <= d["ci_high"]
    out = tmp_path / "out"
    assert main(["--results", str(path), "--out", str(out), "--bootstrap", "200", "--no-plots"]) == 0
    md = (out / "report.md").read_text()
    assert "## Headline: DEFT in the service vs the classical service" in md
    assert md.index("## Headline") < md.index("## Table I")
    assert "**Pairs deft_cascade loses at 5 s**" in md and "**DEFT-only wins at 10 s**" in md
    saved = json.loads((out / "report.json").read_text())
    lost = saved["pairwise"]["cascade_losses"]["fixed"]["both"]["lost"]
    assert f"both {lost} of" in md


def test_no_headline_without_the_service_planners(tmp_path):
    recs = synthetic_trials(20, 4, planners=("deft", "baseline"), seed=2)
    rep = analyse(load_trials([write_jsonl(recs, tmp_path / "r.jsonl")]), Settings(n_boot=100))
    assert rep["headline"] is None and rep["pairwise"]["cascade_losses"] is None
