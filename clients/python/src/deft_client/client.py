"""A client of the DEFT planning service for a robot cell controller.

- **Deadlines.** Every call has a time budget (`timeout`, seconds): the whole call, retries included,
  ends within it. Each attempt is sent with the time that is left as its gRPC deadline (the server
  drops the work when it passes), and no backoff sleep runs past it.
- **Back-pressure.** A server with a full queue answers RESOURCE_EXHAUSTED at once (with a
  `google.rpc.RetryInfo` hint). Such calls, and UNAVAILABLE ones (a pod starting or draining; with
  several pods the next attempt may reach another), are retried with exponential backoff and full
  jitter: attempt n waits uniform(0, min(max_backoff, initial · multiplier^(n−1))), at least the server's
  hint, never past the deadline. Nothing else is retried (INVALID_ARGUMENT names the bad fields, see
  `DeftError.field_violations`; DEADLINE_EXCEEDED means the budget is spent).
- **Load balancing.** `round_robin=True` with a `dns:///` target (a headless Service) spreads calls over
  every pod's address; see deploy/README.md.
"""

from __future__ import annotations

import random
import time
import uuid
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import grpc
from google.protobuf import json_format
from google.rpc import error_details_pb2
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_status import rpc_status

from . import stubs
from .meshes import read_mesh

pb, pb_grpc = stubs.load()

PLANNER_SERVICE = "deft.v1.Planner"
RETRYABLE = frozenset({grpc.StatusCode.RESOURCE_EXHAUSTED, grpc.StatusCode.UNAVAILABLE})


@dataclass
class RetryPolicy:
    """Exponential backoff with full jitter (see the module's doc)."""

    max_attempts: int = 6
    initial_backoff: float = 0.05
    max_backoff: float = 2.0
    multiplier: float = 2.0
    retry_codes: frozenset = RETRYABLE
    honor_retry_info: bool = True
    rng: random.Random = field(default_factory=random.Random)
    sleep: Callable[[float], None] = time.sleep

    def backoff(self, attempt: int, hint: float | None = None) -> float:
        """The wait before attempt `attempt + 1` (attempt counts from 1)."""
        ceiling = min(self.max_backoff, self.initial_backoff * self.multiplier ** (attempt - 1))
        wait = self.rng.uniform(0.0, ceiling)
        if hint is not None and self.honor_retry_info:
            wait = max(wait, hint)
        return wait


NO_RETRY = RetryPolicy(max_attempts=1)


class DeftError(Exception):
    """A call that failed: the gRPC code, the server's message, and the rich details it sent."""

    def __init__(self, code: grpc.StatusCode, details: str, *, attempts: int, elapsed: float,
                 method: str, request_id: str, cause: grpc.RpcError | None = None):
        self.code = code
        self.details = details
        self.attempts = attempts
        self.elapsed = elapsed
        self.method = method
        self.request_id = request_id
        self.field_violations: list[tuple[str, str]] = []
        self.retry_delay: float | None = None
        if cause is not None:
            self.field_violations, self.retry_delay = error_details(cause)
        super().__init__(
            f"{method}: {code.name}: {details} (after {attempts} attempt(s), {elapsed:.3f} s, "
            f"request id {request_id})"
        )


# PlanOptions' motion fields (MoveIt's scaling factors, then the output sample period).
MOTION_OPTIONS = ("max_velocity_scaling_factor", "max_acceleration_scaling_factor",
                  "max_jerk_scaling_factor", "sample_period")


def error_details(err: grpc.RpcError) -> tuple[list[tuple[str, str]], float | None]:
    """The google.rpc.BadRequest field violations and the RetryInfo delay of a failed call."""
    violations: list[tuple[str, str]] = []
    delay = None
    try:
        status = rpc_status.from_call(err)
    except (ValueError, AttributeError):
        status = None
    for detail in status.details if status is not None else []:
        if detail.Is(error_details_pb2.BadRequest.DESCRIPTOR):
            br = error_details_pb2.BadRequest()
            detail.Unpack(br)
            violations += [(v.field, v.description) for v in br.field_violations]
        elif detail.Is(error_details_pb2.RetryInfo.DESCRIPTOR):
            ri = error_details_pb2.RetryInfo()
            detail.Unpack(ri)
            delay = ri.retry_delay.seconds + ri.retry_delay.nanos / 1e9
    return violations, delay


