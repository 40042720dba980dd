"""Synthetic trials in the format of docs/results-format.md, for the tests and for trying the report
without a run: `python -m deft_report.synthetic OUT.jsonl [--conditions N --pairs M --seed S]`.

Draws follow EVALUATION.md §3 in shape (k with P(1) = 0.5 halving, three failure types equally likely,
some angle failures locked); success probabilities per planner are made up (see `DEFAULT_P`) and depend
on task, failure type and OOD so that the group statistics have something to find.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from . import DEFT_VARIANTS, FAILURE_TYPES, TASKS

# P(success at 5 s) per planner and task; multiplied by the factors below.
DEFAULT_P = {
    "deft": {"unconstrained": 0.95, "constrained": 0.55},
    "baseline": {"unconstrained": 0.45, "constrained": 0.30},
    "straight_line": {"unconstrained": 0.75, "constrained": 0.75},
}
VELOCITY_FACTOR = 0.8  # velocity-only failures are harder
OOD_FACTOR = 0.95
CHECKS = ("positions", "velocities", "accelerations", "self_collision", "floor", "endpoints")
THRESHOLDS = {"mahalanobis": 6.0, "knn": 1.5}


def k_probabilities() -> np.ndarray:
    """P(k = 1) = 0.5, each further k half as likely, normalized over k = 1..7 (EVALUATION.md §3)."""
    rest = 0.5 ** np.arange(6)
    return np.concatenate(([0.5], 0.5 * rest / rest.sum()))


def synthetic_trials(n_conditions: int = 60, pairs: int = 10, *, planners=("deft", "baseline", "straight_line"),
                     seed: int = 0, p_success: dict | None = None, p_scaled_rescue: float = 0.3,
                     p_certified: float = 0.8, p_ood: float = 0.75, condition_offset: int = 0) -> list[dict]:
    p_success = p_success or DEFAULT_P
    rng = np.random.default_rng(seed)
    kp = k_probabilities()
    out = []
    for ci in range(condition_offset, condition_offset + n_conditions):
        k = int(rng.choice(np.arange(1, 8), p=kp))
        ftype = FAILURE_TYPES[int(rng.integers(3))]
        locked = int(rng.binomial(k, 0.3)) if ftype != "velocity" else 0
        ood = bool(rng.random() < p_ood)
        if ood:
            maha = float(THRESHOLDS["mahalanobis"] * rng.uniform(1.01, 3.0))
            knn = float(THRESHOLDS["knn"] * rng.uniform(0.2, 3.0))
        else:
            maha = float(THRESHOLDS["mahalanobis"] * rng.uniform(0.1, 0.99))
            knn = float(THRESHOLDS["knn"] * rng.uniform(0.1, 0.99))
        for pi in range(pairs):
            task = TASKS[int(rng.integers(2))]
            certified = bool(rng.random() < p_certified) if task == "constrained" else None
            pair_seed = int(rng.integers(0, 2**63)) * 2 + 1
            for planner in planners:
                p = p_success[planner][task]
                p *= VELOCITY_FACTOR if ftype == "velocity" else 1.0
                p *= OOD_FACTOR if ood else 1.0
                if certified is False:
                    p *= 0.5
                fixed = bool(rng.random() < p)
                scaled = fixed or bool(rng.random() < p_scaled_rescue)
                if fixed:
                    duration, cf, cs = float(rng.uniform(1.0, 5.0)), [], []
                elif scaled:
                    duration, cf, cs = float(rng.uniform(5.01, 10.0)), ["duration"], []
                else:
                    picked = rng.choice(len(CHECKS), size=int(rng.integers(1, 3)), replace=False)
                    other = [CHECKS[int(i)] for i in picked]
                    if rng.random() < 0.2:
                        duration, cf, cs = None, ["no_trajectory"], ["no_trajectory"]
                    else:
                        duration = float(rng.uniform(1.0, 12.0))
                        cs = sorted(other + (["duration"] if duration > 10.0 else []))
                        cf = sorted(set(cs) | ({"duration"} if duration > 5.0 else set()))
                out.append({
                    "condition": ci, "pair": pi, "seed": pair_seed, "planner": planner, "task": task,
                    "failure_type": ftype, "k_failed": k, "locked": locked, "ood": ood, "mahalanobis": maha,
                    "knn": knn, "certified": certified, "success_fixed": fixed, "success_scaled": scaled,
                    "failed_checks_fixed": cf, "failed_checks_scaled": cs,
                    "planning_time_s": float(rng.lognormal(np.log(0.05 if planner != "baseline" else 0.3), 0.6)),
                    "duration_s": duration, "samples": 8 if planner == "deft_best_of_n" else 1,
                })
    return out


def write_jsonl(records: list[dict], path: Path, meta: dict | None = None) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as fh:
        for r in records:
            fh.write(json.dumps(r) + "\n")
    if meta is not None:
        Path(str(path) + ".meta.json").write_text(json.dumps(meta, indent=1))
    return path


def synthetic_meta(records: list[dict], *, seed: int = 0) -> dict:
    planners = sorted({r["planner"] for r in records})
    return {"schema": "deft-eval/1", "conditions": len({r["condition"] for r in records}),
            "pairs": max(r["pair"] for r in records) + 1, "seed": seed, "model": "synthetic",
            "planners": planners, "thresholds": dict(THRESHOLDS), "infeasible_constrained_conditions": 0,
            "magnitudes": "synthetic (deft_report.synthetic)", "git_commit": "synthetic"}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m deft_report.synthetic", description=__doc__.split("\n\n")[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--conditions", type=int, default=200)
    ap.add_argument("--pairs", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--planners", default="deft,baseline,straight_line")
    args = ap.parse_args(argv)
    planners = tuple(args.planners.split(","))
    p = dict(DEFAULT_P)
    for v in planners:
        if v not in p and v in DEFT_VARIANTS:
            p[v] = {t: min(1.0, x * 0.97) for t, x in DEFAULT_P["deft"].items()}
    recs = synthetic_trials(args.conditions, args.pairs, planners=planners, seed=args.seed, p_success=p)
    write_jsonl(recs, args.out, synthetic_meta(recs, seed=args.seed))
    print(f"wrote {len(recs)} trials to {args.out} (+ .meta.json)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
