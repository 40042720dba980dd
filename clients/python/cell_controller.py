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
  python cell_controller.py --addr 127.0.0.1:50051 --demo drawer --json

The problem file is the one `deft validate --problem` reads (start, goal, failures or xi, task,
max_duration). Exit status: 0 a valid trajectory, 1 none found (or it failed the second check),
2 the call failed (the gRPC code is printed: DEADLINE_EXCEEDED, RESOURCE_EXHAUSTED after the retries,
INVALID_ARGUMENT with the fields named, UNAVAILABLE, ...).

`--demo drawer` is a whole task instead of one motion: it stores the cell (a table
and a shelf, PutScene `drawer-cell`), plans the drawer task as one PlanSequence under the paper's
failure (J4 locked at -2.59 rad) — reach the handle pose (hold 0.5 s: grasp), pull it 10 cm along a
line (TASK_CONSTRAINED, hold 0.5 s: release), retreat 8 cm up, back home — then re-validates the whole
trajectory and each segment against the stored scene (Validate with `scene_id` and segments) and
prints a summary. The sequence is planned in the stored scene when the server's PlanSequenceRequest
carries one (`scene_id`); otherwise the re-validation is what checks it against the cell (the summary
says which: `planned_in_scene`). Same exit status: 0 every segment found and every check passed.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from deft_client import (  # the installed package: pip install ./clients/python
    DeftError,
    PlannerClient,
    RetryPolicy,
    collision_object,
    pb,
    pose_goal,
    problem,
    problem_from_file,
    scene,
    segment,
    sequence_has_scenes,
    to_dict,
    trajectory_to_json,
)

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


# The drawer task under the paper's failure: J4 locked at -2.59 rad. Home is the ready pose with J4 at
# its locked angle; the handle pose is the TCP pose of a collision-free configuration under that
# failure from which a 10 cm pull at constant height and orientation is reachable (found with the
# server: `deft fk` of the configuration, PlanSequence of the task).
DRAWER_FAILURES = [{"type": "locked", "joint": 3, "angle": -2.59}]
DRAWER_HOME = [0.0, -0.785, 0.0, -2.59, 0.0, 1.571, 0.785]
DRAWER_HANDLE = [0.45247700472927016, -0.27497197653985794, 0.278774092205084]
DRAWER_ORIENTATION = [0.6689524308248805, -0.6481515233835, 0.35597323077008763, -0.07540097482286047]
DRAWER_PULLED = [0.38308916779036395, -0.346981198761319, 0.278774092205084]
DRAWER_LIFT = 0.08
DRAWER_SCENE_ID = "drawer-cell"


def drawer_cell() -> Any:
    """The cell of the drawer demo: a table under the drawer, a shelf (two boards and a back) to the
    robot's left."""
    return scene([
        collision_object("table", [0.55, -0.30, 0.075], box=[0.40, 0.60, 0.05]),
        collision_object("shelf-low", [0.50, 0.50, 0.25], box=[0.30, 0.30, 0.02]),
        collision_object("shelf-high", [0.50, 0.50, 0.55], box=[0.30, 0.30, 0.02]),
        collision_object("shelf-back", [0.66, 0.50, 0.40], box=[0.02, 0.30, 0.60]),
    ])


def drawer_segments() -> list[Any]:
    up = DRAWER_PULLED[:2] + [DRAWER_PULLED[2] + DRAWER_LIFT]
    return [
        segment(pose_goal=pose_goal(DRAWER_HANDLE, DRAWER_ORIENTATION), hold_seconds=0.5, max_duration=10.0),
        segment(pose_goal=pose_goal(DRAWER_PULLED, DRAWER_ORIENTATION), task="constrained",
                hold_seconds=0.5, max_duration=10.0),
        segment(pose_goal=pose_goal(up, DRAWER_ORIENTATION), max_duration=10.0),
        segment(goal=DRAWER_HOME, max_duration=10.0),
    ]


DRAWER_SEGMENT_NAMES = ["reach", "pull", "retreat", "home"]
DRAWER_TASKS = ["unconstrained", "constrained", "unconstrained", "unconstrained"]