# --- problems as the `deft validate --problem` file describes them ----------------------------------

TASKS = {"unconstrained": pb.TASK_UNCONSTRAINED, "constrained": pb.TASK_CONSTRAINED}
PLANNERS = {
    "auto": pb.PLANNER_AUTO,
    "deft": pb.PLANNER_DEFT,
    "rrt_connect": pb.PLANNER_RRT_CONNECT,
    "cartesian": pb.PLANNER_CARTESIAN,
}

# PlanOptions.strategy (with planner "auto"); None leaves it unset: the server's default, the cascade.
STRATEGIES = {
    None: pb.STRATEGY_UNSPECIFIED,
    "cascade": pb.STRATEGY_CASCADE,
    "deft_first": pb.STRATEGY_DEFT_FIRST,
    "best": pb.STRATEGY_BEST,
}


def joint_failure(f: dict[str, Any]) -> Any:
    """One failure of the problem file (`{"type": "locked", "joint": 3, "angle": -2.0}`, ...)."""
    kind = f.get("type")
    j = int(f["joint"])
    if kind == "locked":
        return pb.JointFailure(joint=j, locked_angle=float(f["angle"]))
    if kind == "position_range":
        return pb.JointFailure(joint=j, position_range=pb.Range(min=f["min"], max=f["max"]))
    if kind == "velocity_range":
        return pb.JointFailure(joint=j, velocity_range=pb.Range(min=f["min"], max=f["max"]))
    if kind == "velocity_scale":
        return pb.JointFailure(joint=j, velocity_scale=float(f["factor"]))
    raise ValueError(f"failure type {kind!r}: expected locked, position_range, velocity_range or velocity_scale")


def _task(task: str) -> int:
    if task not in TASKS:
        raise ValueError(f"task {task!r}: expected one of {sorted(TASKS)}")
    return TASKS[task]


def failure(failures: Iterable[dict] | None = None, xi: Iterable[float] | None = None) -> Any | None:
    """A `deft.v1.Failure` from per-joint failures or a raw ξ (None: the healthy robot)."""
    if failures is not None and xi is not None:
        raise ValueError("give the failure as `failures` or as `xi`, not both")
    if failures is None and xi is None:
        return None
    f = pb.Failure()
    if failures is not None:
        f.joints.failures.extend(joint_failure(x) for x in failures)
    else:
        f.xi.values.extend(xi)
    return f


def problem(start: Iterable[float], goal: Iterable[float] | None = None, *,
            failures: Iterable[dict] | None = None, xi: Iterable[float] | None = None,
            task: str = "unconstrained", max_duration: float | None = None,
            pose_goal: Any | None = None, scene: Any | None = None, scene_id: str | None = None,
            attached: Iterable[Any] = ()) -> Any:
    """A `deft.v1.Problem` from the fields of the problem file; the goal as joints (`goal`) or as a
    TCP pose (`pose_goal`, see `pose_goal()`); the world: an inline `scene` (see `scene()`), a stored
    one by `scene_id` (both: the stored objects plus the inline ones), objects held at the TCP
    (`attached`, see `attached()`)."""
    if (goal is None) == (pose_goal is None):
        raise ValueError("give exactly one of `goal` (joints) and `pose_goal`")
    p = pb.Problem(start=list(start), goal=list(goal or []), task=_task(task))
    f = failure(failures, xi)
    if f is not None:
        p.failure.CopyFrom(f)
    if max_duration is not None:
        p.max_duration = max_duration
    if pose_goal is not None:
        p.pose_goal.CopyFrom(pose_goal)
    if scene is not None:
        p.scene.CopyFrom(scene)
    if scene_id:
        p.scene_id = scene_id
    p.attached.extend(attached)
    return p


# --- poses, scenes, sequences ----------------------------------------------------


def pose(position: Iterable[float], orientation: Iterable[float] = (0.0, 0.0, 0.0, 1.0)) -> Any:
    """A `deft.v1.Pose`: position in metres, unit quaternion x, y, z, w (robot base frame)."""
    return pb.Pose(position=list(position), orientation=list(orientation))


