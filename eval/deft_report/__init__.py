"""DEFT evaluation report (item 3): reads the trial JSONL of `deft eval` (docs/results-format.md)
and writes the statistics of EVALUATION.md §7, the paper's Table I beside the measured one, and plots.

Modules: loader (read and validate trials, merge shards), stats (bootstrap, Mann–Whitney U, BH, χ²),
paper (the paper's numbers and how each table row is computed), analysis (everything in report.json),
render (report.md), plots (PNG), ood (reference ID/OOD classifier of EVALUATION.md §5), cli.
"""

__version__ = "0.1.0"

PLANNERS = ("deft", "deft_best_of_n", "deft_refine", "deft_service", "deft_cascade", "deft_nocond", "baseline",
            "classical_service", "straight_line")
DEFT_VARIANTS = ("deft", "deft_best_of_n", "deft_refine", "deft_service", "deft_cascade", "deft_nocond")
CLASSICAL = ("baseline", "classical_service", "straight_line")
# The headline: what the service's DEFT-first answer adds over its strongest classical pipeline.
HEADLINE = ("deft_service", "classical_service")
TASKS = ("unconstrained", "constrained")
FAILURE_TYPES = ("angle", "velocity", "both")
REGIMES = ("fixed", "scaled")  # max_duration 5.0 s and 10.0 s (EVALUATION.md §2)
REGIME_SECONDS = {"fixed": 5.0, "scaled": 10.0}
SCOPES = ("all", "certified")
