import json
from pathlib import Path

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")


def base_record(**over) -> dict:
    """One valid trial (docs/results-format.md)."""
    rec = {
        "condition": 0, "pair": 0, "seed": 12345, "planner": "deft", "task": "unconstrained",
        "failure_type": "angle", "k_failed": 2, "locked": 1, "ood": False, "mahalanobis": 1.5, "knn": 0.3,
        "certified": None, "success_fixed": True, "success_scaled": True, "failed_checks_fixed": [],
        "failed_checks_scaled": [], "planning_time_s": 0.05, "duration_s": 4.2, "samples": 1,
    }
    rec.update(over)
    return rec


def write_lines(path: Path, records, raw_lines=()) -> Path:
    with open(path, "w") as fh:
        for r in records:
            fh.write(json.dumps(r) + "\n")
        for line in raw_lines:
            fh.write(line + "\n")
    return path


@pytest.fixture
def rng():
    return np.random.default_rng(0)