def pose_goal(position: Iterable[float], orientation: Iterable[float] = (0.0, 0.0, 0.0, 1.0), *,
              position_tolerance: float = 0.0, orientation_tolerance: float = 0.0,
              free_yaw: bool = False) -> Any:
    """A `deft.v1.PoseGoal` for the TCP (tolerances 0: the server's 1 mm and 0.01 rad)."""
    return pb.PoseGoal(pose=pose(position, orientation), position_tolerance=position_tolerance,
                       orientation_tolerance=orientation_tolerance, free_yaw=free_yaw)


def mesh(vertices: Iterable[float] | None = None, triangles: Iterable[int] | None = None, *,
         file: str | None = None, scale: float = 1.0) -> Any:
    """A `deft.v1.Mesh`: flat `vertices` (x, y, z per vertex, m) and `triangles` (3 indices each), or
    read from an STL / OBJ `file` (its coordinates times `scale`: 0.001 for millimetres)."""
    if file is not None:
        if vertices is not None or triangles is not None:
            raise ValueError("give a file or vertices and triangles, not both")
        vertices, triangles = read_mesh(file, scale)
    if vertices is None or triangles is None:
        raise ValueError("a mesh needs vertices and triangles (or a file)")
    return pb.Mesh(vertices=list(vertices), triangles=list(triangles))


def _shape(msg: Any, box: Iterable[float] | None, sphere: float | None,
           cylinder: tuple[float, float] | None, mesh: Any | None = None) -> Any:
    given = [x is not None for x in (box, sphere, cylinder, mesh)]
    if sum(given) != 1:
        raise ValueError("give exactly one shape: box=(x, y, z) full extents, sphere=radius, "
                         "cylinder=(radius, height), mesh=deft_client.mesh(...)")
    if box is not None:
        msg.box.size.extend(box)
    elif sphere is not None:
        msg.sphere.radius = sphere
    elif cylinder is not None:
        msg.cylinder.radius, msg.cylinder.height = cylinder
    else:
        msg.mesh.CopyFrom(mesh)
    return msg


def collision_object(id: str, position: Iterable[float], orientation: Iterable[float] = (0.0, 0.0, 0.0, 1.0),
                     *, box: Iterable[float] | None = None, sphere: float | None = None,
                     cylinder: tuple[float, float] | None = None, mesh: Any | None = None) -> Any:
    """A `deft.v1.CollisionObject` at a pose (base frame) with one shape (`mesh`: see `mesh()`)."""
    o = pb.CollisionObject(id=id, pose=pose(position, orientation))
    return _shape(o, box, sphere, cylinder, mesh)


def attached(id: str, position_in_tcp: Iterable[float] = (0.0, 0.0, 0.0),
             orientation_in_tcp: Iterable[float] = (0.0, 0.0, 0.0, 1.0), *,
             box: Iterable[float] | None = None, sphere: float | None = None,
             cylinder: tuple[float, float] | None = None, mesh: Any | None = None) -> Any:
    """A `deft.v1.AttachedObject`: a part held at the TCP (pose in the TCP frame)."""
    o = pb.AttachedObject(id=id, pose_in_tcp=pose(position_in_tcp, orientation_in_tcp))
    return _shape(o, box, sphere, cylinder, mesh)


def scene(objects: Iterable[Any], padding: float = 0.0) -> Any:
    """A `deft.v1.Scene` (at most 256 objects, ids unique; `padding` m added to every object)."""
    return pb.Scene(objects=list(objects), padding=padding)


def scene_from_json(d: dict[str, Any]) -> Any:
    """A scene from its JSON shape (the proto's JSON, the `--scene` file of `deft plan`)."""
    return json_format.ParseDict(d, pb.Scene())


def segment(goal: Iterable[float] | None = None, *, pose_goal: Any | None = None,
            task: str = "unconstrained", max_duration: float | None = None,
            hold_seconds: float = 0.0) -> Any:
    """One motion of a PlanSequence: a joint `goal` or a `pose_goal`, its task, its longest
    duration, and how long to rest at its goal before the next one."""
    if (goal is None) == (pose_goal is None):
        raise ValueError("give exactly one of `goal` (joints) and `pose_goal`")
    s = pb.SequenceSegment(goal=list(goal or []), task=_task(task), hold_seconds=hold_seconds)
    if pose_goal is not None:
        s.pose_goal.CopyFrom(pose_goal)
    if max_duration is not None:
        s.max_duration = max_duration
    return s


