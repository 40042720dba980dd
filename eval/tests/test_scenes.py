"""The scene benchmark's report (deft_report.scenes) on hand-built trials whose answers are known."""

import gzip
import json

import pytest

from deft_report.scenes import (
    SceneResultsError,
    analyse_scenes,
    load_scene_trials,
    main,
    parse_scene_record,
    render_scenes,
)


def rec(family, scene, pair, planner, ok5, ok10=None, duration=None, kind="free", answered_by=None, time=0.1):
    ok10 = ok5 if ok10 is None else ok10
    if duration is None:
        duration = 3.0 if ok5 else (7.0 if ok10 else None)
    return {"family": family, "scene": scene, "scene_seed": 7, "pair": pair, "seed": 100 * scene + pair,
            "kind": kind, "planner": planner, "task": "constrained" if kind == "level" else "unconstrained",
            "failure_type": "angle", "k_failed": 1, "locked": 0, "attempts": 1, "success_fixed": ok5,
            "success_scaled": ok10, "failed_checks_fixed": [] if ok5 else ["scene_collision"],
            "failed_checks_scaled": [] if ok10 else ["scene_collision"], "planning_time_s": time,
            "duration_s": duration, "samples": 1 if planner == "classical_service" else 8,
            "answered_by": answered_by or ("rrt_connect" if planner in ("classical_service", "deft_cascade")
                                           else "deft")}


# (family, scene, pair) -> {planner: (ok at 5 s, ok at 10 s)}
CASES = {
    ("table", 0, 0): {"deft": (True, True), "deft_guided": (True, True), "classical_service": (True, True),
                      "deft_cascade": (True, True)},
    ("table", 0, 1): {"deft": (False, False), "deft_guided": (True, True), "classical_service": (False, False),
                      "deft_cascade": (True, True)},  # a guided-only DEFT win; the cascade's DEFT stage answers
    ("wall", 0, 0): {"deft": (False, True), "deft_guided": (False, False), "classical_service": (True, True),
                     "deft_cascade": (True, True)},  # unguided only (at 10 s); classical wins at 5 s
    ("wall", 1, 1): {"deft": (False, False), "deft_guided": (False, False), "classical_service": (False, False),
                     "deft_cascade": (False, False)},  # nobody
}


def records():
    out = []
    for (f, s, p), by in CASES.items():
        for planner, (ok5, ok10) in by.items():
            ans = "deft" if (planner == "deft_cascade" and (f, s, p) == ("table", 0, 1)) else None
            out.append(rec(f, s, p, planner, ok5, ok10, answered_by=ans, kind="hard" if p % 2 else "free"))
    return out


def write(path, recs, gz=False):
    text = "".join(json.dumps(r) + "\n" for r in recs)
    if gz:
        with gzip.open(path, "wt") as fh:
            fh.write(text)
    else:
        path.write_text(text)
    return path


def test_rates_wins_guided_and_cascade_are_counted_pair_by_pair(tmp_path):
    a = analyse_scenes(load_scene_trials([write(tmp_path / "r.jsonl", records())]), n_boot=200)
    assert a["counts"] == {"trials": 16, "pairs": 4, "scenes": 3, "families": ["table", "wall"],
                           "planners": ["deft", "deft_guided", "classical_service", "deft_cascade"]}
    fam = a["by_family"]
    assert fam["table"]["deft_guided"]["scaled"]["successes"] == 2
    assert fam["wall"]["deft"]["scaled"]["successes"] == 1
    assert fam["wall"]["deft"]["fixed"]["successes"] == 0
    assert fam["all"]["classical_service"]["scaled"]["rate"] == pytest.approx(0.5)
    assert fam["all"]["deft_cascade"]["scaled"]["rate"] == pytest.approx(0.75)
    # Durations are of the 10 s successes: the wall's deft success took 7 s.
    assert fam["wall"]["deft"]["duration_median_s"] == pytest.approx(7.0)
    assert fam["wall"]["deft"]["latency_median_s"] == pytest.approx(0.1)
    w = a["deft_only_wins"]
    assert w["scaled"]["deft_guided"]["wins"] == 1 and w["scaled"]["deft_guided"]["wins_by_family"] == {"table": 1}
    assert w["scaled"]["deft_guided"]["listed"] == [["table", 0, 1]]
    assert w["scaled"]["deft"]["wins"] == 0 and w["scaled"]["deft"]["losses"] == 0
    assert w["fixed"]["deft"]["losses"] == 1
    assert a["guided_vs_unguided"] == {"pairs": 4, "guided_only": 1, "unguided_only": 1, "both": 1, "neither": 1}
    c = a["cascade"]
    assert (c["solved_scaled"], c["pairs"], c["answered_by_deft"]) == (3, 4, 1)
    assert not c["meets_target"] and c["unsolved"] == [["wall", 1, 1]]
    assert a["by_kind"]["hard"]["deft_guided"]["scaled"]["successes"] == 1
    md = render_scenes(a)
    assert "MISSES the 99 % target" in md and "| table | deft_guided | 2 |" in md


