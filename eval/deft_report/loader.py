"""Read and validate the trial JSONL of `deft eval` (docs/results-format.md) and merge shards.

Every field of every line is checked (type, range, and what the format implies: certified is a bool on
constrained pairs and null on unconstrained ones, failed checks are empty exactly when the trial succeeds,
success at 5 s implies success at 10 s, …). Errors name the file, the line and the field; the loader
collects them (up to `max_errors` shown) and raises one `ResultsError` listing them. After the lines,
the trials are checked against each other: no (condition, pair, planner) twice, the same seed, task and
certified flag for every planner on a pair, and the same condition-level fields (failure type, k, locked,
ood, distances) on every trial of a condition — across shards too, since condition indices are global.
"""

from __future__ import annotations

import gzip
import json
import math
import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import DEFT_VARIANTS, FAILURE_TYPES, PLANNERS, TASKS

META_SCHEMA = "deft-eval/1"
U64_MAX = (1 << 64) - 1
DURATION_TOL = 1e-6  # s, slack on "duration ≤ max_duration" when cross-checking a success
REGIME_LIMITS = {"fixed": 5.0, "scaled": 10.0}

_CHUNK = 200_000
_DTYPES = {"condition": np.int64, "pair": np.int64, "seed": np.uint64, "planner": np.int8, "task": np.int8,
           "failure_type": np.int8, "k_failed": np.int8, "locked": np.int8, "ood": bool, "mahalanobis": np.float64,
           "knn": np.float64, "certified": np.int8, "success_fixed": bool, "success_scaled": bool,
           "planning_time_s": np.float64, "duration_s": np.float64, "samples": np.int64}

FIELDS = (
    "condition", "pair", "seed", "planner", "task", "failure_type", "k_failed", "locked", "ood",
    "mahalanobis", "knn", "certified", "success_fixed", "success_scaled", "failed_checks_fixed",
    "failed_checks_scaled", "planning_time_s", "duration_s", "samples",
)


class ResultsError(ValueError):
    """The results (or their meta sidecar) do not follow docs/results-format.md."""


class _FieldError(Exception):
    def __init__(self, name: str, message: str):
        super().__init__(message)
        self.name = name
        self.message = message


def _reject_constant(token: str):
    raise ValueError(f"{token} is not allowed (the format needs finite numbers)")


def _describe(v) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "a list"
    if isinstance(v, dict):
        return "an object"
    return repr(v)


def _int(rec: dict, name: str, lo: int, hi: int | None = None) -> int:
    v = rec[name]
    if isinstance(v, bool) or not isinstance(v, int):
        raise _FieldError(name, f"expected an integer, got {_describe(v)}")
    if v < lo or (hi is not None and v > hi):
        rng = f"{lo}..{hi}" if hi is not None else f">= {lo}"
        raise _FieldError(name, f"expected an integer {rng}, got {v}")
    return v


def _float(rec: dict, name: str, *, nullable: bool = False) -> float:
    v = rec[name]
    if v is None and nullable:
        return math.nan
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        kind = "a number or null" if nullable else "a number"
        raise _FieldError(name, f"expected {kind}, got {_describe(v)}")
    v = float(v)
    if not math.isfinite(v) or v < 0:
        raise _FieldError(name, f"expected a finite number >= 0, got {v}")
    return v


def _bool(rec: dict, name: str) -> bool:
    v = rec[name]
    if not isinstance(v, bool):
        raise _FieldError(name, f"expected true or false, got {_describe(v)}")
    return v


def _enum(rec: dict, name: str, allowed: tuple[str, ...]) -> int:
    v = rec[name]
    if not isinstance(v, str) or v not in allowed:
        raise _FieldError(name, f"expected one of {', '.join(allowed)}; got {_describe(v)}")
    return allowed.index(v)


def _checks(rec: dict, name: str) -> list[str]:
    v = rec[name]
    if not isinstance(v, list):
        raise _FieldError(name, f"expected a list of check names, got {_describe(v)}")
    for i, c in enumerate(v):
        if not isinstance(c, str) or not c:
            raise _FieldError(name, f"element {i} must be a non-empty string, got {_describe(c)}")
    if len(set(v)) != len(v):
        raise _FieldError(name, f"lists a check twice: {v}")
    return v


