"""The retry policy, exactly: against a fake deft.v1.Planner that refuses a set number of times (so the
attempts, the waits and the metadata are known), and the backoff formula itself."""

from __future__ import annotations

import random
import time
from concurrent import futures
from itertools import pairwise

import grpc
import pytest
from google.protobuf import any_pb2, duration_pb2
from google.rpc import code_pb2, error_details_pb2, status_pb2
from grpc_status import rpc_status

from deft_client import DeftError, PlannerClient, RetryPolicy, pb, pb_grpc, problem


class FakePlanner(pb_grpc.PlannerServicer):
    """Answers the first `refusals` Plan calls with `code` (and a RetryInfo of `hint` s), then OK."""

    def __init__(self, refusals: int, code=code_pb2.RESOURCE_EXHAUSTED, hint: float | None = 0.01):
        self.refusals = refusals
        self.code = code
        self.hint = hint
        self.calls = []

    def Plan(self, request, context):
        self.calls.append((dict(context.invocation_metadata()), context.time_remaining()))
        if len(self.calls) <= self.refusals:
            st = status_pb2.Status(code=self.code, message=f"refusal {len(self.calls)}")
            if self.hint is not None:
                detail = any_pb2.Any()
                ri = error_details_pb2.RetryInfo(retry_delay=duration_pb2.Duration(
                    seconds=int(self.hint), nanos=int((self.hint % 1) * 1e9)))
                detail.Pack(ri)
                st.details.append(detail)
            context.abort_with_status(rpc_status.to_status(st))
        return pb.PlanResponse(status=pb.PLAN_STATUS_FOUND, planner="fake", seed=request.options.seed)


@pytest.fixture
def fake():
    servers = []

    def start(planner: FakePlanner):
        srv = grpc.server(futures.ThreadPoolExecutor(max_workers=4))
        pb_grpc.add_PlannerServicer_to_server(planner, srv)
        port = srv.add_insecure_port("127.0.0.1:0")
        srv.start()
        servers.append(srv)
        return f"127.0.0.1:{port}"

    yield start
    for s in servers:
        s.stop(None)


P = problem([0.0] * 7, [0.1] * 7)


def test_refusals_are_retried_with_the_servers_hint_as_the_floor(fake):
    planner = FakePlanner(refusals=3, hint=0.01)
    sleeps = []
    policy = RetryPolicy(max_attempts=5, initial_backoff=0.004, max_backoff=1.0, rng=random.Random(1),
                         sleep=sleeps.append)
    with PlannerClient(fake(planner), retry=policy, timeout=5) as c:
        r = c.plan(P, seed=42, request_id="cell-7-move-3")
    assert r.planner == "fake" and r.seed == 42
    assert len(planner.calls) == 4 and c.last_attempts == 4
    assert len(sleeps) == 3
    # Ceilings 0.004, 0.008, 0.016: the first two waits are the hint, the third is jitter or the hint.
    assert sleeps[0] == sleeps[1] == 0.01
    assert 0.01 <= sleeps[2] <= 0.016
    # Every attempt carries the same request id and a deadline within the budget.
    assert {m["x-request-id"] for m, _ in planner.calls} == {"cell-7-move-3"}
    assert all(0 < left <= 5 + 0.01 for _, left in planner.calls)  # grpc-timeout rounds up


def test_gives_up_after_max_attempts_with_the_last_error(fake):
    planner = FakePlanner(refusals=100, hint=None)
    sleeps = []
    with PlannerClient(fake(planner), retry=RetryPolicy(max_attempts=4, sleep=sleeps.append)) as c:
        with pytest.raises(DeftError) as e:
            c.plan(P)
    assert e.value.code == grpc.StatusCode.RESOURCE_EXHAUSTED
    assert e.value.attempts == 4 and len(planner.calls) == 4 and len(sleeps) == 3
    assert "refusal 4" in e.value.details and e.value.retry_delay is None