def test_the_cli_reads_gzip_and_the_meta_and_writes_both_files(tmp_path, capsys):
    r = write(tmp_path / "r.jsonl.gz", records(), gz=True)
    (tmp_path / "r.jsonl.meta.json").write_text(json.dumps(
        {"seed": 3, "scenes_per_family": 2, "pairs_per_scene": 2, "best_of": 8, "guide_scale": 20.0,
         "git_commit": "abc"}))
    assert main(["--results", str(r), "--out", str(tmp_path / "rep"), "--bootstrap", "100"]) == 0
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "Seed 3, 2 scenes × 2 pairs per family" in md and "commit `abc`" in md
    assert json.loads((tmp_path / "rep" / "report.json").read_text())["cascade"]["pairs"] == 4
    assert json.loads(capsys.readouterr().out)["trials"] == 16


@pytest.mark.parametrize("field,value,needle", [
    ("family", "kitchen", "family"),
    ("planner", "rrt", "planner"),
    ("success_fixed", "yes", "success_fixed"),
    ("duration_s", None, "duration_s"),
    ("duration_s", 6.0, "duration_s"),
    ("task", "constrained", "task"),
    ("answered_by", "oracle", "answered_by"),
])
def test_a_bad_line_names_its_field(field, value, needle):
    r = rec("wall", 0, 0, "deft", True)
    r[field] = value
    with pytest.raises(KeyError, match=needle):
        parse_scene_record(r)


def test_a_repeated_trial_and_an_empty_file_are_errors(tmp_path, capsys):
    one = rec("wall", 0, 0, "deft", True)
    with pytest.raises(SceneResultsError, match="already"):
        load_scene_trials([write(tmp_path / "a.jsonl", [one, one])])
    with pytest.raises(SceneResultsError, match="no trials"):
        load_scene_trials([write(tmp_path / "b.jsonl", [])])
    (tmp_path / "c.jsonl").write_text("{not json\n")
    assert main(["--results", str(tmp_path / "c.jsonl"), "--out", str(tmp_path / "o")]) == 2
    assert "c.jsonl:1" in capsys.readouterr().err


def test_near_contact_false_refusals_and_the_audit_are_counted(tmp_path):
    recs = []
    for pair, refused in ((0, True), (1, False)):
        for planner in ("classical_service", "deft_cascade"):
            r = rec("near", 0, pair, planner, True, kind="near")
            r.update(covering_refused=refused, answer_scene_clearance_m=0.004 if pair else 0.0021,
                     start_clearance_m=0.005, goal_clearance_m=0.006)
            recs.append(r)
    a = analyse_scenes(load_scene_trials([write(tmp_path / "n.jsonl", recs)]), n_boot=50)
    nc = a["near_contact"]
    assert (nc["pairs"], nc["false_refusals"], nc["touching_answers"]) == (2, 1, 0)
    assert nc["false_refusals_by_family"] == {"near": 1}
    assert nc["min_answer_scene_clearance_m"] == 0.0021
    assert "1 of 2 certified pairs" in render_scenes(a)
    # Older lines without the fields still load.
    old = load_scene_trials([write(tmp_path / "o.jsonl", records())])
    assert analyse_scenes(old, n_boot=50)["near_contact"]["false_refusals"] == 0