def parse_record(rec) -> tuple:
    """Validate one decoded JSONL line; returns the values in FIELDS order (checks as lists).

    Raises _FieldError naming the first offending field.
    """
    if not isinstance(rec, dict):
        raise _FieldError("(line)", f"expected a JSON object, got {type(rec).__name__}")
    missing = [f for f in FIELDS if f not in rec]
    if missing:
        also = f" (also missing: {', '.join(missing[1:])})" if len(missing) > 1 else ""
        raise _FieldError(missing[0], "missing" + also)
    condition = _int(rec, "condition", 0)
    pair = _int(rec, "pair", 0)
    seed = _int(rec, "seed", 0, U64_MAX)
    planner = _enum(rec, "planner", PLANNERS)
    task = _enum(rec, "task", TASKS)
    ftype = _enum(rec, "failure_type", FAILURE_TYPES)
    k = _int(rec, "k_failed", 1, 7)
    locked = _int(rec, "locked", 0, 7)
    if locked > k:
        raise _FieldError("locked", f"{locked} locked joints but only k_failed = {k} failed joints")
    if locked > 0 and FAILURE_TYPES[ftype] == "velocity":
        raise _FieldError("locked", f"{locked} locked joints on a velocity-only failure (locking is an angle failure)")
    ood = _bool(rec, "ood")
    maha = _float(rec, "mahalanobis")
    knn = _float(rec, "knn")
    cert = rec["certified"]
    if TASKS[task] == "constrained":
        if not isinstance(cert, bool):
            raise _FieldError("certified", f"expected true or false on a constrained pair, got {_describe(cert)}")
        certified = 1 if cert else 0
    else:
        if cert is not None:
            raise _FieldError("certified", f"expected null on an unconstrained pair, got {_describe(cert)}")
        certified = -1
    sf = _bool(rec, "success_fixed")
    ss = _bool(rec, "success_scaled")
    cf = _checks(rec, "failed_checks_fixed")
    cs = _checks(rec, "failed_checks_scaled")
    for regime, ok, checks in (("fixed", sf, cf), ("scaled", ss, cs)):
        if ok and checks:
            raise _FieldError(f"failed_checks_{regime}", f"success_{regime} is true but checks failed: {checks}")
        if not ok and not checks:
            raise _FieldError(f"failed_checks_{regime}", f"success_{regime} is false but no failed check is named")
    if sf and not ss:
        raise _FieldError("success_scaled", "false although success_fixed is true (the same trajectory cannot "
                                            "pass at 5 s and fail at 10 s)")
    extra = sorted(set(cs) - set(cf))
    if extra:
        raise _FieldError("failed_checks_scaled", f"names checks that passed at 5 s: {extra} (only the duration "
                                                  "limit differs between the regimes)")
    ptime = _float(rec, "planning_time_s")
    dur = _float(rec, "duration_s", nullable=True)
    if math.isnan(dur) and (sf or ss):
        raise _FieldError("duration_s", "null (no trajectory) but the trial is marked successful")
    for regime, ok in (("fixed", sf), ("scaled", ss)):
        if ok and dur > REGIME_LIMITS[regime] + DURATION_TOL:
            raise _FieldError("duration_s", f"{dur} s exceeds {REGIME_LIMITS[regime]} s but success_{regime} is true")
    # The cascade draws no DEFT sample where its classical stage answers.
    samples = _int(rec, "samples", 0 if PLANNERS[planner] == "deft_cascade" else 1)
    if PLANNERS[planner] not in DEFT_VARIANTS and samples != 1:
        raise _FieldError("samples", f"expected 1 for planner {PLANNERS[planner]}, got {samples}")
    return (condition, pair, seed, planner, task, ftype, k, locked, ood, maha, knn, certified, sf, ss, cf, cs,
            ptime, dur, samples)


@dataclass
class Trials:
    """All trials, one entry per array index. Codes index PLANNERS, TASKS, FAILURE_TYPES."""

    condition: np.ndarray
    pair: np.ndarray
    seed: np.ndarray
    planner: np.ndarray
    task: np.ndarray
    failure_type: np.ndarray
    k_failed: np.ndarray
    locked: np.ndarray
    ood: np.ndarray
    mahalanobis: np.ndarray
    knn: np.ndarray
    certified: np.ndarray  # -1 null (unconstrained), 0 false, 1 true
    success_fixed: np.ndarray
    success_scaled: np.ndarray
    planning_time_s: np.ndarray
    duration_s: np.ndarray  # NaN where null
    samples: np.ndarray
    file_index: np.ndarray
    line: np.ndarray
    files: list[str]
    failed_checks: dict = field(default_factory=dict)  # (planner, regime) -> Counter of check names
    metas: list[dict] = field(default_factory=list)  # {"path": …, "meta": …} per sidecar found
    warnings: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.condition.size)

    def where(self, i: int) -> str:
        return f"{self.files[int(self.file_index[i])]}:{int(self.line[i])}"

    def planners_present(self) -> list[str]:
        codes = set(np.unique(self.planner).tolist())
        return [p for i, p in enumerate(PLANNERS) if i in codes]