def sequence_has_scenes() -> bool:
    """Whether this proto's PlanSequenceRequest carries a scene (`scene`, `scene_id`)."""
    return "scene_id" in pb.PlanSequenceRequest.DESCRIPTOR.fields_by_name


def problem_from_file(d: dict[str, Any]) -> Any:
    return problem(d["start"], d["goal"], failures=d.get("failures"), xi=d.get("xi"),
                   task=d.get("task", "unconstrained"), max_duration=d.get("max_duration"))


def trajectory_to_json(t: Any) -> dict[str, Any]:
    """The trajectory JSON file format (ROS JointTrajectory-shaped, times in seconds)."""
    points = []
    for p in t.points:
        point = {"positions": list(p.positions), "time_from_start": p.time_from_start}
        if p.velocities:
            point["velocities"] = list(p.velocities)
        if p.accelerations:
            point["accelerations"] = list(p.accelerations)
        points.append(point)
    return {"joint_names": list(t.joint_names), "points": points}


def trajectory_from_json(d: dict[str, Any]) -> Any:
    t = pb.JointTrajectory(joint_names=d.get("joint_names", []))
    for p in d["points"]:
        t.points.add(positions=p["positions"], velocities=p.get("velocities", []),
                     accelerations=p.get("accelerations", []), time_from_start=p["time_from_start"])
    return t


def to_dict(msg: Any) -> dict[str, Any]:
    return json_format.MessageToDict(msg, preserving_proto_field_name=True)


# --- the client ----------------------------------------------------------------------------------


def read_token_file(path: str) -> str:
    """The first token of a token file (one per line; blank lines and `#` comments skipped)."""
    with open(path, encoding="utf-8") as f:
        for line in f:
            t = line.strip()
            if t and not t.startswith("#"):
                return t
    raise ValueError(f"{path}: no token in it")


