"""A 3D view of a trajectory — one self-contained HTML file (the arm's real surface, the
scene, the TCP path, a time slider, the failed checks of the validation report).

`write_view` runs `deft validate --view` on the trajectory rather than drawing the page here: the page's
data are the Rust forward kinematics, the real-surface points and the validator's report (which check
failed at which waypoint, link and object), and one implementation of those is enough. The binary is
in the container image and the runtime tree (`/opt/deft/bin/deft`); give it with `deft=` or
`DEFT_BIN`, else it is looked up on PATH.

    report = write_view("plan.html", answer.trajectory, {"start": s, "goal": g}, scene=cell)
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Any

from google.protobuf import json_format

from .client import trajectory_to_json

_TASKS = {0: "unconstrained", 1: "constrained"}


def _problem_file(problem: Any) -> dict[str, Any]:
    """The `--problem` file of `deft validate`: a dict in that shape as it is, or a `deft.v1.Problem`
    with a joint goal (a pose goal's joint goal is the answer's last point: pass the dict)."""
    if isinstance(problem, dict):
        return problem
    if len(problem.goal) == 0:
        raise ValueError("a pose-goal problem: give the problem file dict with the joint goal of the answer")
    d: dict[str, Any] = {"start": list(problem.start), "goal": list(problem.goal),
                         "task": _TASKS.get(problem.task, "unconstrained")}
    if problem.max_duration:
        d["max_duration"] = problem.max_duration
    if problem.HasField("failure"):
        f = problem.failure
        if f.WhichOneof("spec") == "xi":
            d["xi"] = list(f.xi.values)
        elif f.WhichOneof("spec") == "joints":
            d["failures"] = [_joint_failure(j) for j in f.joints.failures]
    return d


def _joint_failure(j: Any) -> dict[str, Any]:
    """A `deft.v1.JointFailure` as the problem file writes it."""
    kind = j.WhichOneof("kind")
    if kind == "locked_angle":
        return {"type": "locked", "joint": j.joint, "angle": j.locked_angle}
    if kind in ("position_range", "velocity_range"):
        r = getattr(j, kind)
        return {"type": kind, "joint": j.joint, "min": r.min, "max": r.max}
    if kind == "velocity_scale":
        return {"type": "velocity_scale", "joint": j.joint, "factor": j.velocity_scale}
    raise ValueError(f"joint failure of joint {j.joint} sets no kind")


def _scene_json(scene: Any) -> dict[str, Any] | None:
    if scene is None or isinstance(scene, dict):
        return scene
    return json_format.MessageToDict(scene, preserving_proto_field_name=True)


def find_deft(deft: str | os.PathLike | None = None) -> str:
    """The deft binary: `deft`, else $DEFT_BIN, else `deft` on PATH, else /opt/deft/bin/deft."""
    for c in (deft, os.environ.get("DEFT_BIN"), shutil.which("deft"), "/opt/deft/bin/deft"):
        if c and Path(c).is_file():
            return str(c)
    raise FileNotFoundError("no deft binary: pass deft=PATH or set DEFT_BIN")


def write_view(out: str | os.PathLike, trajectory: Any, problem: Any, *, scene: Any | None = None,
               deft: str | os.PathLike | None = None, env: dict[str, str] | None = None,
               timeout: float = 60.0) -> dict[str, Any]:
    """Write the view of `trajectory` (a `deft.v1.JointTrajectory` or its JSON dict) for `problem` (a
    problem-file dict or a `deft.v1.Problem`) among `scene` (a `deft.v1.Scene` or its JSON dict; by
    default the problem's inline scene) to `out`; returns the validation report (dict)."""
    if scene is None and not isinstance(problem, dict) and problem.HasField("scene"):
        scene = problem.scene
    traj = trajectory if isinstance(trajectory, dict) else trajectory_to_json(trajectory)
    with tempfile.TemporaryDirectory(prefix="deft-view-") as tmp:
        t, p = Path(tmp, "trajectory.json"), Path(tmp, "problem.json")
        t.write_text(json.dumps(traj))
        p.write_text(json.dumps(_problem_file(problem)))
        argv = [find_deft(deft), "validate", "--trajectory", str(t), "--problem", str(p),
                "--view", str(out), "--compact"]
        s = _scene_json(scene)
        if s is not None:
            sp = Path(tmp, "scene.json")
            sp.write_text(json.dumps(s))
            argv += ["--scene", str(sp)]
        r = subprocess.run(argv, capture_output=True, text=True, timeout=timeout,
                           env=None if env is None else {**os.environ, **env})
    if r.returncode not in (0, 1):  # 1: the trajectory is invalid, the view shows why
        raise RuntimeError(f"deft validate --view failed ({r.returncode}): {r.stderr.strip()}")
    return json.loads(r.stdout)