def meta_candidates(path: Path) -> list[Path]:
    """`<results>.meta.json` read both as R.jsonl.meta.json and (for R.jsonl) R.meta.json; for a
    gzipped R.jsonl.gz, as R.jsonl.meta.json too."""
    if path.suffix == ".gz":
        path = path.with_suffix("")
    cands = [Path(str(path) + ".meta.json")]
    if path.suffix == ".jsonl":
        cands.append(path.with_suffix(".meta.json"))
    return cands


def _lines(path: Path):
    """(line number, text) of a results file; a file that cannot be read (a truncated gzip, bad
    UTF-8) is a ResultsError naming it."""
    try:
        with _open_text(path) as fh:
            yield from enumerate(fh, start=1)
    except (OSError, EOFError, UnicodeDecodeError) as e:
        raise ResultsError(f"{path}: cannot read: {e}") from e


def _open_text(path: Path):
    """A results file, plain or gzipped (`.gz`: committed runs are stored compressed)."""
    if path.suffix == ".gz":
        return gzip.open(path, "rt", encoding="utf-8")
    return open(path, encoding="utf-8")


def _check_meta(meta, where: str) -> list[str]:
    if not isinstance(meta, dict):
        raise ResultsError(f"{where}: expected a JSON object")
    if meta.get("schema") != META_SCHEMA:
        raise ResultsError(f"{where}: field 'schema': expected {META_SCHEMA!r}, got {meta.get('schema')!r}")
    warnings = []
    spec = {"conditions": int, "pairs": int, "seed": int, "model": str, "planners": list, "thresholds": dict,
            "infeasible_constrained_conditions": int, "magnitudes": str, "git_commit": str}
    for key, typ in spec.items():
        if key not in meta:
            warnings.append(f"{where}: field '{key}' missing")
            continue
        v = meta[key]
        if typ is int and (isinstance(v, bool) or not isinstance(v, int) or v < 0):
            raise ResultsError(f"{where}: field '{key}': expected an integer >= 0, got {v!r}")
        if typ is not int and not isinstance(v, typ):
            raise ResultsError(f"{where}: field '{key}': expected {typ.__name__}, got {v!r}")
    th = meta.get("thresholds")
    if isinstance(th, dict):
        for key in ("mahalanobis", "knn"):
            v = th.get(key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ResultsError(f"{where}: field 'thresholds.{key}': expected a finite number >= 0, got {v!r}")
    pl = meta.get("planners")
    if isinstance(pl, list):
        for p in pl:
            if p not in PLANNERS:
                raise ResultsError(f"{where}: field 'planners': unknown planner {p!r} (known: {', '.join(PLANNERS)})")
    return warnings


def load_meta(path: Path) -> tuple[dict | None, Path | None, list[str]]:
    for cand in meta_candidates(path):
        if cand.is_file():
            try:
                meta = json.loads(cand.read_text(), parse_constant=_reject_constant)
            except (ValueError, OSError) as e:
                raise ResultsError(f"{cand}: not valid JSON: {e}") from e
            return meta, cand, _check_meta(meta, str(cand))
    names = " or ".join(str(c) for c in meta_candidates(path))
    return None, None, [f"{path}: no meta sidecar ({names}); run parameters unknown"]


def load_trials(paths, *, max_errors: int = 20) -> Trials:
    """Read one or more JSONL files (shards) into one validated `Trials`."""
    paths = [Path(p) for p in paths]
    if not paths:
        raise ResultsError("no results file given")
    scalar = [f for f in FIELDS if not f.startswith("failed_checks_")]
    pos = [FIELDS.index(f) for f in scalar]
    i_planner, i_cf, i_cs = (FIELDS.index(f) for f in ("planner", "failed_checks_fixed", "failed_checks_scaled"))
    cols: list[list] = [[] for _ in scalar]
    chunks: list[list[np.ndarray]] = [[] for _ in scalar]
    prov: list[list] = [[], []]  # file index, line number
    prov_chunks: list[list[np.ndarray]] = [[], []]
    checks: dict = {}
    errors: list[str] = []
    n_errors = 0
    unknown: dict[str, tuple[int, str]] = {}
    metas, warnings = [], []

    def flush():  # convert the Python lists to arrays every CHUNK lines: bounded memory at paper scale
        for col, dst, name in zip(cols, chunks, scalar, strict=True):
            if col:
                dst.append(np.asarray(col, dtype=_DTYPES[name]))
                col.clear()
        for col, dst, dt in zip(prov, prov_chunks, (np.int32, np.int64), strict=True):
            if col:
                dst.append(np.asarray(col, dtype=dt))
                col.clear()

    for fi, path in enumerate(paths):
        if not path.is_file():
            raise ResultsError(f"{path}: no such results file")
        meta, meta_path, meta_warn = load_meta(path)
        warnings += meta_warn
        if meta is not None:
            metas.append({"path": str(meta_path), "meta": meta})
        for ln, text in _lines(path):
            if not text.strip():
                continue
            try:
                rec = json.loads(text, parse_constant=_reject_constant)
            except ValueError as e:
                n_errors += 1
                if len(errors) < max_errors:
                    errors.append(f"{path}:{ln}: not valid JSON: {e}")
                continue
            try:
                vals = parse_record(rec)
            except _FieldError as e:
                n_errors += 1
                if len(errors) < max_errors:
                    errors.append(f"{path}:{ln}: field '{e.name}': {e.message}")
                continue
            if len(rec) != len(FIELDS):
                for key in rec.keys() - set(FIELDS):
                    cnt, first = unknown.get(key, (0, f"{path}:{ln}"))
                    unknown[key] = (cnt + 1, first)
            if n_errors:
                continue  # the load fails anyway; only keep looking for errors
            for col, j in zip(cols, pos, strict=True):
                col.append(vals[j])
            prov[0].append(fi)
            prov[1].append(ln)
            for regime, lst in (("fixed", vals[i_cf]), ("scaled", vals[i_cs])):
                if lst:
                    key = (PLANNERS[vals[i_planner]], regime)
                    counter = checks.get(key)
                    if counter is None:
                        counter = checks[key] = Counter()
                    counter.update(lst)
            if len(prov[1]) >= _CHUNK:
                flush()
    if n_errors:
        more = f"\n  … and {n_errors - len(errors)} more" if n_errors > len(errors) else ""
        raise ResultsError(f"{n_errors} invalid trial line(s) (docs/results-format.md):\n  "
                           + "\n  ".join(errors) + more)
    flush()
    if not prov_chunks[1]:
        raise ResultsError(f"no trials in {', '.join(str(p) for p in paths)}")
    for key, (cnt, first) in sorted(unknown.items()):
        warnings.append(f"field '{key}' is not in the format; ignored on {cnt} line(s) (first at {first})")
    arrays = {name: np.concatenate(ch) for name, ch in zip(scalar, chunks, strict=True)}
    t = Trials(**arrays, file_index=np.concatenate(prov_chunks[0]), line=np.concatenate(prov_chunks[1]),
               files=[str(p) for p in paths], failed_checks=checks, metas=metas, warnings=warnings)
    _cross_check(t, max_errors)
    t.warnings += _consistency_warnings(t)
    return t


def _group_mismatch(t: Trials, keys: list[np.ndarray], values: np.ndarray, *, close: bool = False):
    """First pair of trial indices that share `keys` but differ in `values`, or None."""
    order = np.lexsort(tuple(reversed(keys)))
    sk = [k[order] for k in keys]
    new_group = np.zeros(order.size, dtype=bool)
    new_group[0] = True
    for k in sk:
        new_group[1:] |= k[1:] != k[:-1]
    group_start = np.maximum.accumulate(np.where(new_group, np.arange(order.size), 0))
    v = values[order]
    first = v[group_start]
    if close:
        bad = ~np.isclose(v, first, rtol=1e-9, atol=1e-12)
    else:
        bad = v != first
    if not np.any(bad):
        return None
    i = int(np.flatnonzero(bad)[0])
    return int(order[group_start[i]]), int(order[i])


def _cross_check(t: Trials, max_errors: int) -> None:
    errors = []
    # duplicates: the same (condition, pair, planner) twice
    order = np.lexsort((t.planner, t.pair, t.condition))
    c, p, pl = t.condition[order], t.pair[order], t.planner[order]
    dup = np.flatnonzero((c[1:] == c[:-1]) & (p[1:] == p[:-1]) & (pl[1:] == pl[:-1]))
    for j in dup[:max_errors]:
        a, b = int(order[j]), int(order[j + 1])
        errors.append(f"{t.where(a)} and {t.where(b)}: condition {int(t.condition[a])}, pair {int(t.pair[a])}, "
                      f"planner {PLANNERS[int(t.planner[a])]} appears twice (shards overlap?)")
    pair_fields = [("seed", t.seed, False), ("task", t.task, False), ("certified", t.certified, False)]
    for name, values, close in pair_fields:
        hit = _group_mismatch(t, [t.condition, t.pair], values, close=close)
        if hit:
            a, b = hit
            errors.append(f"{t.where(a)} and {t.where(b)}: field '{name}' differs between planners on condition "
                          f"{int(t.condition[a])}, pair {int(t.pair[a])} ({_show(t, name, a)} vs {_show(t, name, b)}); "
                          "a pair is the same problem for every planner")
    cond_fields = [("failure_type", t.failure_type, False), ("k_failed", t.k_failed, False),
                   ("locked", t.locked, False), ("ood", t.ood, False), ("mahalanobis", t.mahalanobis, True),
                   ("knn", t.knn, True)]
    for name, values, close in cond_fields:
        hit = _group_mismatch(t, [t.condition], values, close=close)
        if hit:
            a, b = hit
            errors.append(f"{t.where(a)} and {t.where(b)}: field '{name}' differs within condition "
                          f"{int(t.condition[a])} ({_show(t, name, a)} vs {_show(t, name, b)}); condition-level fields "
                          "must agree on all its trials (shards from different runs?)")
    if errors:
        extra = f"\n  … and {len(dup) - max_errors} more duplicates" if len(dup) > max_errors else ""
        raise ResultsError("inconsistent trials:\n  " + "\n  ".join(errors) + extra)


def _show(t: Trials, name: str, i: int) -> str:
    v = getattr(t, name)[i]
    if name == "task":
        return TASKS[int(v)]
    if name == "failure_type":
        return FAILURE_TYPES[int(v)]
    if name == "certified":
        return {-1: "null", 0: "false", 1: "true"}[int(v)]
    if name == "ood":
        return "true" if v else "false"
    return str(v.item() if hasattr(v, "item") else v)


def _consistency_warnings(t: Trials) -> list[str]:
    """Things that are legal but worth a reader's attention: missing trials, meta disagreements."""
    out = []
    present = t.planners_present()
    # every planner should have run on every (condition, pair) seen
    n_pairs = np.unique(np.stack([t.condition, t.pair], axis=1), axis=0).shape[0]
    for p in present:
        n = int(np.sum(t.planner == PLANNERS.index(p)))
        if n != n_pairs:
            out.append(f"planner {p} has {n} trials but {n_pairs} (condition, pair) problems were seen; "
                       "comparisons use the conditions each pair of planners shares")
    # meta sidecars: planners listed vs present, agreement of run parameters, OOD flags vs thresholds
    for m in t.metas:
        listed = m["meta"].get("planners")
        if isinstance(listed, list):
            missing = sorted(set(listed) - set(present))
            if missing:
                out.append(f"{m['path']} lists planners without trials: {', '.join(missing)}")
    if len(t.metas) > 1:
        for key in ("seed", "pairs", "model", "git_commit"):
            vals = {json.dumps(m["meta"].get(key)) for m in t.metas}
            if len(vals) > 1:
                out.append(f"meta sidecars disagree on '{key}': {', '.join(sorted(vals))} (merging different runs?)")
    for m in t.metas:
        th = m["meta"].get("thresholds")
        if isinstance(th, dict) and th.get("mahalanobis", 0) > 0 and th.get("knn", 0) > 0:
            expect = (t.mahalanobis > th["mahalanobis"]) | (t.knn > th["knn"])
            mine = t.file_index == t.files.index(_results_of(m["path"], t.files))
            bad = np.unique(t.condition[mine & (expect != t.ood)])
            if bad.size:
                out.append(f"{bad.size} condition(s) have an ood flag that disagrees with the thresholds in "
                           f"{m['path']} (first: condition {int(bad[0])})")
    return out


def _results_of(meta_path: str, files: list[str]) -> str:
    for f in files:
        if str(meta_path) in {str(c) for c in meta_candidates(Path(f))}:
            return f
    return files[0]


def describe_inputs(t: Trials) -> list[dict]:
    out = []
    for fi, f in enumerate(t.files):
        n = int(np.sum(t.file_index == fi))
        entry = {"path": f, "trials": n, "bytes": os.path.getsize(f)}
        for m in t.metas:
            if _results_of(m["path"], t.files) == f:
                entry["meta_path"] = m["path"]
                entry["meta"] = m["meta"]
        out.append(entry)
    return out
