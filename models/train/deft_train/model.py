"""The denoiser: a 1-D temporal conditional UNet after Chi et al., Diffusion Policy (ConditionalUnet1D).

Conv1d residual blocks (Conv1d -> GroupNorm -> Mish, twice) whose hidden features are modulated by FiLM
(per-channel scale and bias computed from the conditioning vector), two down-samplings and two
up-samplings with skip connections (so the horizon must be a multiple of 4), a 1x1 output conv.

Conditioning vector = concat[ MLP(ξ_normalized), τ one-hot, MLP(sinusoidal(timestep)) ]. The ξ MLP lives
inside the model, so the exported graph takes normalized ξ directly (DESIGN.md §4).

forward(sample [B,T,2N] f32, timestep [B] i64, embodiment [B,4N] f32, task [B,K] f32) -> x0 [B,T,2N].
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from itertools import pairwise

import torch
import torch.nn as nn


@dataclass
class ModelConfig:
    horizon: int = 64
    n_joints: int = 7
    n_tasks: int = 2
    down_dims: tuple[int, ...] = (32, 64, 128)  # ~1.24M params with kernel 5
    kernel_size: int = 5
    n_groups: int = 8
    timestep_embed_dim: int = 64  # sinusoidal embedding width; its MLP is 4x wide then back
    embodiment_embed_dim: int = 64  # output width of the ξ MLP
    embodiment_hidden_dim: int = 128
    no_conditioning: bool = False  # ablation DEFT-NoConditioning: ξ and τ are zeroed inside the model

    def __post_init__(self):
        self.down_dims = tuple(int(d) for d in self.down_dims)
        if len(self.down_dims) != 3:
            raise ValueError(f"down_dims must have 3 entries (two down-samplings), got {self.down_dims}")
        if self.horizon % 4 != 0 or self.horizon < 4:
            raise ValueError(f"horizon must be a positive multiple of 4 (two down-samplings), got {self.horizon}")
        for d in self.down_dims:
            if d % self.n_groups:
                raise ValueError(f"down_dims entry {d} is not divisible by n_groups={self.n_groups}")
        if self.kernel_size % 2 == 0:
            raise ValueError(f"kernel_size must be odd, got {self.kernel_size}")
        if self.timestep_embed_dim % 2:
            raise ValueError(f"timestep_embed_dim must be even, got {self.timestep_embed_dim}")

    @property
    def channels(self) -> int:
        return 2 * self.n_joints

    @property
    def embodiment_dim(self) -> int:
        return 4 * self.n_joints

    @property
    def cond_dim(self) -> int:
        return self.embodiment_embed_dim + self.n_tasks + self.timestep_embed_dim

    def to_dict(self) -> dict:
        d = asdict(self)
        d["down_dims"] = list(self.down_dims)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> ModelConfig:
        known = {f for f in cls.__dataclass_fields__}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"model config: unknown fields {sorted(unknown)}")
        return cls(**d)


class SinusoidalPosEmb(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        half = dim // 2
        freqs = torch.exp(torch.arange(half, dtype=torch.float32) * -(math.log(10000.0) / (half - 1)))
        self.register_buffer("freqs", freqs, persistent=False)

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        e = t.to(torch.float32)[:, None] * self.freqs[None, :]
        return torch.cat([e.sin(), e.cos()], dim=-1)


class Conv1dBlock(nn.Module):
    def __init__(self, c_in: int, c_out: int, k: int, n_groups: int):
        super().__init__()
        self.block = nn.Sequential(nn.Conv1d(c_in, c_out, k, padding=k // 2), nn.GroupNorm(n_groups, c_out), nn.Mish())

    def forward(self, x):
        return self.block(x)


class ConditionalResidualBlock1D(nn.Module):
    """Two conv blocks; FiLM (scale, bias) from the conditioning vector after the first; residual 1x1."""

    def __init__(self, c_in: int, c_out: int, cond_dim: int, k: int, n_groups: int):
        super().__init__()
        self.blocks = nn.ModuleList([Conv1dBlock(c_in, c_out, k, n_groups), Conv1dBlock(c_out, c_out, k, n_groups)])
        self.c_out = c_out
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * c_out))
        self.residual_conv = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x, cond):
        out = self.blocks[0](x)
        film = self.cond_encoder(cond).unsqueeze(-1)  # [B, 2C, 1]
        scale, bias = film[:, : self.c_out], film[:, self.c_out :]
        out = scale * out + bias
        out = self.blocks[1](out)
        return out + self.residual_conv(x)


class Downsample1d(nn.Module):
    def __init__(self, dim):
        super().__init__()
        self.conv = nn.Conv1d(dim, dim, 3, 2, 1)

    def forward(self, x):
        return self.conv(x)


class Upsample1d(nn.Module):
    def __init__(self, dim):
        super().__init__()
        self.conv = nn.ConvTranspose1d(dim, dim, 4, 2, 1)

    def forward(self, x):
        return self.conv(x)


class TemporalUnet(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        k, g, cd = cfg.kernel_size, cfg.n_groups, cfg.cond_dim
        tdim = cfg.timestep_embed_dim
        self.timestep_encoder = nn.Sequential(
            SinusoidalPosEmb(tdim), nn.Linear(tdim, 4 * tdim), nn.Mish(), nn.Linear(4 * tdim, tdim)
        )
        self.embodiment_encoder = nn.Sequential(
            nn.Linear(cfg.embodiment_dim, cfg.embodiment_hidden_dim), nn.Mish(),
            nn.Linear(cfg.embodiment_hidden_dim, cfg.embodiment_embed_dim),
        )
        dims = [cfg.channels, *cfg.down_dims]
        in_out = list(pairwise(dims))
        self.down = nn.ModuleList()
        for i, (ci, co) in enumerate(in_out):
            last = i == len(in_out) - 1
            self.down.append(nn.ModuleList([
                ConditionalResidualBlock1D(ci, co, cd, k, g),
                ConditionalResidualBlock1D(co, co, cd, k, g),
                Downsample1d(co) if not last else nn.Identity(),
            ]))
        mid = cfg.down_dims[-1]
        self.mid = nn.ModuleList([ConditionalResidualBlock1D(mid, mid, cd, k, g),
                                  ConditionalResidualBlock1D(mid, mid, cd, k, g)])
        self.up = nn.ModuleList()
        # As in Chi et al.: both up levels upsample; the full-resolution skip of the first level is unused.
        for ci, co in reversed(in_out[1:]):
            self.up.append(nn.ModuleList([
                ConditionalResidualBlock1D(2 * co, ci, cd, k, g),
                ConditionalResidualBlock1D(ci, ci, cd, k, g),
                Upsample1d(ci),
            ]))
        start = cfg.down_dims[0]
        self.final = nn.Sequential(Conv1dBlock(start, start, k, g), nn.Conv1d(start, cfg.channels, 1))

    def forward(self, sample: torch.Tensor, timestep: torch.Tensor, embodiment: torch.Tensor,
                task: torch.Tensor) -> torch.Tensor:
        if self.cfg.no_conditioning:
            embodiment = embodiment * 0.0
            task = task * 0.0
        cond = torch.cat([self.embodiment_encoder(embodiment), task, self.timestep_encoder(timestep)], dim=-1)
        x = sample.transpose(1, 2)  # [B, C, T]
        skips = []
        for res1, res2, down in self.down:
            x = res2(res1(x, cond), cond)
            skips.append(x)
            x = down(x)
        for m in self.mid:
            x = m(x, cond)
        for res1, res2, up in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            x = res2(res1(x, cond), cond)
            x = up(x)
        return self.final(x).transpose(1, 2)


class GuidedUnet(nn.Module):
    """Classifier-free guidance inside the graph (Ho & Salimans 2022), so the exported contract is unchanged.

    x0 = x0(∅) + w · (x0(ξ, τ) − x0(∅)), where ∅ is ξ and τ zeroed (the inputs a model trained with
    conditioning dropout saw for its unconditional share). w = 1 is the conditional model (exported
    without this wrapper), w = 0 the unconditional one, w > 1 pushes further along what ξ and τ change.
    One forward pass over the doubled batch.
    """

    def __init__(self, model: TemporalUnet, scale: float):
        super().__init__()
        self.model = model
        self.cfg = model.cfg
        self.scale = float(scale)

    def forward(self, sample, timestep, embodiment, task):
        b = sample.shape[0]
        out = self.model(torch.cat([sample, sample]), torch.cat([timestep, timestep]),
                         torch.cat([embodiment, embodiment * 0.0]), torch.cat([task, task * 0.0]))
        cond, uncond = out[:b], out[b:]
        return uncond + self.scale * (cond - uncond)


def count_params(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
