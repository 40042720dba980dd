"""The loader accepts the format and rejects every malformed field, naming the file, line and field."""

import json

import numpy as np
import pytest

from conftest import base_record, write_lines
from deft_report.loader import ResultsError, load_trials
from deft_report.synthetic import synthetic_meta, synthetic_trials, write_jsonl


def test_valid_records_load(tmp_path):
    recs = synthetic_trials(12, 4, seed=1)
    path = write_jsonl(recs, tmp_path / "r.jsonl", synthetic_meta(recs))
    t = load_trials([path])
    assert len(t) == len(recs) == 12 * 4 * 3
    assert t.planners_present() == ["deft", "baseline", "straight_line"]
    assert int(t.success_fixed.sum()) == sum(r["success_fixed"] for r in recs)
    assert np.array_equal(t.certified == 1, np.array([r["certified"] is True for r in recs]))
    assert np.isnan(t.duration_s).sum() == sum(r["duration_s"] is None for r in recs)
    assert t.metas and t.metas[0]["meta"]["schema"] == "deft-eval/1"
    assert not [w for w in t.warnings if "meta" in w]


def test_every_deft_variant_may_draw_several_samples_and_keeps_report_order(tmp_path):
    planners = ["baseline", "deft_service", "deft", "deft_refine"]
    recs = [base_record(planner=p, samples=1 if p in ("deft", "baseline") else 8) for p in planners]
    t = load_trials([write_lines(tmp_path / "r.jsonl", recs)])
    assert t.planners_present() == ["deft", "deft_refine", "deft_service", "baseline"]
    bad = write_lines(tmp_path / "b.jsonl", [base_record(planner="straight_line", samples=8)])
    with pytest.raises(ResultsError, match="expected 1 for planner straight_line"):
        load_trials([bad])


def test_a_gzipped_results_file_loads_with_its_meta(tmp_path):
    import gzip
    import shutil
    recs = synthetic_trials(6, 4, seed=2)
    path = write_jsonl(recs, tmp_path / "r.jsonl", synthetic_meta(recs))
    gz = tmp_path / "r.jsonl.gz"
    with open(path, "rb") as src, gzip.open(gz, "wb") as dst:
        shutil.copyfileobj(src, dst)
    path.unlink()
    t = load_trials([gz])
    assert len(t) == len(recs)
    assert t.metas and t.metas[0]["path"].endswith("r.jsonl.meta.json")
    assert int(t.success_fixed.sum()) == sum(r["success_fixed"] for r in recs)
    cut = tmp_path / "cut.jsonl.gz"
    cut.write_bytes(gz.read_bytes()[:-20])
    with pytest.raises(ResultsError, match=r"cut.jsonl.gz: cannot read"):
        load_trials([cut])


CONSTRAINED = dict(task="constrained", certified=True)
FAILED = dict(success_fixed=False, success_scaled=False, failed_checks_fixed=["positions"],
              failed_checks_scaled=["positions"])

