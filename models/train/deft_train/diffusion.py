"""Noise schedule, inference timesteps, and the training objective (DESIGN.md §5, "training mirrors it").

Schedule (default): "squaredcos_cap_v2" — the cosine schedule of Nichol & Dhariwal as in diffusers and
Diffusion Policy: ᾱ(s) = cos²((s + 0.008)/1.008 · π/2), β_i = min(1 − ᾱ((i+1)/N)/ᾱ(i/N), 0.999) for
i = 0..N−1, ᾱ_t = Π_{i≤t} (1 − β_i); N = num_train_timesteps = 100. Computed in float64; the model card
carries the resulting `alphas_cumprod` table, which is what any other implementation must use.
"linear" (β evenly spaced from beta_start to beta_end) is available too.

Inference timesteps ("leading" spacing, diffusers' DDPM/DDIM default with steps_offset = 0):
    stride = N // K;  timesteps = [(K − 1 − i) · stride for i in 0..K−1]  (descending, ends at 0)
    prev(t) = t − stride;  ᾱ_prev = ᾱ[prev(t)] if prev(t) ≥ 0 else 1.0
e.g. N = 100, K = 25: 96, 92, …, 4, 0;  K = 5: 80, 60, 40, 20, 0.

Training step for a clean normalized trajectory x0 with ξ, τ: t ~ U{0..N−1}, ε ~ N(0, I),
x_t = sqrt(ᾱ_t) x0 + sqrt(1 − ᾱ_t) ε; inpaint the endpoints (waypoint 0 = (start positions, 0 velocity),
waypoint T−1 = (goal positions, 0 velocity), normalized); clamp x_t to the sample's normalized ξ; the model
predicts x0; the loss is the MSE over the entries that are not inpainted (waypoints 1..T−2, all channels).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import torch

SCHEDULES = ("squaredcos_cap_v2", "linear")


@dataclass
class ScheduleConfig:
    name: str = "squaredcos_cap_v2"
    num_train_timesteps: int = 100
    beta_start: float = 1e-4  # used by "linear" only
    beta_end: float = 2e-2  # used by "linear" only
    max_beta: float = 0.999  # cap of squaredcos_cap_v2

    def to_dict(self) -> dict:
        return asdict(self)


class NoiseSchedule:
    def __init__(self, cfg: ScheduleConfig | None = None):
        self.cfg = cfg or ScheduleConfig()
        n = self.cfg.num_train_timesteps
        if n < 1:
            raise ValueError(f"num_train_timesteps must be >= 1, got {n}")
        if self.cfg.name == "squaredcos_cap_v2":
            def abar(s):
                return math.cos((s + 0.008) / 1.008 * math.pi / 2) ** 2
            betas = np.array([min(1 - abar((i + 1) / n) / abar(i / n), self.cfg.max_beta) for i in range(n)],
                             dtype=np.float64)
        elif self.cfg.name == "linear":
            betas = np.linspace(self.cfg.beta_start, self.cfg.beta_end, n, dtype=np.float64)
        else:
            raise ValueError(f"schedule name {self.cfg.name!r} not in {SCHEDULES}")
        self.betas = betas
        self.alphas_cumprod = np.cumprod(1.0 - betas)

    @classmethod
    def from_card(cls, sched: dict) -> NoiseSchedule:
        """A schedule whose table is exactly the card's `alphas_cumprod` (what other implementations use)."""
        s = cls(ScheduleConfig(name=sched["name"], num_train_timesteps=int(sched["num_train_timesteps"]),
                               beta_start=sched.get("beta_start", 1e-4), beta_end=sched.get("beta_end", 2e-2),
                               max_beta=sched.get("max_beta", 0.999)))
        table = np.asarray(sched["alphas_cumprod"], dtype=np.float64)
        if table.shape != (s.num_train_timesteps,):
            raise ValueError(f"schedule.alphas_cumprod has {table.shape[0]} entries, "
                             f"num_train_timesteps is {s.num_train_timesteps}")
        s.alphas_cumprod = table
        s.betas = 1.0 - table / np.concatenate([[1.0], table[:-1]])
        return s

    @property
    def num_train_timesteps(self) -> int:
        return self.cfg.num_train_timesteps

    def alpha_cumprod(self, t) -> np.ndarray:
        """ᾱ_t for integer t (array ok); t < 0 gives 1.0 (the "final" ᾱ, set_alpha_to_one)."""
        t = np.asarray(t, dtype=np.int64)
        return np.where(t >= 0, self.alphas_cumprod[np.clip(t, 0, None)], 1.0)

    def to_card(self) -> dict:
        d = self.cfg.to_dict()
        d["betas"] = self.betas.tolist()
        d["alphas_cumprod"] = self.alphas_cumprod.tolist()
        return d


