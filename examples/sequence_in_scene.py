"""A sequence in a stored scene (the package deft_client: `pip install ./clients/python`): PutScene a
cell (a table), then one PlanSequence of a pick and a place under J4 locked at -2.59 rad — reach the
pick pose and hold (grasp), move to the place pose and hold (release), retreat up, back home — and
print per segment its status, planner and duration. Exit status 0: every segment planned and the whole
trajectory valid; 1: not; 2: a call failed.

    python examples/sequence_in_scene.py --addr 127.0.0.1:50051
"""

import argparse
import sys

from deft_client import DeftError, PlannerClient, collision_object, pb, pose_goal, scene, segment

FAILURES = [{"type": "locked", "joint": 3, "angle": -2.59}]
HOME = [0.0, -0.785, 0.0, -2.59, 0.0, 1.571, 0.785]
# TCP poses reachable under that failure (those of clients/python/cell_controller.py's drawer demo).
ORIENTATION = [0.6689524308248805, -0.6481515233835, 0.35597323077008763, -0.07540097482286047]
PICK = [0.45247700472927016, -0.27497197653985794, 0.278774092205084]
PLACE = [0.38308916779036395, -0.346981198761319, 0.278774092205084]
SCENE_ID = "example-cell"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--addr", default="127.0.0.1:50051")
    a = ap.parse_args()
    cell = scene([collision_object("table", [0.55, -0.30, 0.075], box=[0.40, 0.60, 0.05])])
    up = [PLACE[0], PLACE[1], PLACE[2] + 0.08]
    segments = [
        segment(pose_goal=pose_goal(PICK, ORIENTATION), hold_seconds=0.5, max_duration=10.0),
        segment(pose_goal=pose_goal(PLACE, ORIENTATION), hold_seconds=0.5, max_duration=10.0),
        segment(pose_goal=pose_goal(up, ORIENTATION), max_duration=10.0),
        segment(goal=HOME, max_duration=10.0),
    ]
    with PlannerClient(a.addr, timeout=30.0) as c:
        try:
            c.wait_until_serving(timeout=30.0)
            version = c.put_scene(SCENE_ID, cell).version
            r = c.plan_sequence(HOME, segments, failures=FAILURES, scene_id=SCENE_ID, seed=7)
        except DeftError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    print(f"scene {SCENE_ID} version {version}")
    for i, s in enumerate(r.segments):
        print(f"segment {i}: {pb.PlanStatus.Name(s.status)} by {s.planner or '-'}, "
              f"{s.report.duration:.3f} s")
    ok = r.status == pb.PLAN_STATUS_FOUND and r.report.passed
    duration = r.trajectory.points[-1].time_from_start if r.trajectory.points else 0.0
    print(f"sequence {pb.PlanStatus.Name(r.status)}, duration {duration:.3f} s, valid {r.report.passed}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
