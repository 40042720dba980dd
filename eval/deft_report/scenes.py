"""Report of a scene benchmark run (`deft eval --scenes`): per family and planner success at 5 s
and 10 s (scene-clustered bootstrap intervals), execution duration and planning latency, the same per pair
kind, DEFT-only wins (pairs `deft` or `deft_guided` solves and `classical_service` does not), guided against
unguided pair by pair, and the cascade's share of the certified pairs against the 99 % target.

`python -m deft_report.scenes --results R.jsonl[.gz] --out DIR` writes report.md and report.json.
"""

from __future__ import annotations

import argparse
import gzip
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .stats import DEFAULT_BOOTSTRAP, bootstrap_rate

FAMILIES = ("table", "shelf", "bins", "cage", "wall", "near")
PLANNERS = ("deft", "deft_guided", "classical_service", "deft_cascade")
KINDS = ("free", "hard", "level", "near")
TASKS = ("unconstrained", "constrained")
FAILURE_TYPES = ("angle", "velocity", "both")
ANSWERED_BY = ("deft", "rrt_connect", "cartesian")
DEFT_PLANNERS = ("deft", "deft_guided")
CASCADE_TARGET = 0.99
MAX_LISTED = 20


class SceneResultsError(ValueError):
    """A results file that breaks the scene format; the message names the file, line and field."""


@dataclass(frozen=True)
class SceneTrial:
    family: str
    scene: int
    pair: int
    seed: int
    kind: str
    planner: str
    task: str
    success_fixed: bool
    success_scaled: bool
    planning_time_s: float
    duration_s: float | None
    samples: int
    answered_by: str
    # Absent from older runs: the covering spheres alone would refuse an endpoint (a false
    # refusal of the check before it), and the audit's smallest real-surface scene distance of a valid answer.
    covering_refused: bool = False
    answer_scene_clearance_m: float | None = None

    @property
    def key(self) -> tuple[str, int, int]:
        return (self.family, self.scene, self.pair)


def _field(rec: dict, name: str, kind):
    if name not in rec:
        raise KeyError(f"field '{name}': missing")
    v = rec[name]
    if kind is bool:
        if not isinstance(v, bool):
            raise KeyError(f"field '{name}': expected true/false, got {v!r}")
    elif kind is int:
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise KeyError(f"field '{name}': expected an integer >= 0, got {v!r}")
    elif kind is float:
        if v is None:
            return None
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise KeyError(f"field '{name}': expected a finite number >= 0, got {v!r}")
        v = float(v)
    elif isinstance(kind, tuple):
        if v not in kind:
            raise KeyError(f"field '{name}': {v!r} is not one of {', '.join(kind)}")
    return v


def parse_scene_record(rec) -> SceneTrial:
    """One line of a scene run (the Rust `SceneTrial`), checked; KeyError names the field."""
    if not isinstance(rec, dict):
        raise KeyError("the line is not a JSON object")
    t = SceneTrial(
        family=_field(rec, "family", FAMILIES), scene=_field(rec, "scene", int), pair=_field(rec, "pair", int),
        seed=_field(rec, "seed", int), kind=_field(rec, "kind", KINDS), planner=_field(rec, "planner", PLANNERS),
        task=_field(rec, "task", TASKS), success_fixed=_field(rec, "success_fixed", bool),
        success_scaled=_field(rec, "success_scaled", bool), planning_time_s=_field(rec, "planning_time_s", float),
        duration_s=_field(rec, "duration_s", float), samples=_field(rec, "samples", int),
        answered_by=_field(rec, "answered_by", ANSWERED_BY),
        covering_refused=bool(rec.get("covering_refused", False)),
        answer_scene_clearance_m=rec.get("answer_scene_clearance_m"))
    _field(rec, "failure_type", FAILURE_TYPES)
    if t.planning_time_s is None:
        raise KeyError("field 'planning_time_s': null")
    if (t.kind == "level") != (t.task == "constrained"):
        raise KeyError(f"field 'task': {t.task} on a {t.kind} pair")
    if t.success_fixed and not t.success_scaled:
        raise KeyError("field 'success_scaled': false although success_fixed is true")
    if t.success_scaled and t.duration_s is None:
        raise KeyError("field 'duration_s': null but the trial is marked successful")
    for ok, limit, name in ((t.success_fixed, 5.0, "success_fixed"), (t.success_scaled, 10.0, "success_scaled")):
        if ok and t.duration_s > limit + 1e-6:
            raise KeyError(f"field 'duration_s': {t.duration_s} s but {name}")
    return t