# (overrides, field named in the error, words of the message)
BAD = [
    (dict(condition=-1), "condition", "integer >= 0"),
    (dict(condition="3"), "condition", "expected an integer"),
    (dict(condition=True), "condition", "expected an integer, got true"),
    (dict(pair=1.5), "pair", "expected an integer"),
    (dict(seed=-1), "seed", "0..18446744073709551615"),
    (dict(seed=2 ** 64), "seed", "0..18446744073709551615"),
    (dict(planner="rrt"), "planner", "expected one of deft"),
    (dict(task="push"), "task", "unconstrained, constrained"),
    (dict(failure_type="torque"), "failure_type", "angle, velocity, both"),
    (dict(k_failed=0), "k_failed", "1..7"),
    (dict(k_failed=8), "k_failed", "1..7"),
    (dict(k_failed=2, locked=3), "locked", "only k_failed = 2"),
    (dict(failure_type="velocity", locked=1), "locked", "velocity-only"),
    (dict(ood="yes"), "ood", "true or false"),
    (dict(mahalanobis=-0.1), "mahalanobis", "finite number >= 0"),
    (dict(knn=None), "knn", "expected a number, got null"),
    (dict(task="constrained", certified=None), "certified", "on a constrained pair"),
    (dict(certified=True), "certified", "null on an unconstrained pair"),
    (dict(success_fixed=1), "success_fixed", "true or false"),
    (dict(success_scaled=False, failed_checks_scaled=["positions"]), "success_scaled", "cannot pass at 5 s"),
    (dict(failed_checks_fixed="duration"), "failed_checks_fixed", "list of check names"),
    (dict(failed_checks_fixed=["duration"]), "failed_checks_fixed", "success_fixed is true but"),
    (dict(FAILED, failed_checks_fixed=[]), "failed_checks_fixed", "no failed check is named"),
    (dict(FAILED, failed_checks_fixed=["positions", 3], failed_checks_scaled=["positions"]),
     "failed_checks_fixed", "element 1"),
    (dict(FAILED, failed_checks_scaled=["positions", "floor"]), "failed_checks_scaled", "passed at 5 s"),
    (dict(planning_time_s="fast"), "planning_time_s", "expected a number"),
    (dict(duration_s=None), "duration_s", "null (no trajectory)"),
    (dict(duration_s=6.0, success_fixed=True), "duration_s", "exceeds 5.0 s"),
    (dict(duration_s=10.5, success_fixed=False, failed_checks_fixed=["duration"]), "duration_s", "exceeds 10.0 s"),
    (dict(samples=0), "samples", "integer >= 1"),
    (dict(planner="baseline", samples=4), "samples", "expected 1 for planner baseline"),
]


@pytest.mark.parametrize("over,field,words", BAD, ids=[f"{b[1]}-{i}" for i, b in enumerate(BAD)])
def test_malformed_field_is_named_with_its_line(tmp_path, over, field, words):
    good = base_record()
    bad = base_record(**{"pair": 1, **over})
    path = write_lines(tmp_path / "r.jsonl", [good, bad])
    with pytest.raises(ResultsError) as e:
        load_trials([path])
    msg = str(e.value)
    assert f"{path}:2: field '{field}'" in msg
    assert words in msg


def test_missing_fields_are_listed(tmp_path):
    rec = base_record()
    del rec["ood"], rec["samples"]
    path = write_lines(tmp_path / "r.jsonl", [rec])
    with pytest.raises(ResultsError, match=r"r.jsonl:1: field 'ood': missing \(also missing: samples\)"):
        load_trials([path])


def test_not_json_not_an_object_and_nan(tmp_path):
    path = write_lines(tmp_path / "r.jsonl", [base_record()],
                       raw_lines=["{not json", "[1, 2]", json.dumps(base_record(pair=3)).replace("0.3", "NaN")])
    with pytest.raises(ResultsError) as e:
        load_trials([path])
    msg = str(e.value)
    assert "3 invalid trial line(s)" in msg
    assert f"{path}:2: not valid JSON" in msg
    assert f"{path}:3: field '(line)': expected a JSON object" in msg
    assert f"{path}:4: not valid JSON" in msg and "NaN is not allowed" in msg


def test_many_errors_are_counted_and_the_first_shown(tmp_path):
    recs = [base_record(pair=i, k_failed=9) for i in range(30)]
    path = write_lines(tmp_path / "r.jsonl", recs)
    with pytest.raises(ResultsError, match=r"30 invalid trial line\(s\)[\s\S]*and 10 more"):
        load_trials([path], max_errors=20)


def test_blank_lines_are_skipped_and_unknown_fields_warned(tmp_path):
    path = write_lines(tmp_path / "r.jsonl", [base_record(), base_record(pair=1, extra_field=1)], raw_lines=["", "  "])
    t = load_trials([path])
    assert len(t) == 2
    assert any("field 'extra_field' is not in the format" in w and "r.jsonl:2" in w for w in t.warnings)
    assert any("no meta sidecar" in w for w in t.warnings)


