"""A Python client of a running `deft serve` (the package deft_client: `pip install ./clients/python`):
wait for SERVING, one Plan (joint 7 locked at its start angle), Validate the answer, print its planner,
duration and validity. Exit status 0: a valid trajectory; 1: none; 2: the call failed.

    python examples/plan_client.py --addr 127.0.0.1:50051
"""

import argparse
import sys

from deft_client import DeftError, PlannerClient, pb, problem

START = [0.0, -0.6, 0.0, -2.2, 0.0, 1.6, 0.785]
GOAL = [0.8, -0.3, 0.2, -1.8, 0.1, 1.5, 0.785]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--addr", default="127.0.0.1:50051")
    a = ap.parse_args()
    with PlannerClient(a.addr, timeout=10.0) as c:
        try:
            c.wait_until_serving(timeout=30.0)
            p = problem(START, GOAL, failures=[{"type": "locked", "joint": 6, "angle": START[6]}],
                        max_duration=10.0)
            r = c.plan(p, seed=7)
            found = r.status == pb.PLAN_STATUS_FOUND
            valid = found and r.report.passed and c.validate(p, r.trajectory).report.passed
        except DeftError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    duration = r.trajectory.points[-1].time_from_start if r.trajectory.points else 0.0
    print(f"planner {r.planner} ({r.samples_tried} samples), duration {duration:.3f} s, valid {valid}")
    return 0 if valid else 1


if __name__ == "__main__":
    sys.exit(main())
