"""The robot's joint names and nominal limits, read from the URDF (models/panda.urdf).

Nothing about the robot is written down in Python: the URDF is the single source of the joint names,
their order (document order of the movable joints) and the nominal position and velocity limits that
define the normalization of DESIGN.md §4.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import REPO_ROOT

DEFAULT_URDF = REPO_ROOT / "models" / "panda.urdf"
MOVABLE_TYPES = ("revolute", "prismatic")


class RobotError(ValueError):
    """The URDF is missing or does not describe the robot the pipeline expects."""


@dataclass(frozen=True)
class Robot:
    name: str
    joint_names: tuple[str, ...]
    q_lo: np.ndarray  # [N] nominal lower position limit, rad
    q_hi: np.ndarray  # [N] nominal upper position limit, rad
    qd_max: np.ndarray  # [N] nominal velocity limit (symmetric: [-qd_max, qd_max]), rad/s
    urdf_path: str

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def embodiment_dim(self) -> int:
        return 4 * self.n_joints

    @property
    def channels(self) -> int:
        return 2 * self.n_joints

    def nominal_embodiment(self) -> np.ndarray:
        """Raw ξ of the healthy robot: [q_lo, q_hi, -qd_max, qd_max]."""
        return np.concatenate([self.q_lo, self.q_hi, -self.qd_max, self.qd_max]).astype(np.float64)


def default_urdf_path() -> Path:
    env = os.environ.get("DEFT_URDF")
    return Path(env) if env else DEFAULT_URDF


def load_robot(urdf: str | os.PathLike | None = None, expected_joints: int | None = 7) -> Robot:
    """Parse `urdf` (default: $DEFT_URDF or models/panda.urdf) with xml.etree.

    Movable joints (revolute/prismatic) are taken in document order. Each needs
    `<limit lower=.. upper=.. velocity=..>` with lower < upper and velocity > 0.
    """
    path = Path(urdf) if urdf is not None else default_urdf_path()
    if not path.is_file():
        raise RobotError(f"URDF not found: {path} (set DEFT_URDF or pass --urdf)")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise RobotError(f"{path}: not valid XML: {e}") from e
    if root.tag != "robot":
        raise RobotError(f"{path}: root element is <{root.tag}>, expected <robot>")
    names, lo, hi, vel = [], [], [], []
    for joint in root.findall("joint"):
        if joint.get("type") not in MOVABLE_TYPES:
            continue
        jname = joint.get("name")
        if not jname:
            raise RobotError(f"{path}: a movable <joint> has no name")
        limit = joint.find("limit")
        if limit is None:
            raise RobotError(f"{path}: joint {jname}: missing <limit>")
        vals = {}
        for attr in ("lower", "upper", "velocity"):
            raw = limit.get(attr)
            if raw is None:
                raise RobotError(f"{path}: joint {jname}: <limit> has no '{attr}' attribute")
            try:
                vals[attr] = float(raw)
            except ValueError as e:
                raise RobotError(f"{path}: joint {jname}: limit {attr}={raw!r} is not a number") from e
        if not vals["lower"] < vals["upper"]:
            raise RobotError(f"{path}: joint {jname}: limit lower {vals['lower']} >= upper {vals['upper']}")
        if not vals["velocity"] > 0:
            raise RobotError(f"{path}: joint {jname}: limit velocity {vals['velocity']} must be > 0")
        names.append(jname)
        lo.append(vals["lower"])
        hi.append(vals["upper"])
        vel.append(vals["velocity"])
    if len(set(names)) != len(names):
        raise RobotError(f"{path}: duplicate joint names {names}")
    if expected_joints is not None and len(names) != expected_joints:
        raise RobotError(f"{path}: {len(names)} movable joints {names}, expected {expected_joints}")
    return Robot(
        name=root.get("name", ""),
        joint_names=tuple(names),
        q_lo=np.asarray(lo, dtype=np.float64),
        q_hi=np.asarray(hi, dtype=np.float64),
        qd_max=np.asarray(vel, dtype=np.float64),
        urdf_path=str(path),
    )