def test_duplicate_trial_across_shards(tmp_path):
    a = write_lines(tmp_path / "a.jsonl", [base_record(), base_record(pair=1)])
    b = write_lines(tmp_path / "b.jsonl", [base_record(pair=1)])
    twice = r"a.jsonl:2 and .*b.jsonl:1: condition 0, pair 1, planner deft appears twice"
    with pytest.raises(ResultsError, match=twice):
        load_trials([a, b])


def test_pair_fields_must_agree_between_planners(tmp_path):
    recs = [base_record(), base_record(planner="baseline", seed=999)]
    path = write_lines(tmp_path / "r.jsonl", recs)
    with pytest.raises(ResultsError, match=r"r.jsonl:1 and .*r.jsonl:2: field 'seed' differs between planners"):
        load_trials([path])
    recs = [base_record(**CONSTRAINED), base_record(planner="baseline", task="constrained", certified=False)]
    with pytest.raises(ResultsError, match="field 'certified' differs between planners"):
        load_trials([write_lines(tmp_path / "c.jsonl", recs)])


def test_condition_fields_must_agree_across_shards(tmp_path):
    a = write_lines(tmp_path / "a.jsonl", [base_record()])
    b = write_lines(tmp_path / "b.jsonl", [base_record(pair=1, failure_type="both")])
    with pytest.raises(ResultsError, match=r"field 'failure_type' differs within condition 0 \(angle vs both\)"):
        load_trials([a, b])
    c = write_lines(tmp_path / "c.jsonl", [base_record(pair=2, mahalanobis=1.6)])
    with pytest.raises(ResultsError, match="field 'mahalanobis' differs within condition 0"):
        load_trials([a, c])


def test_shards_merge(tmp_path):
    recs = synthetic_trials(10, 3, seed=2)
    a = write_jsonl([r for r in recs if r["condition"] < 5], tmp_path / "s0.jsonl")
    b = write_jsonl([r for r in recs if r["condition"] >= 5], tmp_path / "s1.jsonl")
    t = load_trials([a, b])
    assert len(t) == len(recs)
    assert set(t.file_index.tolist()) == {0, 1}
    assert t.where(int(np.argmax(t.condition))).startswith(str(b))


def test_meta_sidecar_both_names_and_validation(tmp_path):
    recs = synthetic_trials(3, 2, seed=0)
    meta = synthetic_meta(recs)
    path = write_jsonl(recs, tmp_path / "run.jsonl")
    (tmp_path / "run.meta.json").write_text(json.dumps(meta))
    t = load_trials([path])
    assert t.metas[0]["path"].endswith("run.meta.json")
    (tmp_path / "run.meta.json").write_text(json.dumps(dict(meta, schema="deft-eval/0")))
    with pytest.raises(ResultsError, match=r"run.meta.json: field 'schema': expected 'deft-eval/1'"):
        load_trials([path])
    (tmp_path / "run.meta.json").write_text(json.dumps(dict(meta, thresholds={"mahalanobis": "x", "knn": 1})))
    with pytest.raises(ResultsError, match=r"field 'thresholds.mahalanobis'"):
        load_trials([path])


def test_ood_flags_checked_against_meta_thresholds(tmp_path):
    recs = synthetic_trials(6, 2, seed=0)
    meta = synthetic_meta(recs)
    for r in recs:
        if r["condition"] == 4:
            r["ood"] = not r["ood"]
    path = write_jsonl(recs, tmp_path / "r.jsonl", meta)
    t = load_trials([path])
    assert any("1 condition(s) have an ood flag that disagrees" in w and "condition 4" in w for w in t.warnings)


def test_missing_file_and_empty_file(tmp_path):
    with pytest.raises(ResultsError, match="no such results file"):
        load_trials([tmp_path / "nope.jsonl"])
    empty = tmp_path / "e.jsonl"
    empty.write_text("\n")
    with pytest.raises(ResultsError, match="no trials"):
        load_trials([empty])
