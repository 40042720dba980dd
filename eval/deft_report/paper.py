"""The paper's Table I (deft-paper.tex, tab:performance) and exactly how each row is measured here.

Every row is a filter on trials; a row's rate for a planner is the pooled success rate of that planner's
trials passing the filter (successes / trials), its interval a bootstrap over the failure conditions that
have such trials. Regime (5 s / 10 s) picks `success_fixed` or `success_scaled`; scope `all` keeps every
trial, scope `certified` drops constrained pairs that the oracle did not certify feasible
(`certified == false`; unconstrained pairs have `certified == null` and are kept).

Why "angle failure" = failure_type ∈ {angle, both} and "velocity failure" = failure_type = velocity:
the paper's evaluation (§V-A, "Evaluation Setup") splits its 4.7k conditions into exactly two classes,
"2.9k includes joint angle constraints (reduced and locked) and the rest are joint velocity constraints".
A combined ("both") failure does include joint angle constraints, so it is in the first class, and "the
rest" is then velocity-only. The counts agree: with the three types equally likely (§III, and
EVALUATION.md §3) angle ∪ both is 2/3 of the conditions (3.1k of 4.7k expected; 2.9k reported), whereas
angle-only would be 1/3 (1.6k) — the paper's 2.9k rules that reading out. The three types separately are
in the group statistics (failure_type = angle / velocity / both).

H.2 rows use the trial's `ood` flag (EVALUATION.md §5: Mahalanobis or 5-NN distance beyond the 95th
percentile of held-out training ξ), H.3 rows the `task`. The H.1 and H.2 rows pool both tasks, as the
paper's do (its H.1 text reports the pooled 74.51 % vs 36.85 %, added here as the row "all conditions").
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from . import FAILURE_TYPES, TASKS


@dataclass(frozen=True)
class Row:
    key: str
    hypothesis: str
    label: str
    definition: str
    paper_baseline: float | None  # percent, None where the paper has no number
    paper_deft: float
    predicate: Callable  # (CellView) -> bool mask over cells

    @property
    def paper_gap(self) -> float | None:
        return None if self.paper_baseline is None else self.paper_deft - self.paper_baseline


def _ftype(*names):
    codes = [FAILURE_TYPES.index(n) for n in names]
    return lambda c: np.isin(c.failure_type, codes)


def _task(name):
    code = TASKS.index(name)
    return lambda c: c.task == code


ROWS: tuple[Row, ...] = (
    Row("angle", "H.1 arbitrary failures", "angle failure",
        "conditions with failure_type angle or both (every condition with joint-angle constraints); both tasks",
        48.2, 84.3, _ftype("angle", "both")),
    Row("velocity", "H.1 arbitrary failures", "velocity failure",
        "conditions with failure_type velocity (velocity constraints only); both tasks",
        32.5, 70.8, _ftype("velocity")),
    Row("in_domain", "H.2 unseen failures", "in domain",
        "conditions with ood = false; both tasks", None, 78.33, lambda c: ~c.ood),
    Row("out_of_domain", "H.2 unseen failures", "out of domain",
        "conditions with ood = true; both tasks", None, 73.61, lambda c: c.ood),
    Row("constrained", "H.3 primitives", "constrained",
        "trials with task constrained (all failure types)", 30.93, 46.42, _task("constrained")),
    Row("unconstrained", "H.3 primitives", "unconstrained",
        "trials with task unconstrained (all failure types)", 42.4, 99.58, _task("unconstrained")),
    Row("all", "H.1 (paper text)", "all conditions",
        "every trial (paper §V-B, H.1: 74.51 % vs 36.85 %, difference 37.66 pp [37.21, 38.10])",
        36.85, 74.51, lambda c: np.ones(c.task.size, dtype=bool)),
)

ROW_BY_KEY = {r.key: r for r in ROWS}

# Other numbers of the paper's simulation results quoted by the report.
PAPER_OVERALL_DIFF = {"diff": 37.66, "ci_low": 37.21, "ci_high": 38.10}
PAPER_PER_CONDITION_UNCONSTRAINED = {"share_significant": 95.24, "median_ci_low": 34.62, "median_ci_high": 79.85}
PAPER_ID_SHARE = 22.0  # percent of conditions in domain