def run_drawer(client: PlannerClient, seed: int | None) -> dict[str, Any]:
    """The drawer demo (see the module's doc): the summary; raises DeftError when a call fails."""
    put = client.put_scene(DRAWER_SCENE_ID, drawer_cell(), timeout=5.0)
    in_scene = sequence_has_scenes()
    t0 = time.monotonic()
    r = client.plan_sequence(DRAWER_HOME, drawer_segments(), failures=DRAWER_FAILURES,
                             scene_id=DRAWER_SCENE_ID if in_scene else None, seed=seed)
    plan_s = time.monotonic() - t0
    found = r.status == pb.PLAN_STATUS_FOUND
    segments = []
    for i, sr in enumerate(r.segments):
        segments.append({
            "name": DRAWER_SEGMENT_NAMES[i], "status": pb.PlanStatus.Name(sr.status), "planner": sr.planner,
            "points": [sr.first_point, sr.last_point], "duration_s": round(sr.end_time - sr.start_time, 4),
            "position_error_m": sr.pose_goal_solution.position_error if sr.HasField("pose_goal_solution") else None,
            "message": sr.message,
        })
    check = None
    pts = r.trajectory.points
    if found and pts:
        whole = problem(list(pts[0].positions), list(pts[-1].positions), failures=DRAWER_FAILURES,
                        max_duration=pts[-1].time_from_start + 1.0, scene_id=DRAWER_SCENE_ID)
        spans = [(sr.first_point, sr.last_point, DRAWER_TASKS[i]) for i, sr in enumerate(r.segments)]
        check = client.validate(whole, r.trajectory, segments=spans, timeout=10.0)
    reports = [check.report] + list(check.segment_reports) if check is not None else []
    failed = sorted({c.name for rep in reports for c in rep.checks if not c.passed})
    clearance = [c for c in reports[0].checks if c.name == "scene_collision"] if reports else []
    return {
        "task": "drawer",
        "status": pb.PlanStatus.Name(r.status),
        "scene": {"id": put.id, "version": put.version, "objects": put.objects},
        "planned_in_scene": in_scene,
        "failed_segment": r.failed_segment if r.HasField("failed_segment") else None,
        "message": r.message,
        "segments": segments,
        "points": len(pts),
        "duration_s": pts[-1].time_from_start if pts else None,
        "revalidated_scene_version": check.scene_version if check is not None else None,
        # The whole trajectory's closest approach to the cell (m) and the object it was to.
        "scene_clearance": ({"distance_m": round(clearance[0].worst, 4), "object": clearance[0].object}
                            if clearance else None),
        "controller_check_passed": bool(reports) and all(rep.passed for rep in reports),
        "controller_check_failed": failed,
        "plan_call_s": round(plan_s, 4),
        "planning_seconds": round(r.planning_seconds, 4),
        "request_id": r.request_id,
        "_found": found,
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
    ap.add_argument("--demo", choices=["drawer"], help="run a whole task instead (see above)")
    a = ap.parse_args(argv)
    if a.demo:
        return demo(a)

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
            _report_error(e, a.json)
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
    return _finish(summary, found, a.json)


def _finish(summary: dict[str, Any], found: bool, as_json: bool) -> int:
    """Print the summary; the exit status (0: found and the controller's check passed, else 1)."""
    if as_json:
        print(json.dumps(summary))
    else:
        width = max(map(len, summary))
        for k, v in summary.items():
            print(f"{k:>{width}}: {v}")
    return 0 if found and summary["controller_check_passed"] else 1


def _report_error(e: DeftError, as_json: bool) -> None:
    print(f"error: {e}", file=sys.stderr)
    for f, why in e.field_violations:
        print(f"  {f}: {why}", file=sys.stderr)
    if as_json:
        print(json.dumps({"error": e.code.name, "details": e.details, "attempts": e.attempts,
                          "elapsed_s": round(e.elapsed, 4), "field_violations": e.field_violations}))


def demo(a: argparse.Namespace) -> int:
    retry = RetryPolicy(max_attempts=a.attempts, initial_backoff=a.initial_backoff, max_backoff=a.max_backoff)
    with PlannerClient(a.addr, timeout=max(a.timeout, 30.0), retry=retry, round_robin=a.round_robin) as client:
        try:
            client.wait_until_serving(a.wait_serving)
            summary = run_drawer(client, a.seed)
        except DeftError as e:
            _report_error(e, a.json)
            return 2
        except TimeoutError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    found = summary.pop("_found")
    return _finish(summary, found, a.json)


if __name__ == "__main__":
    sys.exit(main())