@pytest.mark.parametrize("code", [code_pb2.INVALID_ARGUMENT, code_pb2.INTERNAL, code_pb2.DEADLINE_EXCEEDED])
def test_other_codes_are_not_retried(fake, code):
    planner = FakePlanner(refusals=1, code=code)
    with PlannerClient(fake(planner), retry=RetryPolicy(sleep=lambda d: None)) as c:
        with pytest.raises(DeftError) as e:
            c.plan(P)
    assert e.value.code.value[0] == code and e.value.attempts == 1 and len(planner.calls) == 1


def test_unavailable_is_retried(fake):
    planner = FakePlanner(refusals=2, code=code_pb2.UNAVAILABLE, hint=None)
    with PlannerClient(fake(planner), retry=RetryPolicy(initial_backoff=0.001, sleep=lambda d: None)) as c:
        assert c.plan(P).planner == "fake"
    assert len(planner.calls) == 3


def test_a_wait_past_the_deadline_is_not_slept(fake):
    """A hint longer than the budget left: give up at once with the real cause, without sleeping."""
    planner = FakePlanner(refusals=100, hint=5.0)
    sleeps = []
    with PlannerClient(fake(planner), retry=RetryPolicy(sleep=sleeps.append), timeout=1.0) as c:
        t0 = time.monotonic()
        with pytest.raises(DeftError) as e:
            c.plan(P)
    assert time.monotonic() - t0 < 0.5
    assert e.value.code == grpc.StatusCode.RESOURCE_EXHAUSTED and e.value.retry_delay == 5.0
    assert sleeps == [] and len(planner.calls) == 1


def test_the_budget_covers_every_attempt(fake):
    """Real sleeps: the call ends within its budget, and each attempt's deadline is what is left."""
    planner = FakePlanner(refusals=1000, hint=None)
    policy = RetryPolicy(max_attempts=1000, initial_backoff=0.02, max_backoff=0.05)
    with PlannerClient(fake(planner), retry=policy) as c:
        t0 = time.monotonic()
        with pytest.raises(DeftError):
            c.plan(P, timeout=0.4)
        took = time.monotonic() - t0
    assert took < 0.4 + 0.15, took
    lefts = [left for _, left in planner.calls]
    assert len(lefts) >= 3 and lefts[0] <= 0.4 + 0.01 and lefts[-1] < lefts[0] - 0.2
    assert all(b <= a + 0.01 for a, b in pairwise(lefts)), "a later attempt got more time"


def test_backoff_grows_exponentially_up_to_the_cap():
    class Top(random.Random):
        def uniform(self, a, b):  # the top of the jitter range
            return b

    p = RetryPolicy(initial_backoff=0.1, multiplier=2.0, max_backoff=1.0, rng=Top())
    assert [p.backoff(n) for n in range(1, 7)] == pytest.approx([0.1, 0.2, 0.4, 0.8, 1.0, 1.0])
    assert p.backoff(1, hint=0.3) == 0.3 and p.backoff(5, hint=0.3) == 1.0
    jittered = RetryPolicy(initial_backoff=0.1, max_backoff=1.0, rng=random.Random(3))
    waits = [jittered.backoff(4) for _ in range(200)]
    assert 0 <= min(waits) and max(waits) <= 0.8 and len(set(waits)) > 150, "full jitter over [0, 0.8]"


def test_a_token_is_sent_as_a_bearer_header_on_every_attempt(fake, tmp_path):
    planner = FakePlanner(refusals=1, hint=0.001)
    policy = RetryPolicy(max_attempts=3, initial_backoff=0.001, sleep=lambda _: None)
    token_file = tmp_path / "tokens"
    token_file.write_text("# cell 7\n\n  cell-7f3a9c2e41d8b6aa  \nsecond-token-ignored-here\n")
    with PlannerClient(fake(planner), retry=policy, timeout=5, token_file=str(token_file)) as c:
        c.plan(P, seed=1)
    assert [m.get("authorization") for m, _ in planner.calls] == ["Bearer cell-7f3a9c2e41d8b6aa"] * 2
    planner = FakePlanner(refusals=0)
    with PlannerClient(fake(planner), timeout=5) as c:
        c.plan(P, seed=1)
    assert "authorization" not in planner.calls[0][0]