class PlannerClient:
    """deft.v1.Planner and grpc.health.v1.Health over one channel.

    target: `host:port`, or `dns:///deft-headless.ns.svc.cluster.local:50051` with `round_robin=True`
    for client-side balancing over every pod. `timeout` is the default budget of a call (seconds).
    `token` (or the first token of `token_file`): sent as `authorization: Bearer <token>` on every
    call, for a server started with `--auth-token-file`.
    """

    def __init__(self, target: str, *, timeout: float = 10.0, retry: RetryPolicy | None = None,
                 round_robin: bool = False, credentials: grpc.ChannelCredentials | None = None,
                 options: list[tuple[str, Any]] | None = None, token: str | None = None,
                 token_file: str | None = None):
        import json  # noqa: PLC0415

        opts = list(options or [])
        # Keepalive so that a dead pod's connection is noticed; the server's limits are the defaults.
        opts += [("grpc.keepalive_time_ms", 30_000), ("grpc.keepalive_timeout_ms", 10_000),
                 ("grpc.max_receive_message_length", 16 * 1024 * 1024)]
        if round_robin:
            opts.append(("grpc.service_config",
                         json.dumps({"loadBalancingConfig": [{"round_robin": {}}]})))
        # Retries are this client's own (with the deadline budget), not the channel's.
        opts.append(("grpc.enable_retries", 0))
        self.target = target
        self.timeout = timeout
        self.retry = retry or RetryPolicy()
        if credentials is not None:
            self.channel = grpc.secure_channel(target, credentials, options=opts)
        else:
            self.channel = grpc.insecure_channel(target, options=opts)
        if token is None and token_file is not None:
            token = read_token_file(token_file)
        self.auth = (("authorization", f"Bearer {token.strip()}"),) if token else ()
        self.planner = pb_grpc.PlannerStub(self.channel)
        self.health_stub = health_pb2_grpc.HealthStub(self.channel)
        self.last_attempts = 0

    def close(self) -> None:
        self.channel.close()

    def __enter__(self) -> PlannerClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _call(self, method: str, rpc: Callable, request: Any, timeout: float | None,
              retry: RetryPolicy | None, request_id: str | None = None) -> Any:
        policy = retry or self.retry
        budget = self.timeout if timeout is None else timeout
        rid = request_id or uuid.uuid4().hex
        t0 = time.monotonic()
        deadline = t0 + budget
        attempt = 0
        while True:
            attempt += 1
            self.last_attempts = attempt
            left = deadline - time.monotonic()
            if left <= 0:
                raise DeftError(grpc.StatusCode.DEADLINE_EXCEEDED, "time budget spent before the call",
                                attempts=attempt - 1, elapsed=time.monotonic() - t0, method=method,
                                request_id=rid)
            try:
                return rpc(request, timeout=left, metadata=(("x-request-id", rid),) + self.auth)
            except grpc.RpcError as e:
                code = e.code()
                elapsed = time.monotonic() - t0
                err = DeftError(code, e.details() or "", attempts=attempt, elapsed=elapsed,
                                method=method, request_id=rid, cause=e)
                if code not in policy.retry_codes or attempt >= policy.max_attempts:
                    raise err from e
                wait = policy.backoff(attempt, err.retry_delay)
                if time.monotonic() + wait >= deadline:
                    raise err from e  # waiting would spend the budget: report the real cause
                policy.sleep(wait)

    # --- the RPCs ---

    @staticmethod
    def _options(samples: int | None, seed: int | None, planner: str, fallback: bool, refine: bool,
                 strategy: str | None, motion: dict[str, float] | None = None) -> Any:
        opts = pb.PlanOptions(fallback=fallback, refine=refine, planner=PLANNERS[planner],
                              strategy=STRATEGIES[strategy])
        if samples is not None:
            opts.samples = samples
        if seed is not None:
            opts.seed = seed
        # Max_velocity_scaling_factor, max_acceleration_scaling_factor,
        # max_jerk_scaling_factor (each in (0, 1]) and sample_period (s); None: the server's.
        for name, value in (motion or {}).items():
            if name not in MOTION_OPTIONS:
                raise ValueError(f"unknown motion option {name!r}: expected one of {MOTION_OPTIONS}")
            if value is not None:
                setattr(opts, name, float(value))
        return opts

    def plan(self, problem: Any, *, samples: int | None = None, seed: int | None = None,
             planner: str = "auto", fallback: bool = True, refine: bool = True,
             strategy: str | None = None, scene: Any | None = None, scene_id: str | None = None,
             attached: Iterable[Any] = (),
             timeout: float | None = None, retry: RetryPolicy | None = None,
             request_id: str | None = None, **motion: float) -> Any:
        """Plan one motion. `scene` / `scene_id` / `attached` set the problem's world (on a copy);
        the answer names the stored scene and version used (`scene_id`, `scene_version`), and for
        a pose goal the joint goal chosen (`goal`, `pose_goal_solution`). `motion`: the scaling
        factors and `sample_period` of `MOTION_OPTIONS` (e.g. `sample_period=0.001` for libfranka)."""
        if scene is not None or scene_id or attached:
            p = pb.Problem()
            p.CopyFrom(problem)
            if scene is not None:
                p.scene.CopyFrom(scene)
            if scene_id:
                p.scene_id = scene_id
            p.attached.extend(attached)
            problem = p
        opts = self._options(samples, seed, planner, fallback, refine, strategy, motion)
        req = pb.PlanRequest(problem=problem, options=opts)
        return self._call("Plan", self.planner.Plan, req, timeout, retry, request_id)

    def plan_sequence(self, start: Iterable[float], segments: Iterable[Any], *,
                      failures: Iterable[dict] | None = None, xi: Iterable[float] | None = None,
                      scene: Any | None = None, scene_id: str | None = None,
                      samples: int | None = None, seed: int | None = None, planner: str = "auto",
                      fallback: bool = True, refine: bool = True, strategy: str | None = None,
                      timeout: float | None = None, retry: RetryPolicy | None = None,
                      request_id: str | None = None, **motion: float) -> Any:
        """PlanSequence: `segments` (see `segment()`) from `start`, each from where the last ended,
        at rest. The answer: the joined `trajectory`, one `segments[i]` result each (status,
        planner, report, first/last point, goal, pose_goal_solution), `failed_segment` when one
        could not be planned. A scene needs a server whose PlanSequenceRequest has one
        (`sequence_has_scenes()`); otherwise `scene`/`scene_id` raise ValueError."""
        req = pb.PlanSequenceRequest(start=list(start), segments=list(segments),
                                     options=self._options(samples, seed, planner, fallback, refine,
                                                           strategy, motion))
        f = failure(failures, xi)
        if f is not None:
            req.failure.CopyFrom(f)
        if scene is not None or scene_id:
            if not sequence_has_scenes():
                raise ValueError("this deft.v1 proto's PlanSequenceRequest has no scene fields")
            if scene is not None:
                req.scene.CopyFrom(scene)
            if scene_id:
                req.scene_id = scene_id
        return self._call("PlanSequence", self.planner.PlanSequence, req, timeout, retry, request_id)

    def validate(self, problem: Any, trajectory: Any, *, tolerances: dict[str, float] | None = None,
                 segments: Iterable[tuple[int, int, str]] = (),
                 timeout: float | None = None, retry: RetryPolicy | None = None,
                 **scaling: float) -> Any:
        """Validate a trajectory against a problem (its scene fields included: the answer names the
        stored scene version checked against); `segments` (first point, last point, task) also
        checks each span on its own (`segment_reports`)."""
        req = pb.ValidateRequest(problem=problem, trajectory=trajectory,
                                 tolerances=pb.Tolerances(**(tolerances or {})))
        for name, value in scaling.items():
            if name not in MOTION_OPTIONS[:3]:
                raise ValueError(f"unknown scaling factor {name!r}: expected one of {MOTION_OPTIONS[:3]}")
            if value is not None:
                setattr(req, name, float(value))
        for first, last, task in segments:
            req.segments.add(first_point=first, last_point=last, task=_task(task))
        return self._call("Validate", self.planner.Validate, req, timeout, retry)

    # --- stored scenes ---

    def put_scene(self, id: str, scene: Any, *, timeout: float | None = None) -> Any:
        """Store `scene` as the next version of `id`; the answer's `version` (1 for a new id)."""
        return self._call("PutScene", self.planner.PutScene, pb.PutSceneRequest(id=id, scene=scene),
                          timeout, None)

    def get_scene(self, id: str, *, timeout: float | None = None) -> Any:
        """The current version of a stored scene (`id`, `version`, `scene`); NOT_FOUND if absent."""
        return self._call("GetScene", self.planner.GetScene, pb.GetSceneRequest(id=id), timeout, None)

    def list_scenes(self, *, timeout: float | None = None) -> list[Any]:
        """Every stored scene's `id`, `version` and `objects` count, by id."""
        r = self._call("ListScenes", self.planner.ListScenes, pb.ListScenesRequest(), timeout, None)
        return list(r.scenes)

    def delete_scene(self, id: str, *, timeout: float | None = None) -> Any:
        """Remove a stored scene; the answer's `version` is the one removed. NOT_FOUND if absent."""
        return self._call("DeleteScene", self.planner.DeleteScene, pb.DeleteSceneRequest(id=id),
                          timeout, None)

    def model_info(self, *, timeout: float | None = None) -> Any:
        return self._call("GetModelInfo", self.planner.GetModelInfo, pb.GetModelInfoRequest(),
                          timeout, None)

    def health(self, service: str = PLANNER_SERVICE, *, timeout: float = 3.0) -> str:
        """SERVING, NOT_SERVING, ... as the server reports it (no retries)."""
        r = self._call("Health.Check", self.health_stub.Check,
                       health_pb2.HealthCheckRequest(service=service), timeout, NO_RETRY)
        return health_pb2.HealthCheckResponse.ServingStatus.Name(r.status)

    def wait_until_serving(self, timeout: float = 60.0, service: str = PLANNER_SERVICE) -> None:
        """Block until the service reports SERVING (the model is loaded and warm)."""
        end = time.monotonic() + timeout
        last = "no answer"
        while time.monotonic() < end:
            try:
                last = self.health(service, timeout=min(2.0, max(0.05, end - time.monotonic())))
                if last == "SERVING":
                    return
            except DeftError as e:
                last = e.code.name
            time.sleep(0.1)
        raise TimeoutError(f"{self.target}: not SERVING after {timeout} s (last: {last})")
