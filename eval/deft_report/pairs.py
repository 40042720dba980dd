"""Pair-by-pair comparisons: the unit is one start–goal pair (condition, pair), every planner's
trial on it side by side. Nothing here resamples; these are counts and ratios over the pairs the planners
share.

- `deft_only_wins`: pairs some DEFT variant of the shipped model solves (not `deft_nocond`) and no
  classical planner present solves — and the reverse, `classical_only_wins`;
- `duration_ratio`: the execution duration of `deft_service` over `classical_service`'s on the pairs
  both solve (median and quartiles; < 1: DEFT's trajectory is faster to execute);
- `cascade_losses`: pairs `deft_cascade` fails although `deft_service` or `classical_service` solves
  them (the cascade's promise is that there are none).

Each is given per regime (`fixed` 5 s, `scaled` 10 s) and task (`both`, `unconstrained`, `constrained`),
with at most `MAX_LISTED` offending pairs listed as [condition, pair].
"""

from __future__ import annotations

import numpy as np

from . import CLASSICAL, DEFT_VARIANTS, HEADLINE, PLANNERS, REGIMES, TASKS
from .loader import Trials

MAX_LISTED = 20
TASK_SCOPES = ("both",) + TASKS
SHIPPED_DEFT = tuple(p for p in DEFT_VARIANTS if p != "deft_nocond")  # variants of the shipped model


class PairView:
    """Per planner: its trials keyed by pair, aligned on the pairs every given planner has a trial on."""

    def __init__(self, t: Trials, planners):
        self.base = int(t.pair.max()) + 1 if len(t) else 1
        key = t.condition * self.base + t.pair
        idx = {}
        for p in planners:
            sel = np.flatnonzero(t.planner == PLANNERS.index(p))
            order = np.argsort(key[sel], kind="stable")
            idx[p] = (key[sel][order], sel[order])
        common = None
        for k, _ in idx.values():
            common = k if common is None else np.intersect1d(common, k)
        self.keys = common if common is not None else np.zeros(0, dtype=np.int64)
        self.rows = {p: s[np.searchsorted(k, self.keys)] for p, (k, s) in idx.items()}
        any_rows = next(iter(self.rows.values()), np.zeros(0, dtype=np.int64))
        self.task = t.task[any_rows]
        self.t = t

    def success(self, p: str, regime: str) -> np.ndarray:
        col = self.t.success_fixed if regime == "fixed" else self.t.success_scaled
        return col[self.rows[p]].astype(bool)

    def duration(self, p: str) -> np.ndarray:
        return self.t.duration_s[self.rows[p]]

    def task_mask(self, task: str) -> np.ndarray:
        if task == "both":
            return np.ones(self.keys.size, dtype=bool)
        return self.task == TASKS.index(task)

    def listed(self, mask: np.ndarray) -> list[list[int]]:
        k = self.keys[mask][:MAX_LISTED]
        return [[int(c), int(p)] for c, p in zip(k // self.base, k % self.base, strict=True)]


def deft_only_wins(t: Trials, present) -> dict | None:
    deft = [p for p in SHIPPED_DEFT if p in present]
    classical = [p for p in CLASSICAL if p in present]
    if not deft or not classical:
        return None
    v = PairView(t, deft + classical)
    out = {"deft_variants": deft, "classical_planners": classical}
    for rg in REGIMES:
        any_deft = np.zeros(v.keys.size, dtype=bool)
        for p in deft:
            any_deft |= v.success(p, rg)
        any_classical = np.zeros(v.keys.size, dtype=bool)
        for p in classical:
            any_classical |= v.success(p, rg)
        out[rg] = {}
        for task in TASK_SCOPES:
            m = v.task_mask(task)
            wins = m & any_deft & ~any_classical
            out[rg][task] = {
                "pairs": int(m.sum()),
                "deft_only_wins": int(wins.sum()),
                "by_variant": {p: int((wins & v.success(p, rg)).sum()) for p in deft},
                "classical_only_wins": int((m & any_classical & ~any_deft).sum()),
                "listed": v.listed(wins),
            }
    return out


def duration_ratio(t: Trials, present, a: str = HEADLINE[0], b: str = HEADLINE[1]) -> dict | None:
    if a not in present or b not in present:
        return None
    v = PairView(t, [a, b])
    out = {"a": a, "b": b}
    for rg in REGIMES:
        both = v.success(a, rg) & v.success(b, rg)
        out[rg] = {}
        for task in TASK_SCOPES:
            m = both & v.task_mask(task)
            r = v.duration(a)[m] / v.duration(b)[m]
            r = r[np.isfinite(r)]
            entry = {"pairs_both_solve": int(r.size), "median": None, "q25": None, "q75": None,
                     "share_a_shorter": None}
            if r.size:
                entry.update({"median": float(np.median(r)), "q25": float(np.percentile(r, 25)),
                              "q75": float(np.percentile(r, 75)), "share_a_shorter": float(np.mean(r < 1.0))})
            out[rg][task] = entry
    return out


def cascade_losses(t: Trials, present) -> dict | None:
    if "deft_cascade" not in present:
        return None
    others = [p for p in HEADLINE if p in present]
    if not others:
        return None
    v = PairView(t, ["deft_cascade"] + others)
    out = {"against": others}
    for rg in REGIMES:
        solved = np.zeros(v.keys.size, dtype=bool)
        for p in others:
            solved |= v.success(p, rg)
        lost = solved & ~v.success("deft_cascade", rg)
        out[rg] = {}
        for task in TASK_SCOPES:
            m = v.task_mask(task)
            out[rg][task] = {"pairs": int(m.sum()), "solved_by_others": int((m & solved).sum()),
                             "lost": int((m & lost).sum()), "listed": v.listed(m & lost)}
    return out


def pairwise(t: Trials) -> dict:
    present = t.planners_present()
    return {
        "definitions": {
            "unit": "one start–goal pair (condition, pair); only pairs every compared planner has a trial on",
            "deft_only_wins": "pairs a DEFT variant of the shipped model (" + ", ".join(SHIPPED_DEFT)
                              + ") solves and no classical planner present (" + ", ".join(CLASSICAL)
                              + ") solves; classical_only_wins the reverse",
            "duration_ratio": f"duration_s of {HEADLINE[0]} / duration_s of {HEADLINE[1]} on the pairs both "
                              "solve in the regime",
            "cascade_losses": "pairs deft_cascade fails although deft_service or classical_service solves them",
        },
        "deft_only_wins": deft_only_wins(t, present),
        "duration_ratio": duration_ratio(t, present),
        "cascade_losses": cascade_losses(t, present),
    }
