"""The held-out quality figure: problems come from the run's held-out split, and every sample is
checked by the real `deft validate` (the binary cargo builds; `make test` runs cargo test first)."""

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from deft_train.dataset import split_indices, write_synthetic_dataset
from deft_train.heldout import TASKS, HeldoutError, evaluate, heldout_problems, parse_args, table

ROOT = Path(__file__).resolve().parents[3]
FIXTURE = ROOT / "tests" / "fixtures" / "tiny-denoiser.onnx"


def deft_binary() -> str | None:
    for cand in (os.environ.get("DEFT_BIN"), ROOT / "target" / "debug" / "deft", ROOT / "target" / "release" / "deft",
                 shutil.which("deft")):
        if cand and Path(cand).is_file() and os.access(cand, os.X_OK):
            return str(cand)
    return None


@pytest.fixture
def run_dir(tmp_path, robot):
    card = json.loads(FIXTURE.with_suffix(".json").read_text())
    data = write_synthetic_dataset(tmp_path / "data", robot, count=120, horizon=card["horizon"],
                                   horizon_s=card["horizon_s"], seed=3, shard_size=50)
    _, va = split_indices(120, 0.25, seed=1)
    run = tmp_path / "run"
    run.mkdir()
    (run / "heldout.json").write_text(json.dumps({"data": str(data), "indices": va.tolist()}))
    return run, set(va.tolist())


def test_problems_are_held_out_and_split_by_task(run_dir, robot):
    run, held = run_dir
    probs = heldout_problems(run, 5, robot)
    assert set(probs) == set(TASKS)
    for task, ps in probs.items():
        assert len(ps) == 5
        assert all(p["index"] in held and p["task"] == task for p in ps)
        idx = [p["index"] for p in ps]
        assert idx == sorted(idx)  # the first held-out problems, in index order
        for p in ps:
            xi = np.array(p["xi"])
            assert np.all(np.array(p["start"]) >= xi[:7] - 1e-6) and np.all(np.array(p["start"]) <= xi[7:14] + 1e-6)


def test_too_few_heldout_problems_is_an_error(run_dir, robot):
    run, _ = run_dir
    with pytest.raises(HeldoutError, match="only"):
        heldout_problems(run, 1000, robot)


def test_bad_arguments_are_refused():
    with pytest.raises(SystemExit):
        parse_args(["--run", "r", "--onnx", "m.onnx", "--per-task", "0"])
    with pytest.raises(SystemExit):
        parse_args(["--run", "r", "--onnx", "m.onnx", "--time-scale", "0.5"])


@pytest.mark.skipif(deft_binary() is None, reason="no deft binary built (run cargo build first)")
def test_every_sample_is_validated_with_a_report_per_check(run_dir):
    run, _ = run_dir
    args = parse_args(["--run", str(run), "--onnx", str(FIXTURE), "--deft", deft_binary(), "--per-task", "4",
                       "--batch", "3", "--time-scale", "2"])
    rep = evaluate(args)
    assert rep["max_duration"] == pytest.approx(10.0)
    for task in TASKS:
        t = rep["tasks"][task]
        assert t["problems"] == 4 and len(t["results"]) == 4
        assert t["valid"] == sum(r["valid"] for r in t["results"])
        # inpainting puts the exact start and goal at the ends, and the sampler clamps to ξ
        assert t["checks"]["endpoints"]["rate"] == 1.0
        assert t["checks"]["positions"]["rate"] == 1.0
        assert t["checks"]["duration"]["rate"] == 1.0
        assert ("plane" in t["checks"]) == (task == "constrained")
    assert "| **valid (all checks)** |" in table(rep)
    again = evaluate(args)  # seeded: the same report twice
    valid = [r["valid"] for r in rep["tasks"]["constrained"]["results"]]
    assert [r["valid"] for r in again["tasks"]["constrained"]["results"]] == valid


@pytest.mark.skipif(deft_binary() is None, reason="no deft binary built (run cargo build first)")
def test_control_validates_the_datasets_own_trajectories(run_dir):
    run, _ = run_dir
    args = parse_args(["--run", str(run), "--onnx", str(FIXTURE), "--deft", deft_binary(), "--per-task", "3",
                       "--control"])
    rep = evaluate(args)
    assert rep["control"] is True
    for task in TASKS:
        t = rep["tasks"][task]
        assert t["problems"] == 3
        assert t["checks"]["endpoints"]["rate"] == 1.0
        # the synthetic trajectories are minimum-jerk: velocities agree with the positions
        assert t["checks"]["velocity_consistency"]["rate"] == 1.0
