"""Differentiable forward kinematics of the URDF chain, in torch, for the training losses.

The constraint loss (plane, line, orientation of the TCP) and the floor loss need link poses of the
denoised trajectory with gradients, batched over [B, T] configurations. The chain is read from the URDF
(`models/panda.urdf`), the TCP and floor links and the covering spheres from `<name>.robot.json`, as the
Rust side reads them; nothing about the robot is written here. A test compares it with `deft fk`.

Hand-written rather than a library: pytorch_kinematics would be a new dependency for twelve 4x4 products.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .robot import Robot


def _rpy_matrix(r: float, p: float, y: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def _origin(el) -> np.ndarray:
    o = el.find("origin")
    m = np.eye(4)
    if o is not None:
        xyz = [float(v) for v in o.get("xyz", "0 0 0").split()]
        rpy = [float(v) for v in o.get("rpy", "0 0 0").split()]
        m[:3, :3] = _rpy_matrix(*rpy)
        m[:3, 3] = xyz
    return m


@dataclass
class _Joint:
    parent: str
    child: str
    origin: np.ndarray  # [4, 4] parent_from_joint at q = 0
    axis: np.ndarray | None  # unit axis for a revolute joint, None when fixed
    index: int | None  # position in q


class Kinematics:
    """Link poses `world_from_link` for the links asked for, batched: q [..., N] -> [..., 4, 4]."""

    def __init__(self, robot: Robot, links: list[str]):
        root = ET.parse(robot.urdf_path).getroot()
        by_child: dict[str, _Joint] = {}
        for j in root.findall("joint"):
            name = j.get("name")
            typ = j.get("type")
            parent = j.find("parent").get("link")
            child = j.find("child").get("link")
            axis, index = None, None
            if typ in ("revolute", "continuous"):
                a = j.find("axis")
                axis = np.array([float(v) for v in (a.get("xyz") if a is not None else "1 0 0").split()])
                axis = axis / np.linalg.norm(axis)
                index = robot.joint_names.index(name)
            elif typ != "fixed":
                raise ValueError(f"{robot.urdf_path}: joint {name}: type {typ} is not supported by the FK loss")
            by_child[child] = _Joint(parent, child, _origin(j), axis, index)
        self.links = list(links)
        self.chains: list[list[_Joint]] = []
        for link in self.links:
            chain, cur = [], link
            while cur in by_child:
                chain.append(by_child[cur])
                cur = by_child[cur].parent
            if not chain:
                raise ValueError(f"{robot.urdf_path}: link {link} has no joint above it")
            self.chains.append(list(reversed(chain)))

    def forward(self, q: torch.Tensor) -> torch.Tensor:
        """q [..., N] (rad) -> [..., L, 4, 4] poses of `links` in the base frame."""
        shape = q.shape[:-1]
        eye = torch.eye(4, dtype=q.dtype, device=q.device).expand(*shape, 4, 4)
        done: dict[str, torch.Tensor] = {}
        out = []
        for chain in self.chains:
            m = eye
            for jt in chain:
                if jt.child in done:
                    m = done[jt.child]
                    continue
                o = torch.as_tensor(jt.origin, dtype=q.dtype, device=q.device)
                m = m @ o
                if jt.axis is not None:
                    m = m @ _axis_rotation(q[..., jt.index], jt.axis)
                done[jt.child] = m
            out.append(m)
        return torch.stack(out, dim=-3)


def _axis_rotation(angle: torch.Tensor, axis: np.ndarray) -> torch.Tensor:
    """[...] angles about a fixed unit axis -> [..., 4, 4] (Rodrigues)."""
    c, s = torch.cos(angle), torch.sin(angle)
    x, y, z = (float(v) for v in axis)
    one = torch.ones_like(c)
    zero = torch.zeros_like(c)
    t = 1 - c
    rows = [
        [t * x * x + c, t * x * y - s * z, t * x * z + s * y, zero],
        [t * x * y + s * z, t * y * y + c, t * y * z - s * x, zero],
        [t * x * z - s * y, t * y * z + s * x, t * z * z + c, zero],
        [zero, zero, zero, one],
    ]
    return torch.stack([torch.stack(r, dim=-1) for r in rows], dim=-2)


@dataclass
class RobotExtras:
    """What `<name>.robot.json` adds to the URDF for the losses: the TCP, floor links and their spheres."""

    tcp_link: str
    floor_z: float
    floor_links: list[str]
    spheres: dict[str, np.ndarray]  # link -> [S, 4] (x, y, z, r) in the link frame
    mean_excess: dict[str, float]  # link -> how far its spheres reach beyond the real surface on average, m

    @classmethod
    def load(cls, robot: Robot) -> RobotExtras:
        path = Path(robot.urdf_path).with_name(f"{robot.name}.robot.json")
        d = json.loads(path.read_text())
        env = d["environment"]
        spheres = {k: np.asarray(v, dtype=np.float64).reshape(-1, 4) for k, v in env["spheres"].items()}
        floor = d["floor"]
        excess = {k: float(v.get("beyond_surface_mean_m", 0.0)) for k, v in env.get("fit", {}).items()}
        return cls(d["tcp_link"], float(floor["z"]), list(floor["links"]), spheres, excess)
