"""Normalization of DESIGN.md §4, shared by the dataset reader, training, the sampler and the model card.

With the robot's nominal limits q_lo, q_hi, qd_max (per joint):

    position  p = 2 (q - q_lo) / (q_hi - q_lo) - 1        (nominal range -> [-1, 1])
    velocity  v = qd / qd_max                              (nominal range -> [-1, 1])
    ξ = [q_min, q_max, qd_min, qd_max] -> [p(q_min), p(q_max), v(qd_min), v(qd_max)]

A trajectory tensor is [..., T, 2N]: per waypoint N positions then N velocities. Computation is done in
float64 and the result returned as float32 (what the ONNX model takes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Normalizer:
    q_lo: np.ndarray
    q_hi: np.ndarray
    qd_max: np.ndarray

    def __post_init__(self):
        for name in ("q_lo", "q_hi", "qd_max"):
            object.__setattr__(self, name, np.asarray(getattr(self, name), dtype=np.float64))
        n = self.q_lo.shape
        if self.q_lo.ndim != 1 or self.q_hi.shape != n or self.qd_max.shape != n:
            raise ValueError(
                f"normalization limits must be 1-D of equal length: q_lo {self.q_lo.shape}, "
                f"q_hi {self.q_hi.shape}, qd_max {self.qd_max.shape}"
            )
        if not np.all(self.q_hi > self.q_lo):
            raise ValueError(f"normalization: q_hi must exceed q_lo per joint (q_lo={self.q_lo}, q_hi={self.q_hi})")
        if not np.all(self.qd_max > 0):
            raise ValueError(f"normalization: qd_max must be > 0 per joint (qd_max={self.qd_max})")

    @classmethod
    def from_robot(cls, robot) -> Normalizer:
        return cls(robot.q_lo, robot.q_hi, robot.qd_max)

    @property
    def n_joints(self) -> int:
        return int(self.q_lo.shape[0])

    # --- positions and velocities -------------------------------------------------------------
    def pos(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=np.float64)
        return (2.0 * (q - self.q_lo) / (self.q_hi - self.q_lo) - 1.0).astype(np.float32)

    def pos_inv(self, p) -> np.ndarray:
        p = np.asarray(p, dtype=np.float64)
        return (self.q_lo + (p + 1.0) * 0.5 * (self.q_hi - self.q_lo)).astype(np.float32)

    def vel(self, qd) -> np.ndarray:
        return (np.asarray(qd, dtype=np.float64) / self.qd_max).astype(np.float32)

    def vel_inv(self, v) -> np.ndarray:
        return (np.asarray(v, dtype=np.float64) * self.qd_max).astype(np.float32)

    # --- trajectories [..., T, 2N] -------------------------------------------------------------
    def traj(self, positions, velocities) -> np.ndarray:
        return np.concatenate([self.pos(positions), self.vel(velocities)], axis=-1)

    def traj_inv(self, x) -> tuple[np.ndarray, np.ndarray]:
        x = np.asarray(x)
        n = self.n_joints
        if x.shape[-1] != 2 * n:
            raise ValueError(f"trajectory last dimension is {x.shape[-1]}, expected {2 * n}")
        return self.pos_inv(x[..., :n]), self.vel_inv(x[..., n:])

    # --- embodiment ξ [..., 4N] ----------------------------------------------------------------
    def embodiment(self, xi) -> np.ndarray:
        xi = np.asarray(xi, dtype=np.float64)
        n = self.n_joints
        if xi.shape[-1] != 4 * n:
            raise ValueError(f"embodiment last dimension is {xi.shape[-1]}, expected {4 * n}")
        return np.concatenate(
            [self.pos(xi[..., :n]), self.pos(xi[..., n : 2 * n]),
             self.vel(xi[..., 2 * n : 3 * n]), self.vel(xi[..., 3 * n :])],
            axis=-1,
        )

    def embodiment_inv(self, e) -> np.ndarray:
        e = np.asarray(e, dtype=np.float64)
        n = self.n_joints
        return np.concatenate(
            [self.pos_inv(e[..., :n]), self.pos_inv(e[..., n : 2 * n]),
             self.vel_inv(e[..., 2 * n : 3 * n]), self.vel_inv(e[..., 3 * n :])],
            axis=-1,
        )

    def to_card(self) -> dict:
        return {"q_lo": self.q_lo.tolist(), "q_hi": self.q_hi.tolist(), "qd_max": self.qd_max.tolist()}


def clamp_bounds(xi_norm: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-entry lower/upper bounds [..., T, 2N] from a normalized ξ [..., 4N].

    Positions are clamped to [p(q_min), p(q_max)], velocities to [qd_min/qd_max_nom, qd_max/qd_max_nom].
    """
    xi_norm = np.asarray(xi_norm, dtype=np.float32)
    n = xi_norm.shape[-1] // 4
    lo = np.concatenate([xi_norm[..., :n], xi_norm[..., 2 * n : 3 * n]], axis=-1)
    hi = np.concatenate([xi_norm[..., n : 2 * n], xi_norm[..., 3 * n :]], axis=-1)
    shape = xi_norm.shape[:-1] + (horizon, 2 * n)
    return np.broadcast_to(lo[..., None, :], shape), np.broadcast_to(hi[..., None, :], shape)