def _open(path: Path):
    return gzip.open(path, "rt") if path.suffix == ".gz" else open(path)


def load_scene_trials(paths) -> list[SceneTrial]:
    """Every line of the files, checked; a (family, scene, pair, planner) twice is an error."""
    out, seen = [], {}
    for p in map(Path, paths):
        with _open(p) as fh:
            for n, line in enumerate(fh, 1):
                if not line.strip():
                    continue
                where = f"{p}:{n}"
                try:
                    t = parse_scene_record(json.loads(line))
                except json.JSONDecodeError as e:
                    raise SceneResultsError(f"{where}: not JSON: {e}") from None
                except KeyError as e:
                    raise SceneResultsError(f"{where}: {e.args[0]}") from None
                k = (*t.key, t.planner)
                if k in seen:
                    raise SceneResultsError(f"{where}: {k} already at {seen[k]}")
                seen[k] = where
                out.append(t)
    if not out:
        raise SceneResultsError("no trials in " + ", ".join(map(str, paths)))
    return out


def _median(v):
    return float(np.median(v)) if len(v) else None


def _p95(v):
    return float(np.percentile(v, 95)) if len(v) else None


def _cell(trials: list[SceneTrial], rng, n_boot: int) -> dict:
    """Success at 5 s and 10 s (scenes as clusters), durations of the 10 s successes, latencies."""
    scenes = sorted({(t.family, t.scene) for t in trials})
    idx = {s: i for i, s in enumerate(scenes)}
    n = np.zeros(len(scenes))
    s5, s10 = np.zeros(len(scenes)), np.zeros(len(scenes))
    for t in trials:
        i = idx[(t.family, t.scene)]
        n[i] += 1
        s5[i] += t.success_fixed
        s10[i] += t.success_scaled
    out = {"pairs": len(trials)}
    for name, s in (("fixed", s5), ("scaled", s10)):
        r = bootstrap_rate(s, n, rng=rng, n_boot=n_boot)
        out[name] = {"rate": r.estimate, "ci_low": r.low, "ci_high": r.high, "successes": int(s.sum())}
    d = [t.duration_s for t in trials if t.success_scaled]
    lat = [t.planning_time_s for t in trials]
    out["duration_median_s"] = _median(d)
    out["latency_median_s"] = _median(lat)
    out["latency_p95_s"] = _p95(lat)
    return out


def _by_pair(trials):
    m: dict[tuple, dict[str, SceneTrial]] = {}
    for t in trials:
        m.setdefault(t.key, {})[t.planner] = t
    return m


def deft_only_wins(trials: list[SceneTrial]) -> dict:
    """Pairs a DEFT planner solves and classical_service does not, per regime and family (both run)."""
    pairs = _by_pair(trials)
    out = {}
    for regime in ("fixed", "scaled"):
        ok = (lambda t: t.success_fixed) if regime == "fixed" else (lambda t: t.success_scaled)
        per = {}
        for planner in DEFT_PLANNERS:
            both = [p for p in pairs.values() if planner in p and "classical_service" in p]
            wins = [p[planner] for p in both if ok(p[planner]) and not ok(p["classical_service"])]
            losses = [p[planner] for p in both if ok(p["classical_service"]) and not ok(p[planner])]
            fam = {f: sum(1 for w in wins if w.family == f) for f in FAMILIES}
            per[planner] = {"pairs": len(both), "wins": len(wins), "losses": len(losses),
                            "wins_by_family": {f: c for f, c in fam.items() if c},
                            "listed": [list(w.key) for w in wins[:MAX_LISTED]]}
        out[regime] = per
    return out


def guided_vs_unguided(trials: list[SceneTrial]) -> dict | None:
    """Pair by pair at 10 s: solved by deft_guided only, by deft only, by both, by neither."""
    pairs = [p for p in _by_pair(trials).values() if "deft" in p and "deft_guided" in p]
    if not pairs:
        return None
    g = [p["deft_guided"].success_scaled for p in pairs]
    u = [p["deft"].success_scaled for p in pairs]
    gu = list(zip(g, u, strict=True))
    return {"pairs": len(pairs), "guided_only": sum(a and not b for a, b in gu),
            "unguided_only": sum(b and not a for a, b in gu), "both": sum(a and b for a, b in gu),
            "neither": sum(not a and not b for a, b in gu)}


