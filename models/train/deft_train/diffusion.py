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
        b, horizon, c = x0.shape
        if t is None:
            t = torch.randint(0, self.schedule.num_train_timesteps, (b,), device=x0.device, generator=generator)
        if eps is None:
            eps = torch.randn(x0.shape, device=x0.device, generator=generator)
        xt = self.noisy_input(x0, xi, t, eps)
        pred = model(xt, t, xi, task_onehot)
        mask = loss_mask(horizon, c, x0.device)
        return ((pred - x0) ** 2 * mask).sum() / (mask.sum() * b)
