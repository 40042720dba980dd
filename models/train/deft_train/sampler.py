"""The numpy REFERENCE sampler (DESIGN.md §5, paper Algorithm 1). The Rust sampler must match it to 1e-4.

    x = initial_noise                                   (caller supplies it: N(0, I), [B, T, 2N])
    for i, t in enumerate(timesteps):                   (descending, see diffusion.inference_timesteps)
        x = clamp(inpaint(x))                           inpaint first, then clamp x to ξ
        x0_hat = denoiser(x, t, ξ, τ)
        x0_hat = inpaint(clamp(x0_hat))                 clamp first, then inpaint x0_hat
        x = step(x, x0_hat, t -> t − stride, step_noise[i])
    return x0_hat (of the last iteration)

inpaint: waypoint 0 <- (p(q_s), 0), waypoint T−1 <- (p(q_g), 0) (normalized positions, zero velocity).
clamp:   positions to [p(q_min), p(q_max)], velocities to [qd_min/qd_nom, qd_max/qd_nom], per joint.

Scheduler steps, with a_t = ᾱ[t], a_p = ᾱ[t − stride] (1.0 when t − stride < 0):
  DDPM (diffusers DDPMScheduler, prediction_type="sample", variance_type="fixed_small", skip-aware):
      α = a_t / a_p,  β = 1 − α
      mean = sqrt(a_p)·β/(1 − a_t) · x0_hat + sqrt(α)·(1 − a_p)/(1 − a_t) · x
      var  = max((1 − a_p)/(1 − a_t) · β, 1e-20)
      x'   = mean + sqrt(var) · noise     if t > 0, else mean
  DDIM (eta = 0 by default; sigma = eta·sqrt((1 − a_p)/(1 − a_t))·sqrt(1 − a_t/a_p)):
      eps = (x − sqrt(a_t)·x0_hat) / sqrt(1 − a_t)
      x'  = sqrt(a_p)·x0_hat + sqrt(1 − a_p − sigma²)·eps + sigma·noise
The step arithmetic is done in float64 and x is stored as float32 (the ONNX input type) after each step.
Noise is explicit: nothing here draws random numbers, so another implementation can be compared exactly.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from .diffusion import NoiseSchedule, inference_stride, inference_timesteps
from .normalization import Normalizer, clamp_bounds

SCHEDULERS = ("ddpm", "ddim")
Denoiser = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def inpaint(x: np.ndarray, start_norm: np.ndarray, goal_norm: np.ndarray) -> np.ndarray:
    """x [B,T,2N]; start/goal normalized positions [B,N]. Returns a copy; endpoint velocities are 0."""
    n = start_norm.shape[-1]
    x = np.array(x, dtype=np.float32, copy=True)
    x[:, 0, :n] = start_norm
    x[:, 0, n:] = 0.0
    x[:, -1, :n] = goal_norm
    x[:, -1, n:] = 0.0
    return x


def clamp(x: np.ndarray, xi_norm: np.ndarray) -> np.ndarray:
    lo, hi = clamp_bounds(xi_norm, x.shape[1])
    return np.clip(x, lo, hi).astype(np.float32)


def ddpm_step(x, x0_hat, t, t_prev, schedule: NoiseSchedule, noise=None) -> np.ndarray:
    """Skip-aware DDPM posterior step from t to t_prev (per-sample arrays [B] or scalars)."""
    b = x.shape[0]
    t = np.broadcast_to(np.asarray(t, dtype=np.int64), (b,))
    t_prev = np.broadcast_to(np.asarray(t_prev, dtype=np.int64), (b,))
    a_t = schedule.alpha_cumprod(t)[:, None, None]
    a_p = schedule.alpha_cumprod(t_prev)[:, None, None]
    alpha = a_t / a_p
    beta = 1.0 - alpha
    c_x0 = np.sqrt(a_p) * beta / (1.0 - a_t)
    c_xt = np.sqrt(alpha) * (1.0 - a_p) / (1.0 - a_t)
    out = c_x0 * x0_hat.astype(np.float64) + c_xt * x.astype(np.float64)
    var = np.maximum((1.0 - a_p) / (1.0 - a_t) * beta, 1e-20)
    has_noise = (t > 0)[:, None, None]
    if np.any(has_noise):
        if noise is None:
            raise ValueError("ddpm_step: noise is required for t > 0")
        out = out + np.where(has_noise, np.sqrt(var) * noise.astype(np.float64), 0.0)
    return out.astype(np.float32)


def ddim_step(x, x0_hat, t, t_prev, schedule: NoiseSchedule, noise=None, eta: float = 0.0) -> np.ndarray:
    b = x.shape[0]
    t = np.broadcast_to(np.asarray(t, dtype=np.int64), (b,))
    t_prev = np.broadcast_to(np.asarray(t_prev, dtype=np.int64), (b,))
    a_t = schedule.alpha_cumprod(t)[:, None, None]
    a_p = schedule.alpha_cumprod(t_prev)[:, None, None]
    x64, x0 = x.astype(np.float64), x0_hat.astype(np.float64)
    eps = (x64 - np.sqrt(a_t) * x0) / np.sqrt(1.0 - a_t)
    sigma = eta * np.sqrt((1.0 - a_p) / (1.0 - a_t)) * np.sqrt(1.0 - a_t / a_p)
    out = np.sqrt(a_p) * x0 + np.sqrt(np.maximum(1.0 - a_p - sigma**2, 0.0)) * eps
    if eta > 0:
        if noise is None:
            raise ValueError("ddim_step: noise is required when eta > 0")
        out = out + sigma * noise.astype(np.float64)
    return out.astype(np.float32)


def task_onehot(task_idx, n_tasks: int = 2) -> np.ndarray:
    task_idx = np.asarray(task_idx, dtype=np.int64)
    if np.any(task_idx < 0) or np.any(task_idx >= n_tasks):
        raise ValueError(f"task index must be in [0, {n_tasks}), got {task_idx.tolist()}")
    return np.eye(n_tasks, dtype=np.float32)[task_idx]


def sample(denoiser: Denoiser, start_norm, goal_norm, xi_norm, task_idx, initial_noise, schedule: NoiseSchedule,
           steps: int = 25, scheduler: str = "ddpm", step_noise=None, eta: float = 0.0,
           timesteps: Sequence[int] | None = None, n_tasks: int = 2, trace: bool = False):
    """Run the reference sampler on normalized inputs. Returns x0_hat [B,T,2N] (and the per-step x0_hat
    list when trace=True). `step_noise` [K,B,T,2N] is required for DDPM (entry i is used at step i when
    t_i > 0) and for DDIM with eta > 0."""
    if scheduler not in SCHEDULERS:
        raise ValueError(f"scheduler {scheduler!r} not in {SCHEDULERS}")
    n_train = schedule.num_train_timesteps
    stride = inference_stride(n_train, steps)
    ts = list(timesteps) if timesteps is not None else inference_timesteps(n_train, steps)
    x = np.asarray(initial_noise, dtype=np.float32)
    b, _, c = x.shape
    start_norm = np.asarray(start_norm, dtype=np.float32)
    goal_norm = np.asarray(goal_norm, dtype=np.float32)
    xi_norm = np.asarray(xi_norm, dtype=np.float32)
    for name, arr, shape in (("start", start_norm, (b, c // 2)), ("goal", goal_norm, (b, c // 2)),
                             ("embodiment", xi_norm, (b, 2 * c))):
        if arr.shape != shape:
            raise ValueError(f"sample: {name} has shape {arr.shape}, expected {shape}")
    needs_noise = scheduler == "ddpm" or eta > 0
    if needs_noise:
        if step_noise is None:
            raise ValueError(f"sample: step_noise [K,B,T,C] is required for {scheduler} (eta={eta})")
        step_noise = np.asarray(step_noise, dtype=np.float32)
        if step_noise.shape != (len(ts),) + x.shape:
            raise ValueError(f"sample: step_noise has shape {step_noise.shape}, expected {(len(ts),) + x.shape}")
    tau = task_onehot(task_idx, n_tasks)
    if tau.shape[0] != b:
        raise ValueError(f"sample: task has {tau.shape[0]} entries, batch is {b}")
    history = []
    x0_hat = None
    for i, t in enumerate(ts):
        x = clamp(inpaint(x, start_norm, goal_norm), xi_norm)
        t_arr = np.full((b,), t, dtype=np.int64)
        x0_hat = np.asarray(denoiser(x, t_arr, xi_norm, tau), dtype=np.float32)
        if x0_hat.shape != x.shape:
            raise ValueError(f"denoiser returned shape {x0_hat.shape}, expected {x.shape}")
        x0_hat = inpaint(clamp(x0_hat, xi_norm), start_norm, goal_norm)
        if trace:
            history.append(x0_hat)
        noise = step_noise[i] if needs_noise else None
        if scheduler == "ddpm":
            x = ddpm_step(x, x0_hat, t, t - stride, schedule, noise)
        else:
            x = ddim_step(x, x0_hat, t, t - stride, schedule, noise, eta)
    return (x0_hat, history) if trace else x0_hat


def sample_raw(denoiser: Denoiser, norm: Normalizer, q_start, q_goal, xi_raw, task_idx, initial_noise,
               schedule: NoiseSchedule, **kw):
    """Raw units in and out: returns (positions rad [B,T,N], velocities rad/s [B,T,N], x0_hat normalized)."""
    if kw.get("trace"):
        raise ValueError("sample_raw: use sample(..., trace=True) for the per-step trace")
    x0_hat = sample(denoiser, norm.pos(q_start), norm.pos(q_goal), norm.embodiment(xi_raw), task_idx, initial_noise,
                    schedule, **kw)
    pos, vel = norm.traj_inv(x0_hat)
    return pos, vel, x0_hat


class OnnxDenoiser:
    """Callable wrapper of an onnxruntime session over the §4 contract."""

    def __init__(self, path, intra_op_threads: int = 1):
        import onnxruntime as ort

        so = ort.SessionOptions()
        so.intra_op_num_threads = intra_op_threads
        so.inter_op_num_threads = 1
        self.session = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])

    def __call__(self, x, t, xi, task):
        return self.session.run(["x0"], {
            "sample": np.ascontiguousarray(x, dtype=np.float32),
            "timestep": np.ascontiguousarray(t, dtype=np.int64),
            "embodiment": np.ascontiguousarray(xi, dtype=np.float32),
            "task": np.ascontiguousarray(task, dtype=np.float32),
        })[0]


class TorchDenoiser:
    """Callable wrapper of a torch module (eval mode, no grad)."""

    def __init__(self, model):
        self.model = model.eval()

    def __call__(self, x, t, xi, task):
        import torch

        with torch.no_grad():
            return self.model(torch.from_numpy(np.ascontiguousarray(x, np.float32)),
                              torch.from_numpy(np.asarray(t, np.int64)),
                              torch.from_numpy(np.ascontiguousarray(xi, np.float32)),
                              torch.from_numpy(np.ascontiguousarray(task, np.float32))).numpy()
