"""Links from report.md's rows to 3D views of failing trials.

`deft eval views --results R --out DIR` plans a chosen planner's failing trials again from their seeds,
checks each against its results line and writes one self-contained HTML view per trial that reproduced,
plus the index DIR/views.json (schema `deft-views/1`). With `--views DIR` (`make report VIEWS=DIR`) the
report reads that index and writes, per row of Table I, a line "failing trials of P at S s: view · view …"
whose links are relative to report.md; trials that did not reproduce are counted, never linked.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from . import FAILURE_TYPES, PLANNERS, REGIME_SECONDS, TASKS
from .paper import ROWS

VIEWS_SCHEMA = "deft-views/1"
DEFAULT_PER_ROW = 3


class ViewsError(ValueError):
    """views.json does not say what `deft eval views` writes; the message names the field."""


def _field(entry: dict, key: str, kind, where: str):
    if key not in entry:
        raise ViewsError(f"{where}.{key}: missing")
    v = entry[key]
    if kind is int and isinstance(v, bool) or not isinstance(v, kind):
        raise ViewsError(f"{where}.{key}: expected {getattr(kind, '__name__', kind)}, got {v!r}")
    return v


def load_views(directory: Path) -> dict:
    """The index of a views folder, checked; each linked file must be in the folder."""
    path = Path(directory) / "views.json"
    try:
        index = json.loads(path.read_text())
    except OSError as e:
        raise ViewsError(f"{path}: cannot read ({e.strerror or e})") from e
    except json.JSONDecodeError as e:
        raise ViewsError(f"{path}: not JSON ({e})") from e
    if not isinstance(index, dict):
        raise ViewsError(f"{path}: expected an object")
    if index.get("schema") != VIEWS_SCHEMA:
        raise ViewsError(f"{path}: field 'schema': expected {VIEWS_SCHEMA!r}, got {index.get('schema')!r}")
    regime = index.get("regime")
    if regime not in REGIME_SECONDS:
        raise ViewsError(f"{path}: field 'regime': expected one of {sorted(REGIME_SECONDS)}, got {regime!r}")
    views = _field(index, "views", list, str(path))
    for i, e in enumerate(views):
        where = f"{path}: views[{i}]"
        if not isinstance(e, dict):
            raise ViewsError(f"{where}: expected an object")
        for key, choices in (("planner", PLANNERS), ("task", TASKS), ("failure_type", FAILURE_TYPES)):
            if _field(e, key, str, where) not in choices:
                raise ViewsError(f"{where}.{key}: {e[key]!r} is not one of {', '.join(choices)}")
        _field(e, "condition", int, where)
        _field(e, "pair", int, where)
        _field(e, "ood", bool, where)
        _field(e, "reproduced", bool, where)
        f = e.get("file")
        if f is not None:
            if not isinstance(f, str) or "/" in f or "\\" in f or f.startswith("."):
                raise ViewsError(f"{where}.file: {f!r} is not a file name in the folder")
            if not (Path(directory) / f).is_file():
                raise ViewsError(f"{where}.file: {f} is not in {directory}")
            if not e["reproduced"]:
                raise ViewsError(f"{where}.file: a view of a trial that did not reproduce")
    return index


def _cells(entries: list[dict]) -> SimpleNamespace:
    """The entries as the arrays a row's predicate reads (failure_type, task, ood codes)."""
    return SimpleNamespace(
        failure_type=np.array([FAILURE_TYPES.index(e["failure_type"]) for e in entries], dtype=np.int8),
        task=np.array([TASKS.index(e["task"]) for e in entries], dtype=np.int8),
        ood=np.array([e["ood"] for e in entries], dtype=bool),
    )


def _spread(entries: list[dict], n: int) -> list[dict]:
    """Up to `n` entries, one per condition first, in index order."""
    seen, first, rest = set(), [], []
    for e in entries:
        (rest if e["condition"] in seen else first).append(e)
        seen.add(e["condition"])
    return (first + rest)[:n]


def row_views(index: dict, directory: Path, out_dir: Path, per_row: int = DEFAULT_PER_ROW) -> list[dict]:
    """Per row of Table I and planner of the index: up to `per_row` linked views of failing trials
    (links relative to `out_dir`, where report.md goes), and the trials of the row that did not
    reproduce."""
    if per_row < 1:
        raise ViewsError(f"views-per-row: must be at least 1, got {per_row}")
    entries = index["views"]
    planners = [p for p in PLANNERS if any(e["planner"] == p for e in entries)]
    out = []
    for row in ROWS:
        mask = row.predicate(_cells(entries)) if entries else np.zeros(0, dtype=bool)
        for p in planners:
            mine = [e for e, m in zip(entries, mask, strict=True) if m and e["planner"] == p]
            linked = _spread([e for e in mine if e.get("file")], per_row)
            links = [{"text": f"c{e['condition']} p{e['pair']}",
                      "href": Path(os.path.relpath(Path(directory) / e["file"], out_dir)).as_posix(),
                      "checks": list(e.get("failed_checks", []))} for e in linked]
            out.append({"row": row.key, "label": row.label, "planner": p, "links": links,
                        "not_reproduced": sum(1 for e in mine if not e["reproduced"])})
    return out


def views_section(index: dict, rows: list[dict]) -> list[str]:
    """report.md's lines: one per row and planner."""
    seconds = REGIME_SECONDS[index["regime"]]
    out = ["", "## Failing trials, viewed", "",
           f"3D views of failing trials (invalid at {seconds:g} s), planned again from their seeds by "
           "`deft eval views` and checked against their results lines; each page shows the arm, the path "
           "and the failed checks where they happened. Trials that did not reproduce are counted, not drawn.",
           ""]
    for r in rows:
        links = " · ".join(f"[{a['text']}]({a['href']} \"{', '.join(a['checks'])}\")" for a in r["links"])
        line = f"- **{r['label']}**, `{r['planner']}`: failing trials: {links or 'none viewed'}"
        if r["not_reproduced"]:
            line += f" ({r['not_reproduced']} did not reproduce)"
        out.append(line)
    return out
