"""The report's links to `deft eval views` pages: per row and planner, relative to report.md, only views
of trials that reproduced; a bad index refused by field."""

import json
from pathlib import Path

import pytest

from conftest import base_record, write_lines
from deft_report.cli import main
from deft_report.paper import ROWS
from deft_report.views import ViewsError, load_views, row_views


def entry(condition, pair, task="unconstrained", failure_type="angle", ood=False, planner="deft_service",
          reproduced=True, file=True):
    return {"planner": planner, "condition": condition, "pair": pair, "seed": 1, "task": task,
            "failure_type": failure_type, "k_failed": 1, "ood": ood, "failed_checks": ["floor"],
            "reproduced": reproduced, "mismatches": [] if reproduced else ["duration_s: …"],
            "file": f"{planner}-c{condition}-p{pair}.html" if file and reproduced else None}


def write_views(directory: Path, entries, **over) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    for e in entries:
        if e["file"]:
            (directory / e["file"]).write_text("<html></html>")
    index = {"schema": "deft-views/1", "regime": "scaled", "seconds": 10.0, "planners": ["deft_service"],
             "views": entries}
    index.update(over)
    (directory / "views.json").write_text(json.dumps(index))
    return directory


ENTRIES = [entry(0, 0), entry(0, 2), entry(1, 0), entry(2, 1, task="constrained", failure_type="velocity"),
           entry(3, 0, ood=True, failure_type="both"), entry(4, 0, reproduced=False)]


def test_each_row_links_its_own_failing_trials(tmp_path):
    d = write_views(tmp_path / "views", ENTRIES)
    rows = {r["row"]: r for r in row_views(load_views(d), d, tmp_path / "report", per_row=2)}
    assert set(rows) == {r.key for r in ROWS}
    hrefs = {k: [a["href"] for a in r["links"]] for k, r in rows.items()}
    # One per condition first: c0 p0, then c1 p0 (not c0 p2).
    assert hrefs["angle"] == ["../views/deft_service-c0-p0.html", "../views/deft_service-c1-p0.html"]
    assert hrefs["velocity"] == ["../views/deft_service-c2-p1.html"]
    assert hrefs["constrained"] == ["../views/deft_service-c2-p1.html"]
    assert hrefs["out_of_domain"] == ["../views/deft_service-c3-p0.html"]
    assert len(hrefs["all"]) == 2
    # The trial that did not reproduce is counted where it belongs, never linked.
    assert rows["angle"]["not_reproduced"] == 1 and rows["velocity"]["not_reproduced"] == 0
    assert not any("c4-p0" in h for hs in hrefs.values() for h in hs)
    wide = {r["row"]: r for r in row_views(load_views(d), d, tmp_path / "report", per_row=5)}
    assert [a["text"] for a in wide["angle"]["links"]] == ["c0 p0", "c1 p0", "c3 p0", "c0 p2"]  # both counts as angle


def test_report_md_links_resolve_from_the_report(tmp_path):
    d = write_views(tmp_path / "views", ENTRIES)
    results = write_lines(tmp_path / "r.jsonl", [
        base_record(condition=c, pair=p, planner=pl, seed=100 * c + p)
        for c in range(3) for p in range(2) for pl in ("deft", "deft_service", "baseline")])
    out = tmp_path / "report"
    assert main(["--results", str(results), "--out", str(out), "--no-plots", "--bootstrap", "200",
                 "--views", str(d), "--views-per-row", "1"]) == 0
    md = (out / "report.md").read_text()
    section = md.split("## Failing trials, viewed", 1)[1].split("\n## ", 1)[0]
    lines = [x for x in section.splitlines() if x.startswith("- **")]
    assert len(lines) == len(ROWS)
    assert "- **angle failure**, `deft_service`: failing trials: [c0 p0](../views/deft_service-c0-p0.html" in section
    assert "(1 did not reproduce)" in section
    for href in __import__("re").findall(r"\]\(([^ )]+)", section):
        assert (out / href).resolve().is_file(), href
    report = json.loads((out / "report.json").read_text())
    assert {r["row"] for r in report["views"]} == {r.key for r in ROWS}
    # Without --views no such section.
    assert main(["--results", str(results), "--out", str(tmp_path / "plain"), "--no-plots", "--bootstrap",
                 "200"]) == 0
    assert "Failing trials, viewed" not in (tmp_path / "plain" / "report.md").read_text()


@pytest.mark.parametrize("mutate, field", [
    (lambda i: i.update(schema="deft-views/0"), "'schema'"),
    (lambda i: i.update(regime="slow"), "'regime'"),
    (lambda i: i["views"][0].update(planner="rrt"), "views[0].planner"),
    (lambda i: i["views"][0].update(ood="no"), "views[0].ood"),
    (lambda i: i["views"][0].update(condition=True), "views[0].condition"),
    (lambda i: i["views"][0].pop("task"), "views[0].task"),
    (lambda i: i["views"][0].update(file="../x.html"), "views[0].file"),
    (lambda i: i["views"][0].update(file="absent.html"), "views[0].file"),
    (lambda i: i["views"][0].update(reproduced=False), "views[0].file"),
])
def test_a_bad_index_is_refused_by_field(tmp_path, mutate, field, capsys):
    d = write_views(tmp_path / "views", [entry(0, 0)])
    index = json.loads((d / "views.json").read_text())
    mutate(index)
    (d / "views.json").write_text(json.dumps(index))
    with pytest.raises(ViewsError, match=field.replace("[", r"\[").replace("]", r"\]")):
        load_views(d)
    results = write_lines(tmp_path / "r.jsonl", [base_record()])
    assert main(["--results", str(results), "--out", str(tmp_path / "o"), "--no-plots", "--views", str(d)]) == 2
    assert "views" in capsys.readouterr().err


def test_missing_index_and_bad_per_row(tmp_path):
    with pytest.raises(ViewsError, match="cannot read"):
        load_views(tmp_path)
    d = write_views(tmp_path / "views", [entry(0, 0)])
    with pytest.raises(ViewsError, match="views-per-row"):
        row_views(load_views(d), d, tmp_path, per_row=0)
