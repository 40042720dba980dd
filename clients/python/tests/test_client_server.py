"""The Python client against a real `deft serve` started from the runtime tree (the image's files and
environment): health, Plan, Validate, model info, errors with field violations, back-pressure with
retries, deadlines, and the cell-controller example end to end."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import threading
import time

import grpc
import pytest

from conftest import HERE
from deft_client import (
    NO_RETRY,
    DeftError,
    PlannerClient,
    RetryPolicy,
    pb,
    problem,
    trajectory_from_json,
    trajectory_to_json,
)

START = [0.0, -0.6, 0.0, -2.2, 0.0, 1.6, 0.785]
GOAL = [0.8, -0.3, 0.2, -1.8, 0.1, 1.5, 0.6]


def metric(text: str, name: str) -> float:
    m = re.search(rf"^{re.escape(name)} (\S+)$", text, re.M)
    assert m, f"{name} not in /metrics"
    return float(m.group(1))


def test_health_is_serving_and_the_image_healthcheck_passes(server):
    with PlannerClient(server.grpc_addr) as c:
        assert c.health() == "SERVING"
        assert c.health("") == "SERVING"
    r = server.healthcheck()
    assert r.returncode == 0 and r.stdout.strip() == "SERVING", r


def test_plan_then_validate(server):
    failures = [{"type": "locked", "joint": 6, "angle": 0.785}, {"type": "velocity_scale", "joint": 0, "factor": 0.5}]
    goal = GOAL[:6] + [0.785]
    p = problem(START, goal, failures=failures, max_duration=10.0)
    with PlannerClient(server.grpc_addr, timeout=20) as c:
        info = c.model_info()
        assert info.name == "tiny-denoiser" and info.horizon == 16
        r = c.plan(p, samples=4, seed=11, strategy="deft_first")
        assert r.status == pb.PLAN_STATUS_FOUND, r.message
        assert r.report.passed and r.seed == 11 and r.samples_tried >= 1
        pts = r.trajectory.points
        assert len(pts) >= 2 and pts[0].time_from_start == 0.0
        assert list(r.trajectory.joint_names) == [f"panda_joint{i}" for i in range(1, 8)]
        assert all(abs(q.positions[6] - 0.785) < 1e-6 for q in pts), "the locked joint moved"
        assert pts[-1].positions == pytest.approx(goal, abs=1e-3)
        # The file format round trip, then the service's validator on it.
        again = trajectory_from_json(json.loads(json.dumps(trajectory_to_json(r.trajectory))))
        v = c.validate(p, again).report
        assert v.passed and [ch.name for ch in v.checks][:2] == ["endpoints", "end_velocity"]
        # The same trajectory against a problem whose goal differs fails the endpoint check.
        other = problem(START, [g + 0.1 for g in GOAL[:6]] + [0.785], failures=failures, max_duration=10.0)
        bad = c.validate(other, again).report
        assert not bad.passed
        assert [ch.name for ch in bad.checks if not ch.passed][0] == "endpoints"


def test_invalid_argument_names_the_field_and_is_not_retried(server):
    sleeps = []
    policy = RetryPolicy(sleep=sleeps.append)
    with PlannerClient(server.grpc_addr, retry=policy) as c:
        with pytest.raises(DeftError) as e:
            c.plan(problem(START[:6], GOAL), strategy="deft_first")
    err = e.value
    assert err.code == grpc.StatusCode.INVALID_ARGUMENT
    assert err.attempts == 1 and sleeps == []
    assert any(f == "problem.start" for f, _ in err.field_violations), err.field_violations


def _in_thread(fn):
    box = {}

    def run():
        try:
            box["result"] = fn()
        except Exception as e:  # noqa: BLE001 (reported by the test)
            box["error"] = e

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t, box


def _wait_for(server, pred, what, timeout=10.0):
    end = time.monotonic() + timeout
    while True:
        text = server.metrics()
        if pred(text):
            return
        assert time.monotonic() < end, f"never saw {what}"
        time.sleep(0.005)


class Busy:
    """A (`samples` samples, one per denoiser call: seconds of engine time) running and B (one sample)
    waiting in the queue of capacity 1, so that the next Plan is refused RESOURCE_EXHAUSTED until A is
    done. Both are awaited on exit, so that the next test finds an idle engine."""

    def __init__(self, server, samples):
        self.s, self.samples = server, samples

    def __enter__(self):
        p = problem(START, GOAL, max_duration=10.0)
        self.c = PlannerClient(self.s.grpc_addr, timeout=60)
        # deft_queue_wait_seconds counts requests the engine took off its queue (not a gauge that
        # may lag an answer already sent).
        taken = metric(self.s.metrics(), "deft_queue_wait_seconds_count")
        self.a = _in_thread(lambda: self.c.plan(p, samples=self.samples, seed=1, retry=NO_RETRY, strategy="deft_first"))
        _wait_for(self.s, lambda m: metric(m, "deft_queue_wait_seconds_count") == taken + 1, "A taken by the engine")
        self.b = _in_thread(lambda: self.c.plan(p, samples=1, seed=2, retry=NO_RETRY, strategy="deft_first"))
        _wait_for(self.s, lambda m: metric(m, "deft_queue_depth") == 1 or "error" in self.b[1], "B in the queue")
        assert "error" not in self.b[1], f"B was not queued: {self.b[1]['error']}"
        assert metric(self.s.metrics(), "deft_queue_wait_seconds_count") == taken + 1, "A finished already"
        return self

    def __exit__(self, *exc):
        for t, _ in (self.a, self.b):
            t.join(60)
        self.c.close()

    def finished_ok(self):
        return all("error" not in box and box["result"].status == pb.PLAN_STATUS_FOUND for _, box in (self.a, self.b))


def test_a_full_queue_is_retried_with_backoff_until_it_succeeds(slow_server):
    s = slow_server
    p = problem(START, GOAL, max_duration=10.0)
    c = PlannerClient(s.grpc_addr, timeout=60)
    sleeps = []

    def sleep(d):
        sleeps.append(d)
        time.sleep(d)

    with Busy(s, samples=128) as busy:  # about 2 s of engine time
        # C without retries: refused at once, with the server's RetryInfo hint.
        t0 = time.monotonic()
        with pytest.raises(DeftError) as e:
            c.plan(p, samples=1, seed=3, retry=NO_RETRY, strategy="deft_first")
        assert e.value.code == grpc.StatusCode.RESOURCE_EXHAUSTED
        assert time.monotonic() - t0 < 1.0
        assert e.value.retry_delay is not None and e.value.retry_delay > 0
        # C with retries: backs off (growing, jittered waits) until A is done and B left the queue.
        policy = RetryPolicy(max_attempts=400, initial_backoff=0.02, max_backoff=0.25, sleep=sleep)
        r = c.plan(p, samples=1, seed=3, retry=policy, strategy="deft_first")
    assert r.status == pb.PLAN_STATUS_FOUND
    assert c.last_attempts >= 2 and len(sleeps) == c.last_attempts - 1
    assert all(0 <= d <= max(0.25, e.value.retry_delay) for d in sleeps), sleeps
    assert busy.finished_ok()
    refused = re.search(r'deft_requests_total\{method="Plan",code="RESOURCE_EXHAUSTED"\} (\d+)', s.metrics())
    assert refused and int(refused.group(1)) >= c.last_attempts  # the no-retry one + every retried one
    c.close()


def test_retries_stop_at_the_deadline(slow_server):
    s = slow_server
    p = problem(START, GOAL, max_duration=10.0)
    c = PlannerClient(s.grpc_addr, timeout=60)
    policy = RetryPolicy(max_attempts=1000, initial_backoff=0.01, max_backoff=0.05)
    with Busy(s, samples=192) as busy:  # about 3 s of engine time, far beyond the 0.3 s budget
        t0 = time.monotonic()
        with pytest.raises(DeftError) as e:
            c.plan(p, samples=1, timeout=0.3, retry=policy, strategy="deft_first")
        took = time.monotonic() - t0
    # The real cause (the queue stayed full), within the budget, after several tries.
    assert e.value.code == grpc.StatusCode.RESOURCE_EXHAUSTED, e.value
    assert e.value.attempts >= 2
    assert took < 0.3 + 0.2, took
    assert busy.finished_ok()
    c.close()


def test_a_short_deadline_is_deadline_exceeded_and_the_server_drops_the_work(slow_server):
    s = slow_server
    dropped = metric(s.metrics(), "deft_engine_dropped_requests")
    with PlannerClient(s.grpc_addr) as c:
        t0 = time.monotonic()
        with pytest.raises(DeftError) as e:
            c.plan(problem(START, GOAL, max_duration=10.0), samples=128, timeout=0.25, strategy="deft_first")
        took = time.monotonic() - t0
    assert e.value.code == grpc.StatusCode.DEADLINE_EXCEEDED
    assert e.value.attempts == 1, "DEADLINE_EXCEEDED is not retried"
    assert took < 0.25 + 0.5, took
    # The engine let the 128 samples go (2 s of work) instead of finishing them for nobody.
    _wait_for(s, lambda m: metric(m, "deft_engine_dropped_requests") > dropped, "the drop", timeout=1.5)
    _wait_for(s, lambda m: metric(m, "deft_engine_active_samples") == 0, "an empty batch", timeout=1.5)


def _controller(*args, timeout=60):
    return subprocess.run([sys.executable, str(HERE.parent / "cell_controller.py"), *args],
                          capture_output=True, text=True, timeout=timeout)


def test_cell_controller_example(server, tmp_path):
    out = tmp_path / "traj.json"
    r = _controller("--addr", server.grpc_addr, "--json", "--seed", "7", "--out", str(out))
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["status"] == "PLAN_STATUS_FOUND" and s["controller_check_passed"] and s["attempts"] == 1
    traj = json.loads(out.read_text())
    assert len(traj["points"]) == s["points"] and traj["points"][0]["time_from_start"] == 0.0
    assert {p["positions"][6] for p in traj["points"]} == {0.785}, "joint 7 is locked in the demo"
    # A bad problem file: exit 2, the field named.
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"start": START, "goal": GOAL, "failures": [
        {"type": "velocity_range", "joint": 2, "min": 0.5, "max": 1.0}]}))
    r = _controller("--addr", server.grpc_addr, "--problem", str(bad))
    assert r.returncode == 2
    assert "INVALID_ARGUMENT" in r.stderr and "problem.failure.joints.failures[0].velocity_range" in r.stderr, r.stderr


def test_cell_controller_reports_an_unreachable_server():
    r = _controller("--addr", "127.0.0.1:9", "--wait-serving", "0.5", timeout=30)
    assert r.returncode == 2 and "not SERVING" in r.stderr, r.stderr


def test_streaming_to_a_1khz_controller_with_scaling(server):
    """A 1 ms sample period at half the velocity; Validate under the same factor."""
    p = problem(START, GOAL, max_duration=10.0)
    with PlannerClient(server.grpc_addr, timeout=20) as c:
        r = c.plan(p, seed=3, planner="rrt_connect", fallback=False,
                   max_velocity_scaling_factor=0.5, sample_period=0.001)
        assert r.status == pb.PLAN_STATUS_FOUND, r.message
        assert r.report.interpolation == "quintic" and r.report.max_velocity_scaling_factor == 0.5
        pts = r.trajectory.points
        assert all(abs(q.time_from_start - k * 0.001) < 1e-9 for k, q in enumerate(pts))
        assert c.validate(p, r.trajectory, max_velocity_scaling_factor=0.5).report.passed
        with pytest.raises(ValueError):
            c.plan(p, max_speed=0.5)