def cascade_summary(trials: list[SceneTrial]) -> dict | None:
    c = [t for t in trials if t.planner == "deft_cascade"]
    if not c:
        return None
    solved = sum(t.success_scaled for t in c)
    rate = solved / len(c)
    by_deft = sum(1 for t in c if t.success_scaled and t.answered_by == "deft")
    return {"pairs": len(c), "solved_scaled": solved, "rate_scaled": rate, "target": CASCADE_TARGET,
            "meets_target": rate >= CASCADE_TARGET, "answered_by_deft": by_deft,
            "unsolved": [list(t.key) for t in c if not t.success_scaled][:MAX_LISTED]}


def analyse_scenes(trials: list[SceneTrial], *, n_boot: int = DEFAULT_BOOTSTRAP, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    present = [p for p in PLANNERS if any(t.planner == p for t in trials)]
    families = [f for f in FAMILIES if any(t.family == f for t in trials)]
    kinds = [k for k in KINDS if any(t.kind == k for t in trials)]

    def table(group_of, groups):
        return {g: {p: _cell(sel, rng, n_boot) for p in present
                    if (sel := [t for t in trials if t.planner == p and group_of(t) == g])}
                for g in groups}

    fam = table(lambda t: t.family, families)
    fam["all"] = {p: _cell([t for t in trials if t.planner == p], rng, n_boot) for p in present}
    return {
        "counts": {"trials": len(trials), "pairs": len(_by_pair(trials)),
                   "scenes": len({(t.family, t.scene) for t in trials}), "families": families,
                   "planners": present},
        "by_family": fam,
        "by_kind": table(lambda t: t.kind, kinds),
        "deft_only_wins": deft_only_wins(trials) if "classical_service" in present else None,
        "guided_vs_unguided": guided_vs_unguided(trials),
        "cascade": cascade_summary(trials),
        "near_contact": near_contact_summary(trials),
    }


def near_contact_summary(trials: list[SceneTrial]) -> dict:
    """Pairs the covering spheres alone would refuse (false refusals), per family, and valid
    answers whose real surface touches the scene (the audit)."""
    pairs = _by_pair(trials)
    refused = {k for k, ts in pairs.items() if any(t.covering_refused for t in ts.values())}
    cl = [t.answer_scene_clearance_m for t in trials if t.answer_scene_clearance_m is not None]
    return {
        "pairs": len(pairs),
        "false_refusals": len(refused),
        "false_refusals_by_family": {f: sum(1 for k in refused if k[0] == f) for f in FAMILIES
                                     if any(k[0] == f for k in pairs)},
        "audited_answers": len(cl),
        "touching_answers": sum(1 for c in cl if c < 0),
        "min_answer_scene_clearance_m": min(cl) if cl else None,
    }


def _pct(c: dict, regime: str) -> str:
    r = c[regime]
    return f"{100 * r['rate']:.1f} % [{100 * r['ci_low']:.1f}, {100 * r['ci_high']:.1f}]"


def _s(v, digits=2) -> str:
    return "–" if v is None else f"{v:.{digits}f}"


def render_scenes(a: dict, meta: dict | None = None) -> str:
    lines = ["# Scene benchmark", ""]
    c = a["counts"]
    lines.append(f"{c['trials']} trials: {c['pairs']} certified pairs in {c['scenes']} scenes of "
                 f"{len(c['families'])} families ({', '.join(c['families'])}); planners {', '.join(c['planners'])}.")
    if meta:
        lines.append(f"Seed {meta.get('seed')}, {meta.get('scenes_per_family')} scenes × "
                     f"{meta.get('pairs_per_scene')} pairs per family, best of {meta.get('best_of')}, "
                     f"guide scale {meta.get('guide_scale')}, commit `{meta.get('git_commit')}`.")
    lines += ["", "Success = valid in the scene (THE validator, `scene_collision` included) within 5 s / 10 s; "
              "95 % intervals by bootstrap over scenes. Duration: median execution time of the trajectories valid "
              "at 10 s. Latency: planning time per request (median, p95).", ""]
    for title, tab in (("Per family", a["by_family"]), ("Per pair kind", a["by_kind"])):
        lines += [f"## {title}", "",
                  "| group | planner | pairs | success 5 s | success 10 s | duration (s) | latency median / p95 (s) |",
                  "|---|---|---:|---:|---:|---:|---:|"]
        for g, cells in tab.items():
            for p, cell in cells.items():
                lines.append(f"| {g} | {p} | {cell['pairs']} | {_pct(cell, 'fixed')} | {_pct(cell, 'scaled')} | "
                             f"{_s(cell['duration_median_s'])} | {_s(cell['latency_median_s'], 3)} / "
                             f"{_s(cell['latency_p95_s'], 3)} |")
        lines.append("")
    w = a["deft_only_wins"]
    if w:
        lines += ["## DEFT-only wins", "", "Pairs a DEFT planner solves and `classical_service` does not (wins), and "
                  "the reverse (losses).", "", "| planner | regime | pairs | wins | losses | wins by family |",
                  "|---|---|---:|---:|---:|---|"]
        for regime in ("fixed", "scaled"):
            for p, r in w[regime].items():
                fam = ", ".join(f"{f} {n}" for f, n in r["wins_by_family"].items()) or "none"
                lines.append(f"| {p} | {'5 s' if regime == 'fixed' else '10 s'} | {r['pairs']} | {r['wins']} | "
                             f"{r['losses']} | {fam} |")
        lines.append("")
    g = a["guided_vs_unguided"]
    if g:
        lines += ["## Guided against unguided DEFT (10 s, pair by pair)", "",
                  f"{g['pairs']} pairs: guided only {g['guided_only']}, unguided only {g['unguided_only']}, "
                  f"both {g['both']}, neither {g['neither']}.", ""]
    nc = a.get("near_contact")
    if nc and nc["audited_answers"]:
        fam = ", ".join(f"{f} {n}" for f, n in nc["false_refusals_by_family"].items())
        lines += ["## Near contact (real surface)", "",
                  f"{nc['false_refusals']} of {nc['pairs']} certified pairs have an endpoint the covering spheres "
                  f"alone would refuse (false refusals; by family: {fam}). Valid answers audited on the real "
                  f"surface: {nc['audited_answers']}, touching an object: {nc['touching_answers']} (smallest "
                  f"clearance {_s(nc['min_answer_scene_clearance_m'], 5)} m).", ""]
    cs = a["cascade"]
    if cs:
        verdict = "meets" if cs["meets_target"] else "MISSES"
        lines += ["## The cascade on certified pairs", "",
                  f"`deft_cascade` solves {cs['solved_scaled']} of {cs['pairs']} certified pairs at 10 s "
                  f"({100 * cs['rate_scaled']:.1f} %): it {verdict} the {100 * cs['target']:.0f} % target; "
                  f"its DEFT stage answered {cs['answered_by_deft']} of them.", ""]
        if cs["unsolved"]:
            lines += ["Unsolved (family, scene, pair): " + ", ".join(str(tuple(k)) for k in cs["unsolved"]), ""]
    return "\n".join(lines)


def _meta_of(path: Path) -> dict | None:
    name = path.name[:-3] if path.suffix == ".gz" else path.name
    m = path.with_name(name + ".meta.json")
    return json.loads(m.read_text()) if m.exists() else None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m deft_report.scenes", description=__doc__.splitlines()[0])
    ap.add_argument("--results", action="extend", nargs="+", required=True, metavar="R.jsonl")
    ap.add_argument("--out", required=True, type=Path, metavar="DIR")
    ap.add_argument("--bootstrap", type=int, default=DEFAULT_BOOTSTRAP, metavar="B")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if args.bootstrap < 100:
        print("error: --bootstrap must be at least 100", file=sys.stderr)
        return 2
    try:
        trials = load_scene_trials(args.results)
    except (SceneResultsError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    a = analyse_scenes(trials, n_boot=args.bootstrap, seed=args.seed)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "report.json").write_text(json.dumps(a, indent=1) + "\n")
    (args.out / "report.md").write_text(render_scenes(a, _meta_of(Path(args.results[0]))) + "\n")
    print(json.dumps({"out": str(args.out), "trials": len(trials), "cascade": a["cascade"]}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
