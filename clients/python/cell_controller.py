#!/usr/bin/env python3
"""What a robot cell controller does with the DEFT planning service, once per motion:

1. wait until the service is SERVING (its model is loaded and warm);
2. Plan the motion under the arm's current failure, within the cell's time budget: a full queue
   (RESOURCE_EXHAUSTED) or a pod going away (UNAVAILABLE) is retried with exponential backoff and
   jitter, never past the budget;
3. Validate the returned trajectory once more with the service's validator (here with the controller's
   own, stricter endpoint tolerance) before it would be sent to the arm;
4. print the result (a summary, and the trajectory as the ROS-shaped JSON file format with --out).

  python cell_controller.py --addr 127.0.0.1:50051
  python cell_controller.py --addr 127.0.0.1:50051 --problem problem.json --timeout 5 --out traj.json
  python cell_controller.py --addr dns:///deft-headless.robots.svc.cluster.local:50051 --round-robin

The problem file is the one `deft validate --problem` reads (start, goal, failures or xi, task,
max_duration). Exit status: 0 a valid trajectory, 1 none found (or it failed the second check),
2 the call failed (the gRPC code is printed: DEADLINE_EXCEEDED, RESOURCE_EXHAUSTED after the retries,
INVALID_ARGUMENT with the fields named, UNAVAILABLE, ...).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from deft_client import DeftError, PlannerClient, RetryPolicy, pb, problem_from_file, to_dict, trajectory_to_json  # noqa: E402

# Pick and place with two damaged joints: joint 7 locked at its start angle, joint 1 at 30 % speed.
DEMO_PROBLEM = {
    "start": [0.0, -0.6, 0.0, -2.2, 0.0, 1.6, 0.785],
    "goal": [0.8, -0.3, 0.2, -1.8, 0.1, 1.5, 0.785],
    "failures": [
        {"type": "locked", "joint": 6, "angle": 0.785},
        {"type": "velocity_scale", "joint": 0, "factor": 0.3},
    ],
    "task": "unconstrained",
    "max_duration": 10.0,
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--addr", default="127.0.0.1:50051", help="host:port, or dns:///name:port")
    ap.add_argument("--round-robin", action="store_true", help="balance over every address of --addr")
    ap.add_argument("--problem", type=Path, help="problem JSON file (default: a demo pick and place)")
    ap.add_argument("--samples", type=int, help="DEFT samples (best of N); default: the server's")
    ap.add_argument("--seed", type=int, help="sampler seed (reproducible plans)")
    ap.add_argument("--planner", default="auto", choices=["auto", "deft", "rrt_connect", "cartesian"])
    ap.add_argument("--timeout", type=float, default=10.0, help="budget of the Plan call, retries included (s)")
    ap.add_argument("--attempts", type=int, default=6, help="most attempts on RESOURCE_EXHAUSTED/UNAVAILABLE")
    ap.add_argument("--initial-backoff", type=float, default=0.05, help="first backoff ceiling (s)")
    ap.add_argument("--max-backoff", type=float, default=2.0, help="largest backoff ceiling (s)")
    ap.add_argument("--wait-serving", type=float, default=30.0, help="how long to wait for SERVING (s)")
    ap.add_argument("--endpoint-tolerance", type=float, default=5e-4,
                    help="the controller's own endpoint tolerance for the second check (rad)")
    ap.add_argument("--out", type=Path, help="write the trajectory JSON here")
    ap.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    a = ap.parse_args(argv)

    spec = json.loads(a.problem.read_text()) if a.problem else DEMO_PROBLEM
    try:
        prob = problem_from_file(spec)
    except (KeyError, ValueError, TypeError) as e:
        print(f"problem: {e}", file=sys.stderr)
        return 2
    retry = RetryPolicy(max_attempts=a.attempts, initial_backoff=a.initial_backoff, max_backoff=a.max_backoff)
    with PlannerClient(a.addr, timeout=a.timeout, retry=retry, round_robin=a.round_robin) as client:
        try:
            client.wait_until_serving(a.wait_serving)
            info = client.model_info(timeout=5.0)
            t0 = time.monotonic()
            plan = client.plan(prob, samples=a.samples, seed=a.seed, planner=a.planner)
            plan_s = time.monotonic() - t0
            attempts = client.last_attempts
            found = plan.status == pb.PLAN_STATUS_FOUND
            check = None
            if plan.trajectory.points:
                check = client.validate(prob, plan.trajectory,
                                        tolerances={"endpoint_position": a.endpoint_tolerance},
                                        timeout=5.0).report
        except DeftError as e:
            print(f"error: {e}", file=sys.stderr)
            for f, why in e.field_violations:
                print(f"  {f}: {why}", file=sys.stderr)
            if a.json:
                print(json.dumps({"error": e.code.name, "details": e.details, "attempts": e.attempts,
                                  "elapsed_s": round(e.elapsed, 4), "field_violations": e.field_violations}))
            return 2
        except TimeoutError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    failed = [c.name for c in check.checks if not c.passed] if check is not None else []
    summary = {
        "model": info.name,
        "status": pb.PlanStatus.Name(plan.status),
        "planner": plan.planner,
        "samples_tried": plan.samples_tried,
        "valid_samples": plan.valid_samples,
        "seed": plan.seed,
        "points": len(plan.trajectory.points),
        "duration_s": plan.report.duration,
        "server_checks_passed": plan.report.passed,
        "controller_check_passed": bool(check is not None and check.passed),
        "controller_check_failed": failed,
        "attempts": attempts,
        "plan_call_s": round(plan_s, 4),
        "timings": to_dict(plan.timings),
        "request_id": plan.request_id,
        "message": plan.message,
    }
    if a.out and plan.trajectory.points:
        a.out.write_text(json.dumps(trajectory_to_json(plan.trajectory), indent=1) + "\n")
        summary["trajectory_file"] = str(a.out)
    if a.json:
        print(json.dumps(summary))
    else:
        for k, v in summary.items():
            print(f"{k:>24}: {v}")
    return 0 if found and summary["controller_check_passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
