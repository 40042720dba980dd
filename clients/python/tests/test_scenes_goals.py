"""Scenes, pose goals and sequences through the Python client against a real `deft serve` (the
runtime tree's): stored scenes with versions, a plan in a stored scene plus inline objects, a pose goal
reached within 1 mm and 0.01 rad (the server's reported errors: FK is not available in Python), a
PlanSequence of three segments, and the drawer demo of cell_controller.py end to end."""

from __future__ import annotations

import json
import subprocess
import sys
import uuid

import grpc
import pytest

import cell_controller as cc
from conftest import HERE
from deft_client import (
    DeftError,
    PlannerClient,
    attached,
    collision_object,
    pb,
    pose_goal,
    problem,
    scene,
)

START = [0.0, -0.6, 0.0, -2.2, 0.0, 1.6, 0.785]
GOAL = [0.8, -0.3, 0.2, -1.8, 0.1, 1.5, 0.6]


def check(report, name):
    return next(c for c in report.checks if c.name == name)


def test_stored_scenes_round_trip_and_plan_in_them(server):
    cell = scene([collision_object("far-box", [-0.7, 0.7, 0.5], box=[0.1, 0.1, 0.1]),
                  collision_object("far-ball", [-0.7, -0.7, 0.5], sphere=0.05)])
    sid = f"py-cell-{uuid.uuid4().hex[:8]}"  # fresh on a shared server
    with PlannerClient(server.grpc_addr, timeout=20) as c:
        assert c.put_scene(sid, scene([])).version == 1
        put = c.put_scene(sid, cell)
        assert (put.id, put.version, put.objects) == (sid, 2, 2)
        got = c.get_scene(sid)
        assert got.version == 2 and [o.id for o in got.scene.objects] == ["far-box", "far-ball"]
        assert (sid, 2) in [(s.id, s.version) for s in c.list_scenes()]
        # Plan in the stored scene plus an inline object, holding a part at the TCP.
        p = problem(START, GOAL, max_duration=10.0)
        inline = scene([collision_object("far-post", [-0.8, 0.0, 0.4], cylinder=(0.03, 0.5))])
        part = attached("part", [0.0, 0.0, 0.03], sphere=0.02)
        r = c.plan(p, scene_id=sid, scene=inline, attached=[part], seed=3)
        assert r.status == pb.PLAN_STATUS_FOUND, r.message
        assert (r.scene_id, r.scene_version) == (sid, 2)
        sc = check(r.report, "scene_collision")
        # Checked against the scene and the held part (the closest pair names one of them).
        assert sc.passed and (sc.object in {"far-box", "far-ball", "far-post"} or sc.attached == "part"), sc
        # The same trajectory validated against the stored scene names the version too.
        v = c.validate(problem(START, GOAL, max_duration=10.0, scene_id=sid), r.trajectory)
        assert v.report.passed and v.scene_version == 2
        # Unknown ids and bad ids: the field named.
        with pytest.raises(DeftError) as e:
            c.plan(p, scene_id="no-such-scene")
        assert e.value.code == grpc.StatusCode.INVALID_ARGUMENT
        assert [f for f, _ in e.value.field_violations] == ["problem.scene_id"]
        with pytest.raises(DeftError) as e:
            c.put_scene("../escape", cell)
        assert [f for f, _ in e.value.field_violations] == ["id"]
        assert c.delete_scene(sid).version == 2
        with pytest.raises(DeftError) as e:
            c.get_scene(sid)
        assert e.value.code == grpc.StatusCode.NOT_FOUND


def test_a_pose_goal_is_reached_within_a_millimetre(server):
    goal = pose_goal(cc.DRAWER_HANDLE, cc.DRAWER_ORIENTATION)
    p = problem(cc.DRAWER_HOME, pose_goal=goal, failures=cc.DRAWER_FAILURES, max_duration=10.0)
    with PlannerClient(server.grpc_addr, timeout=20) as c:
        r = c.plan(p, seed=5)
    assert r.status == pb.PLAN_STATUS_FOUND, r.message
    s = r.pose_goal_solution
    assert s.position_error <= 1e-3 and s.orientation_error <= 0.01, s
    assert s.solutions >= 1 and s.seeds >= s.solutions
    assert len(r.goal) == 7 and r.goal[3] == pytest.approx(-2.59, abs=1e-9), "J4 is locked"
    assert list(r.trajectory.points[-1].positions) == pytest.approx(list(r.goal), abs=1e-6)


def test_plan_sequence_of_three_segments(server):
    segs = cc.drawer_segments()[:3]
    with PlannerClient(server.grpc_addr, timeout=30) as c:
        r = c.plan_sequence(cc.DRAWER_HOME, segs, failures=cc.DRAWER_FAILURES, seed=2)
    assert r.status == pb.PLAN_STATUS_FOUND, r.message
    assert not r.HasField("failed_segment") and len(r.segments) == 3
    pts = r.trajectory.points
    for i, sr in enumerate(r.segments):
        assert sr.status == pb.PLAN_STATUS_FOUND and sr.report.passed, (i, sr.message)
        assert sr.pose_goal_solution.position_error <= 1e-3
        assert list(pts[sr.last_point].positions) == pytest.approx(list(sr.goal), abs=1e-6)
        if i:
            assert sr.first_point > r.segments[i - 1].last_point, "a hold point between segments"
    assert r.segments[1].planner == "cartesian", "the pull is a constrained line"
    assert r.report.passed and pts[-1].time_from_start == pytest.approx(r.segments[-1].end_time)


def test_cell_controller_drawer_demo(server):
    r = subprocess.run([sys.executable, str(HERE.parent / "cell_controller.py"), "--addr", server.grpc_addr,
                        "--demo", "drawer", "--seed", "7", "--json"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr + r.stdout
    s = json.loads(r.stdout)
    assert s["status"] == "PLAN_STATUS_FOUND" and s["controller_check_passed"], s
    # This server's PlanSequence takes the stored scene: the sequence was planned in the cell itself.
    assert s["planned_in_scene"] is True, s
    assert [x["name"] for x in s["segments"]] == ["reach", "pull", "retreat", "home"]
    assert all(x["status"] == "PLAN_STATUS_FOUND" for x in s["segments"])
    assert s["scene"]["objects"] == 4 and s["revalidated_scene_version"] == s["scene"]["version"]
    assert s["scene_clearance"]["distance_m"] > 0 and s["scene_clearance"]["object"] in {
        "table", "shelf-low", "shelf-high", "shelf-back"}