def inference_stride(num_train_timesteps: int, k: int) -> int:
    if not 1 <= k <= num_train_timesteps:
        raise ValueError(f"inference steps K must be in [1, {num_train_timesteps}], got {k}")
    return num_train_timesteps // k


def inference_timesteps(num_train_timesteps: int, k: int) -> list[int]:
    """Descending "leading" timesteps: (K−1−i)·(N // K), i = 0..K−1."""
    s = inference_stride(num_train_timesteps, k)
    return [(k - 1 - i) * s for i in range(k)]


def prev_timestep(t, num_train_timesteps: int, k: int):
    """t − N // K (never t − 1 when skipping); negative means "clean" (ᾱ_prev = 1)."""
    return np.asarray(t) - inference_stride(num_train_timesteps, k)


# --- training-side (torch) inpaint / clamp / loss ------------------------------------------------

def inpaint_torch(x: torch.Tensor, start: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    """x [B,T,2N]; start/goal normalized positions [B,N]. Endpoint velocities are set to 0."""
    n = start.shape[-1]
    x = x.clone()
    x[:, 0, :n] = start
    x[:, 0, n:] = 0.0
    x[:, -1, :n] = goal
    x[:, -1, n:] = 0.0
    return x


def clamp_bounds_torch(xi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """[B,4N] normalized ξ -> lower, upper [B,1,2N]."""
    n = xi.shape[-1] // 4
    lo = torch.cat([xi[:, :n], xi[:, 2 * n : 3 * n]], dim=-1)[:, None, :]
    hi = torch.cat([xi[:, n : 2 * n], xi[:, 3 * n :]], dim=-1)[:, None, :]
    return lo, hi


def clamp_torch(x: torch.Tensor, xi: torch.Tensor) -> torch.Tensor:
    lo, hi = clamp_bounds_torch(xi)
    return torch.clamp(x, lo, hi)


def loss_mask(horizon: int, channels: int, device=None) -> torch.Tensor:
    """1 on entries that are not inpainted (waypoints 1..T−2), 0 on the endpoints."""
    m = torch.ones(1, horizon, channels, device=device)
    m[:, 0] = 0.0
    m[:, -1] = 0.0
    return m


class DiffusionTrainer:
    """Builds the noisy, inpainted, clamped model input and the masked x0 loss."""

    def __init__(self, schedule: NoiseSchedule, device: torch.device | str = "cpu"):
        self.schedule = schedule
        self.device = torch.device(device)
        ac = torch.tensor(schedule.alphas_cumprod, dtype=torch.float32, device=self.device)
        self.sqrt_ac = ac.sqrt()
        self.sqrt_1m_ac = (1.0 - ac).sqrt()

    def noisy_input(self, x0: torch.Tensor, xi: torch.Tensor, t: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
        n = x0.shape[-1] // 2
        xt = self.sqrt_ac[t][:, None, None] * x0 + self.sqrt_1m_ac[t][:, None, None] * eps
        xt = inpaint_torch(xt, x0[:, 0, :n], x0[:, -1, :n])
        return clamp_torch(xt, xi)

    def loss(self, model, x0, xi, task_onehot, generator: torch.Generator | None = None,
             t: torch.Tensor | None = None, eps: torch.Tensor | None = None) -> torch.Tensor:
        """The masked x0 MSE alone ([`loss_terms`] without geometry or dropout)."""
        return self.loss_terms(model, x0, xi, task_onehot, generator, t=t, eps=eps)["loss"]

    def loss_terms(self, model, x0, xi, task_onehot, generator: torch.Generator | None = None,
                   geometry: GeometryLoss | None = None, weights: GeometryWeights | None = None,
                   t: torch.Tensor | None = None, eps: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """The training objective with the geometry terms and conditioning dropout: `loss` (what is
        minimized) and its parts (`mse`, `constraint`, `floor`, and the worst raw errors, for the log).

        `t` and `ε` are drawn from the generator in that order unless given; the dropout mask after
        them, only when dropout is on.
        """
        w = weights or GeometryWeights()
        b, horizon, c = x0.shape
        if t is None:
            t = torch.randint(0, self.schedule.num_train_timesteps, (b,), device=x0.device, generator=generator)
        if eps is None:
            eps = torch.randn(x0.shape, device=x0.device, generator=generator)
        xi_in, task_in = xi, task_onehot
        keep = torch.ones(b, device=x0.device)
        if w.cond_dropout > 0:
            drop = torch.rand(b, device=x0.device, generator=generator) < w.cond_dropout
            keep = (~drop).float()
            xi_in, task_in = xi * keep[:, None], task_onehot * keep[:, None]
        xt = self.noisy_input(x0, xi, t, eps)  # clamping always uses the real ξ (the sampler does)
        pred = model(xt, t, xi_in, task_in)
        mask = loss_mask(horizon, c, x0.device)
        mse = ((pred - x0) ** 2 * mask).sum() / (mask.sum() * b)
        out = {"mse": mse, "loss": mse}
        if geometry is not None and (w.constraint > 0 or w.floor > 0):
            constrained = task_onehot[:, 1] * keep  # a dropped sample does not know its task
            g = geometry.terms(pred, x0, constrained)
            # Weighted by ᾱ_t: what the sampler returns is the low-noise prediction, and at high noise the
            # exact geometry is not recoverable (its gradient there is mostly noise).
            at = self.sqrt_ac[t] ** 2
            n_c = constrained.sum().clamp_min(1.0)
            out["constraint"] = (g["constraint"] * at).sum() / n_c
            out["floor"] = (g["floor"] * at).mean()
            out["loss"] = mse + w.constraint * out["constraint"] + w.floor * out["floor"]
            sel = constrained > 0
            for k in ("plane_m", "line_m", "orientation"):
                out[k] = g[k][sel].median() if bool(sel.any()) else torch.tensor(float("nan"))
        return out


# --- geometry-aware terms (differentiable FK of the predicted x0) --------------------------------

@dataclass
class GeometryWeights:
    """Weights of the terms added to the x0 MSE. 0 turns a term off (the original recipe)."""

    constraint: float = 0.0  # constrained samples: (plane/ε_p)² + (line/ε_line)² + (orientation/ε_R)²
    floor: float = 0.0  # all samples: (floor penetration of a link's covering sphere / 1 cm)²
    cond_dropout: float = 0.0  # share of samples trained with ξ and τ zeroed (the unconditional branch)

    def to_dict(self) -> dict:
        return asdict(self)


class GeometryLoss:
    """The task geometry of the validator (`crates/core/src/validate`, EVALUATION.md §2) as soft terms.

    On the predicted x0's positions (denormalized), waypoints 1..T−2: for constrained samples the TCP
    height off the start's (ε_p = 1 cm), the in-plane distance from the start–goal segment (ε_line = 2 cm)
    and ‖R − R_start‖_F (ε_R = 0.1), each divided by its tolerance and squared; for every sample the depth
    by which a floor link's covering sphere, shrunk by its mean excess over the real surface, goes below
    the floor, per cm, squared. Start and goal poses come from the target's (inpainted) endpoints.
    """

    PLANE_TOL, LINE_TOL, ORIENT_TOL, FLOOR_SCALE = 0.01, 0.02, 0.1, 0.01

    def __init__(self, robot, device: torch.device | str = "cpu"):
        from .kinematics import Kinematics, RobotExtras

        ex = RobotExtras.load(robot)
        self.floor_links = [ln for ln in ex.floor_links if ln in ex.spheres]
        self.kin = Kinematics(robot, [ex.tcp_link, *self.floor_links])
        self.floor_z = ex.floor_z
        dev = torch.device(device)
        centres, radii, owner = [], [], []
        for i, ln in enumerate(self.floor_links):
            s = ex.spheres[ln]
            shrink = ex.mean_excess.get(ln, 0.0)
            centres.append(s[:, :3])
            radii.append(np.maximum(s[:, 3] - shrink, 0.0))
            owner += [i + 1] * len(s)  # index into the FK output (0 is the TCP)
        self.centres = torch.tensor(np.concatenate(centres), dtype=torch.float32, device=dev)  # [S, 3]
        self.radii = torch.tensor(np.concatenate(radii), dtype=torch.float32, device=dev)  # [S]
        self.owner = torch.tensor(owner, dtype=torch.long, device=dev)
        self.q_lo = torch.tensor(robot.q_lo, dtype=torch.float32, device=dev)
        self.q_span = torch.tensor(robot.q_hi - robot.q_lo, dtype=torch.float32, device=dev)

    def denormalize(self, p: torch.Tensor) -> torch.Tensor:
        return self.q_lo + (p + 1.0) * 0.5 * self.q_span

    def terms(self, pred: torch.Tensor, x0: torch.Tensor, constrained: torch.Tensor) -> dict[str, torch.Tensor]:
        """Per-sample terms [B]: `constraint` (0 for unconstrained samples), `floor`; and the raw worst
        errors (no gradient) for the log."""
        n = pred.shape[-1] // 2
        q = self.denormalize(pred[:, 1:-1, :n])  # [B, T-2, N]
        poses = self.kin.forward(q)  # [B, T-2, L, 4, 4]
        ends = self.kin.forward(self.denormalize(torch.stack([x0[:, 0, :n], x0[:, -1, :n]], dim=1)))[:, :, 0]
        s_pose, g_pose = ends[:, 0], ends[:, 1]  # [B, 4, 4]
        tcp = poses[:, :, 0]
        p = tcp[..., :3, 3]
        dz = p[..., 2] - s_pose[:, None, 2, 3]
        a, b = s_pose[:, :2, 3], g_pose[:, :2, 3]
        dvec = (b - a)[:, None, :]
        e = p[..., :2] - a[:, None, :]
        l2 = (dvec * dvec).sum(-1).clamp_min(1e-12)
        u = ((e * dvec).sum(-1) / l2).clamp(0.0, 1.0)
        line = (e - u[..., None] * dvec).pow(2).sum(-1).add(1e-12).sqrt()
        orient = (tcp[..., :3, :3] - s_pose[:, None, :3, :3]).pow(2).sum((-1, -2))
        c = (dz / self.PLANE_TOL).pow(2) + (line / self.LINE_TOL).pow(2) + orient / self.ORIENT_TOL**2
        constraint = c.mean(-1) * constrained
        # floor: sphere centres in the world, [B, T-2, S, 3]
        zrow = poses[:, :, :, 2, :][:, :, self.owner]  # the z rows of the sphere's link frames, [B, T-2, S, 4]
        z = (zrow[..., :3] * self.centres).sum(-1) + zrow[..., 3]
        pen = torch.relu(self.floor_z + self.radii - z) / self.FLOOR_SCALE
        floor = pen.pow(2).amax(-1).mean(-1)
        with torch.no_grad():
            worst = {
                "plane_m": dz.abs().amax(-1),
                "line_m": line.amax(-1),
                "orientation": orient.sqrt().amax(-1),
            }
        return {"constraint": constraint, "floor": floor, **worst}
