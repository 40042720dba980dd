"""First quality figure of a trained model: the numpy REFERENCE sampler on held-out training problems,
each trajectory checked by THE validator (`deft validate`), success counted per check.

    python -m deft_train.heldout --run runs/deft-panda --onnx models/deft-panda.onnx --per-task 200 \
        --deft target/release/deft --out runs/deft-panda/heldout-eval.json

The problems are the training run's held-out split (`<run>/heldout.json`, never seen in training): the
start, goal, ξ and task of each held-out sample, read in raw units from the dataset shards. The first
`--per-task` held-out samples of each task are used (index order, so the set is fixed by the split).
The model's raw output (positions and velocities of x0_hat, waypoint k at k·dt, no post-processing)
is what is validated, against the sample's own ξ and the card's horizon as the maximum duration.
With `--positions-only` the velocities are left out, so the validator differentiates the positions.
With `--time-scale S` the same samples are stretched uniformly in time (waypoint k at k·dt·S, velocities
divided by S, maximum duration horizon·S): S = 2 is the evaluation's scaled regime (10 s).
With `--control` the dataset's own trajectories of the same problems are validated instead (the
generator kept only valid ones, so this must give 100 %: a check of the problems and of the checker).
Noise is drawn from one seeded generator; the same arguments give the same report.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

from .card import card_normalizer, card_schedule, load_card
from .dataset import iter_shards
from .robot import load_robot
from .sampler import OnnxDenoiser, sample_raw

TASKS = ("unconstrained", "constrained")


class HeldoutError(RuntimeError):
    """The run, model or validator could not be used; the message says which and why."""


def heldout_problems(run_dir: Path, per_task: int, robot) -> dict[str, list[dict]]:
    """The first `per_task` held-out problems of each task, raw units, from the run's split."""
    spec_path = run_dir / "heldout.json"
    try:
        spec = json.loads(spec_path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise HeldoutError(f"{spec_path}: cannot read the held-out split: {e}") from e
    wanted = np.asarray(spec["indices"], dtype=np.int64)
    data_dir = Path(spec["data"])
    if not (data_dir / "manifest.json").is_file():
        raise HeldoutError(f"{spec_path}: dataset {data_dir} not found "
                           "(regenerate it with `deft gen-data`, see reproduce.sh)")
    out: dict[str, list[dict]] = {t: [] for t in TASKS}
    base = 0
    for shard in iter_shards(data_dir, robot):
        m = len(shard.task)
        local = wanted[(wanted >= base) & (wanted < base + m)] - base
        for i in local:
            task = TASKS[int(shard.task[i])]
            if len(out[task]) < per_task:
                out[task].append({"index": int(base + i), "seed": int(shard.seed[i]),
                                  "start": shard.positions[i, 0].astype(np.float64).tolist(),
                                  "goal": shard.positions[i, -1].astype(np.float64).tolist(),
                                  "xi": shard.embodiment[i].astype(np.float64).tolist(), "task": task,
                                  "data_positions": shard.positions[i], "data_velocities": shard.velocities[i]})
        base += m
        if all(len(v) >= per_task for v in out.values()):
            break
    for t, v in out.items():
        if len(v) < per_task:
            raise HeldoutError(f"--per-task {per_task}: the held-out split has only {len(v)} {t} problems")
    return out


def validate_one(deft: str, traj: dict, problem: dict, workdir: Path) -> dict:
    tp, pp = workdir / "traj.json", workdir / "problem.json"
    tp.write_text(json.dumps(traj))
    pp.write_text(json.dumps(problem))
    r = subprocess.run([deft, "validate", "--trajectory", str(tp), "--problem", str(pp), "--compact"],
                       capture_output=True, text=True)
    if r.returncode == 2:
        return {"valid": False, "bad_input": r.stderr.strip()}
    if r.returncode not in (0, 1):
        raise HeldoutError(f"`{deft} validate` exited with {r.returncode}: {r.stderr.strip()}")
    return json.loads(r.stdout)


def evaluate(args) -> dict:
    robot = load_robot(args.urdf)
    card = load_card(args.card or Path(args.onnx).with_suffix(".json"))
    norm, schedule = card_normalizer(card), card_schedule(card)
    horizon, dt, n = card["horizon"], card["dt"], card["n_joints"]
    steps = args.steps or card["inference"]["default_steps"]
    problems = heldout_problems(Path(args.run), args.per_task, robot)
    den = OnnxDenoiser(args.onnx, intra_op_threads=args.threads)
    rng = np.random.default_rng(args.seed)
    report: dict = {"onnx": str(args.onnx), "run": str(args.run), "per_task": args.per_task, "steps": steps,
                    "scheduler": args.scheduler, "seed": args.seed, "positions_only": args.positions_only,
                    "control": args.control, "time_scale": args.time_scale,
                    "max_duration": card["horizon_s"] * args.time_scale, "tasks": {}}
    t_sample = 0.0
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for task in TASKS:
            probs = problems[task]
            passed, failed_first, results = Counter(), Counter(), []
            valid = 0
            for b0 in range(0, len(probs), args.batch):
                chunk = probs[b0:b0 + args.batch]
                b = len(chunk)
                noise0 = rng.standard_normal((b, horizon, 2 * n)).astype(np.float32)
                step_noise = rng.standard_normal((steps, b, horizon, 2 * n)).astype(np.float32)
                t0 = time.perf_counter()
                if args.control:
                    pos = np.stack([p["data_positions"] for p in chunk])
                    vel = np.stack([p["data_velocities"] for p in chunk])
                    if pos.shape[1] != horizon:
                        raise HeldoutError(f"--control: the dataset's horizon is {pos.shape[1]}, the card's {horizon}")
                else:
                    pos, vel, _ = sample_raw(den, norm, np.array([p["start"] for p in chunk]),
                                           np.array([p["goal"] for p in chunk]), np.array([p["xi"] for p in chunk]),
                                           np.array([TASKS.index(task)] * b), noise0, schedule,
                                           steps=steps, scheduler=args.scheduler, step_noise=step_noise)
                t_sample += time.perf_counter() - t0
                for j, p in enumerate(chunk):
                    points = []
                    for k in range(horizon):
                        pt = {"positions": pos[j, k].astype(np.float64).tolist(),
                              "time_from_start": k * dt * args.time_scale}
                        if not args.positions_only:
                            pt["velocities"] = (vel[j, k].astype(np.float64) / args.time_scale).tolist()
                        points.append(pt)
                    # The stored endpoints are the problem's start and goal exactly (inpainting writes the
                    # normalized value; the round trip through float32 normalization is below 1e-6 rad).
                    problem = {"start": p["start"], "goal": p["goal"], "xi": p["xi"], "task": task,
                               "max_duration": report["max_duration"]}
                    rep = validate_one(args.deft, {"points": points}, problem, work)
                    ok = bool(rep.get("valid"))
                    valid += ok
                    if "bad_input" in rep:
                        failed_first["bad_input"] += 1
                    for c in rep.get("checks", []):
                        passed[c["name"]] += bool(c["passed"])
                    first = next((c["name"] for c in rep.get("checks", []) if not c["passed"]), None)
                    if first:
                        failed_first[first] += 1
                    results.append({"index": p["index"], "valid": ok,
                                    "failed": [c["name"] for c in rep.get("checks", []) if not c["passed"]]
                                    + (["bad_input"] if "bad_input" in rep else [])})
                print(f"heldout: {task} {min(b0 + b, len(probs))}/{len(probs)} valid so far {valid}",
                      file=sys.stderr, flush=True)
            m = len(probs)
            report["tasks"][task] = {
                "problems": m, "valid": valid, "success_rate": valid / m,
                "checks": {name: {"passed": k, "rate": k / m} for name, k in passed.items()},
                "first_failed_check": dict(failed_first), "results": results,
            }
    total = sum(t["problems"] for t in report["tasks"].values())
    report["sampling_s_per_problem"] = t_sample / total
    report["success_rate"] = sum(t["valid"] for t in report["tasks"].values()) / total
    return report


def table(report: dict) -> str:
    names: list[str] = []
    for t in report["tasks"].values():
        for name in t["checks"]:
            if name not in names:
                names.append(name)
    lines = ["| check | " + " | ".join(report["tasks"]) + " |", "|---|" + "---|" * len(report["tasks"])]
    for name in names:
        cells = []
        for t in report["tasks"].values():
            c = t["checks"].get(name)
            cells.append(f"{100 * c['rate']:.1f} %" if c else "—")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines.append("| **valid (all checks)** | " + " | ".join(
        f"**{100 * t['success_rate']:.1f} %** ({t['valid']}/{t['problems']})" for t in report["tasks"].values()) + " |")
    return "\n".join(lines)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", required=True, help="training run folder (holds heldout.json)")
    p.add_argument("--onnx", required=True, help="exported model (its card is <onnx>.json unless --card)")
    p.add_argument("--card", default=None)
    p.add_argument("--deft", default="target/release/deft", help="the deft binary (for `deft validate`)")
    p.add_argument("--urdf", default=None)
    p.add_argument("--per-task", type=int, default=200)
    p.add_argument("--steps", type=int, default=None, help="denoising steps K (default: the card's)")
    p.add_argument("--scheduler", default="ddpm", choices=["ddpm", "ddim"])
    p.add_argument("--batch", type=int, default=50)
    p.add_argument("--threads", type=int, default=1, help="ONNX Runtime intra-op threads")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--positions-only", action="store_true",
                   help="validate positions only (velocities by finite differences)")
    p.add_argument("--control", action="store_true",
                   help="validate the dataset's own trajectories of the same problems")
    p.add_argument("--time-scale", type=float, default=1.0,
                   help="stretch the samples uniformly in time (2 = the 10 s regime)")
    p.add_argument("--out", default=None, help="write the JSON report here")
    args = p.parse_args(argv)
    if args.per_task < 1:
        p.error(f"--per-task must be at least 1, got {args.per_task}")
    if not (args.time_scale >= 1.0 and np.isfinite(args.time_scale)):
        p.error(f"--time-scale must be a finite number >= 1, got {args.time_scale}")
    if args.batch < 1:
        p.error(f"--batch must be at least 1, got {args.batch}")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        report = evaluate(args)
    except HeldoutError as e:
        print(f"heldout: {e}", file=sys.stderr)
        return 2
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=1))
    print(table(report))
    print(f"overall {100 * report['success_rate']:.1f} %, "
          f"sampling {1000 * report['sampling_s_per_problem']:.1f} ms/problem")
    return 0


if __name__ == "__main__":
    sys.exit(main())
