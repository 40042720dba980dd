"""The ghz configurations under deploy/ghz/ are usable: each names a real method of the service, its
`data` is the protobuf JSON of that method's request (parsed by protobuf's own JSON mapping,
`json_format.ParseDict`, the mapping ghz applies through reflection: an unknown field or a bad enum
name fails), and a real server accepts the request (Plan answers with a trajectory, the shipped
Validate trajectory passes). (Python rather than a Rust test: protobuf's JSON mapping is already here,
where a Rust test needed prost-reflect, ~25 s of CPU in every clean build.)"""

from __future__ import annotations

import json

import pytest
from google.protobuf import json_format

from conftest import REPO
from deft_client import PlannerClient, pb

GHZ = REPO / "deploy" / "ghz"
CONFIGS = sorted(GHZ.glob("*.json"))


def test_there_are_configs_for_both_methods():
    calls = {json.loads(p.read_text())["call"] for p in CONFIGS}
    assert calls == {"deft.v1.Planner.Plan", "deft.v1.Planner.Validate"}, calls
    assert len(CONFIGS) >= 4


def test_an_unknown_field_or_enum_name_is_refused_by_the_parser():
    data = json.loads((GHZ / "plan.json").read_text())["data"]
    with pytest.raises(json_format.ParseError, match="nope"):
        json_format.ParseDict({**data, "nope": 1}, pb.PlanRequest())
    bad = {**data, "problem": {**data["problem"], "task": "TASK_FLYING"}}
    with pytest.raises(json_format.ParseError, match="TASK_FLYING"):
        json_format.ParseDict(bad, pb.PlanRequest())


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_each_config_is_a_request_the_server_accepts(server, path):
    cfg = json.loads(path.read_text())
    service, method = cfg["call"].rsplit(".", 1)
    desc = pb.DESCRIPTOR.services_by_name.get(service.rsplit(".", 1)[-1])
    assert desc is not None and desc.full_name == service, f"{path.name}: no service {service}"
    m = desc.methods_by_name.get(method)
    assert m is not None, f"{path.name}: no method {method}"
    request_type = {"Plan": pb.PlanRequest, "Validate": pb.ValidateRequest}[method]
    assert m.input_type.full_name == request_type.DESCRIPTOR.full_name
    req = json_format.ParseDict(cfg["data"], request_type())
    with PlannerClient(server.grpc_addr, timeout=30) as c:
        if method == "Plan":
            r = c.planner.Plan(req, timeout=30)
            # Answered with a trajectory; found, except the constrained load shape, which this server's
            # tiny test model need not solve (a trajectory comes back all the same: the best one tried).
            assert len(r.trajectory.points) >= 2, (path.name, r.status, r.message)
            if req.problem.task != pb.TASK_CONSTRAINED:
                assert r.status == pb.PLAN_STATUS_FOUND, (path.name, r.message)
        else:
            assert len(req.trajectory.points) == 50
            r = c.planner.Validate(req, timeout=30)
            assert r.report.passed, f"{path.name}: the shipped trajectory is valid"
