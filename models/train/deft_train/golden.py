"""Golden fixture for the Rust sampler's parity test (DESIGN.md §4 "Golden vectors").

    python -m deft_train.golden [--out-dir ../../tests/fixtures]

Builds a TINY denoiser (seeded, T = 16, ~59k parameters, briefly trained on synthetic data: see
tiny_bundle for why not left at random init), exports it to
tests/fixtures/tiny-denoiser.onnx with its model card tiny-denoiser.json (same card format as the shipped
model), and writes tests/fixtures/golden-sampler.json: cases with raw start/goal/ξ/task, explicit initial
and per-step noise, the timesteps, and the reference sampler's output (normalized x0_hat and denormalized
positions/velocities). The Rust sampler, run with the same ONNX file, inputs and noise, must agree to 1e-4.

Float values are written as the shortest decimal that round-trips in float32: parse them as f32.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from . import REPO_ROOT, set_threads
from .card import card_normalizer, card_schedule, load_card, sha256_file
from .dataset import synthetic_samples
from .diffusion import DiffusionTrainer, NoiseSchedule, ScheduleConfig, inference_stride, inference_timesteps
from .export import export_bundle
from .model import ModelConfig, TemporalUnet, count_params
from .normalization import Normalizer
from .robot import Robot, load_robot
from .sampler import OnnxDenoiser, sample

GOLDEN_SCHEMA = "deft-golden-sampler/1"
FIXTURES = REPO_ROOT / "tests" / "fixtures"
TINY_CONFIG = dict(horizon=16, down_dims=(8, 16, 32), kernel_size=3, n_groups=8, timestep_embed_dim=16,
                   embodiment_embed_dim=16, embodiment_hidden_dim=32)
TINY_HORIZON_S = 5.0
MODEL_SEED = 1234
TRAIN_STEPS = 300
TOLERANCE = 1e-4


def f32(a) -> list:
    """Nested lists of the shortest float32 round-trip decimals."""
    a = np.asarray(a, dtype=np.float32)
    if a.ndim == 0:
        return float(np.format_float_positional(a, unique=True, trim="0"))
    if a.ndim > 1:
        return [f32(v) for v in a]
    return [float(np.format_float_positional(v, unique=True, trim="0")) for v in a]


def tiny_bundle(robot: Robot, train_steps: int = TRAIN_STEPS) -> tuple[dict, TemporalUnet]:
    """The tiny denoiser: seeded init, then `train_steps` AdamW steps on seeded synthetic data (seconds).

    Why trained at all: a randomly initialized UNet is a chaotic map under the 25-step sampler (a 1e-6
    relative change of the initial noise moved the K=25 DDPM output by 2e-4, and float32 instead of
    float64 step arithmetic by 1.3e-4), so a correct float32 Rust sampler could miss 1e-4. After a few
    hundred steps the denoiser is contractive like a real one (the same perturbation moves it ~1e-6).
    """
    g = torch.Generator().manual_seed(MODEL_SEED)
    torch.manual_seed(MODEL_SEED)
    cfg = ModelConfig(n_joints=robot.n_joints, **TINY_CONFIG)
    model = TemporalUnet(cfg)
    sc = ScheduleConfig()
    norm = Normalizer.from_robot(robot)
    data = synthetic_samples(robot, 2048, cfg.horizon, TINY_HORIZON_S, seed=MODEL_SEED)
    x = torch.from_numpy(norm.traj(data["positions"], data["velocities"]))
    xi = torch.from_numpy(norm.embodiment(data["embodiment"]))
    task = torch.nn.functional.one_hot(torch.from_numpy(data["task"].astype(np.int64)), cfg.n_tasks).float()
    trainer = DiffusionTrainer(NoiseSchedule(sc))
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    loss = float("nan")
    model.train()
    for _ in range(train_steps):
        idx = torch.randint(0, len(x), (128,), generator=g)
        lt = trainer.loss(model, x[idx], xi[idx], task[idx], generator=g)
        opt.zero_grad()
        lt.backward()
        opt.step()
        loss = float(lt.detach())
    model.eval()
    bundle = {
        "ema": model.state_dict(), "model_config": cfg.to_dict(), "schedule_config": sc.to_dict(),
        "params": count_params(model), "robot": robot.name, "joint_names": list(robot.joint_names),
        "normalization": {"q_lo": robot.q_lo.tolist(), "q_hi": robot.q_hi.tolist(), "qd_max": robot.qd_max.tolist()},
        "horizon_s": TINY_HORIZON_S, "dt": TINY_HORIZON_S / (cfg.horizon - 1),
        "provenance": {"note": f"tiny fixture model: torch.manual_seed({MODEL_SEED}) init, {train_steps} AdamW steps "
                               f"(lr 3e-3, batch 128) on 2048 synthetic min-jerk samples; for the Rust sampler parity "
                               f"test only, not a planner", "final_train_loss": loss,
                       "generator": "python -m deft_train.golden"},
    }
    return bundle, model


def draw_problem(robot: Robot, rng: np.random.Generator, kind: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Raw (ξ, q_start, q_goal) for one sample. kinds: healthy, locked, one_sided, reduced."""
    q_min, q_max = robot.q_lo.copy(), robot.q_hi.copy()
    qd_min, qd_max = -robot.qd_max.copy(), robot.qd_max.copy()
    if kind == "locked":
        j = 3
        q_min[j] = q_max[j] = np.round(rng.uniform(robot.q_lo[j], robot.q_hi[j]), 4)
        qd_min[1], qd_max[1] = -0.5, 0.5
    elif kind == "one_sided":
        j = 4
        qd_min[j], qd_max[j] = 0.0, 1.2
        q_min[0], q_max[0] = -0.5, 1.0
    elif kind == "one_sided_neg":
        qd_min[5], qd_max[5] = -0.8, 0.0
        q_min[2], q_max[2] = 0.2, 0.3
    elif kind == "reduced":
        q_min[1], q_max[1] = -0.3, 0.9
        q_min[6], q_max[6] = 1.0, 1.0  # locked joint 7
        qd_min[2], qd_max[2] = -0.3, 0.3
    elif kind != "healthy":
        raise ValueError(kind)
    qs = rng.uniform(q_min, q_max)
    qg = rng.uniform(q_min, q_max)
    # one-sided velocity ranges: the goal must lie on the allowed side
    qg = np.where(qd_min >= 0, np.maximum(qg, qs), qg)
    qg = np.where(qd_max <= 0, np.minimum(qg, qs), qg)
    xi = np.concatenate([q_min, q_max, qd_min, qd_max])
    return xi.astype(np.float32), qs.astype(np.float32), qg.astype(np.float32)


CASES = [
    # name, scheduler, K, per-sample kinds, tasks, trace
    ("ddpm_k5", "ddpm", 5, ["healthy", "locked", "one_sided"], [0, 1, 0], True),
    ("ddim_k5", "ddim", 5, ["one_sided_neg", "locked", "reduced"], [1, 0, 1], True),
    ("ddpm_k3_uneven_stride", "ddpm", 3, ["reduced", "one_sided", "healthy"], [0, 0, 1], True),
    ("ddpm_k25", "ddpm", 25, ["locked", "one_sided", "reduced"], [1, 1, 0], False),
    ("ddim_k25", "ddim", 25, ["healthy", "one_sided_neg", "locked", "one_sided"], [0, 1, 1, 0], False),
]


def make_case(name, scheduler, k, kinds, tasks, trace, card, denoiser, robot, seed) -> dict:
    rng = np.random.default_rng(seed)
    norm, schedule = card_normalizer(card), card_schedule(card)
    b, horizon, c = len(kinds), card["horizon"], 2 * card["n_joints"]
    probs = [draw_problem(robot, rng, kd) for kd in kinds]
    xi = np.stack([p[0] for p in probs])
    qs = np.stack([p[1] for p in probs])
    qg = np.stack([p[2] for p in probs])
    init = rng.standard_normal((b, horizon, c)).astype(np.float32)
    step_noise = rng.standard_normal((k, b, horizon, c)).astype(np.float32) if scheduler == "ddpm" else None
    # Inputs go through the same float32 round trip as the JSON (what Rust reads).
    xi, qs, qg, init = (np.asarray(f32(a), np.float32) for a in (xi, qs, qg, init))
    if step_noise is not None:
        step_noise = np.asarray(f32(step_noise), np.float32)
    ts = inference_timesteps(schedule.num_train_timesteps, k)
    stride = inference_stride(schedule.num_train_timesteps, k)
    x0, hist = sample(denoiser, norm.pos(qs), norm.pos(qg), norm.embodiment(xi), tasks, init, schedule, steps=k,
                      scheduler=scheduler, step_noise=step_noise, trace=True)
    pos, vel = norm.traj_inv(x0)
    case = {
        "name": name, "scheduler": scheduler, "steps": k, "eta": 0.0, "batch": b, "problem_kinds": kinds,
        "timesteps": ts, "prev_timesteps": [t - stride for t in ts],
        "q_start": f32(qs), "q_goal": f32(qg), "embodiment": f32(xi), "task": list(tasks),
        "normalized": {"q_start": f32(norm.pos(qs)), "q_goal": f32(norm.pos(qg)),
                       "embodiment": f32(norm.embodiment(xi))},
        "initial_noise": f32(init),
        "step_noise": f32(step_noise) if step_noise is not None else None,
        "expected": {"x0_hat": f32(x0), "positions": f32(pos), "velocities": f32(vel)},
    }
    if trace:
        case["expected"]["x0_hat_per_step"] = f32(np.stack(hist))
    return case


def run_case(case: dict, card: dict, denoiser) -> dict:
    """Re-run one golden case with the reference sampler (used by the test)."""
    norm, schedule = card_normalizer(card), card_schedule(card)
    qs, qg, xi = (np.asarray(case[k], np.float32) for k in ("q_start", "q_goal", "embodiment"))
    noise = None if case["step_noise"] is None else np.asarray(case["step_noise"], np.float32)
    x0, hist = sample(denoiser, norm.pos(qs), norm.pos(qg), norm.embodiment(xi), case["task"],
                      np.asarray(case["initial_noise"], np.float32), schedule, steps=case["steps"],
                      scheduler=case["scheduler"], step_noise=noise, eta=case["eta"], timesteps=case["timesteps"],
                      trace=True)
    pos, vel = norm.traj_inv(x0)
    return {"x0_hat": x0, "positions": pos, "velocities": vel, "x0_hat_per_step": np.stack(hist)}


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m deft_train.golden", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out-dir", default=str(FIXTURES))
    p.add_argument("--urdf", default=None)
    p.add_argument("--seed", type=int, default=7, help="seed of the golden inputs and noise")
    p.add_argument("--train-steps", type=int, default=TRAIN_STEPS)
    a = p.parse_args(argv)
    set_threads(1)
    out = Path(a.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    robot = load_robot(a.urdf)
    bundle, model = tiny_bundle(robot, a.train_steps)
    onnx_path, card_path = out / "tiny-denoiser.onnx", out / "tiny-denoiser.json"
    card = export_bundle(bundle, model, onnx_path, card_path, "tiny-denoiser", default_steps=5)
    # keep the fixture reproducible byte for byte: no timestamps
    card["provenance"]["export"].pop("exported_at", None)
    card["provenance"]["export"].pop("export_s", None)
    card_path.write_text(json.dumps(card, indent=1) + "\n")
    card = load_card(card_path)
    den = OnnxDenoiser(onnx_path, intra_op_threads=1)
    cases = [make_case(*c, card=card, denoiser=den, robot=robot, seed=a.seed + i) for i, c in enumerate(CASES)]
    golden = {
        "schema": GOLDEN_SCHEMA,
        "model": onnx_path.name, "card": card_path.name, "onnx_sha256": sha256_file(onnx_path),
        "tolerance": TOLERANCE,
        "description": (
            "Reference sampler (models/train/deft_train/sampler.py) on the tiny denoiser. Per case: raw inputs "
            "(q_start/q_goal rad [B][N], embodiment raw xi [B][4N], task index [B]), initial_noise [B][T][2N], "
            "step_noise [K][B][T][2N] (DDPM: entry i is used at step i when timesteps[i] > 0; null for DDIM eta=0), "
            "timesteps (descending) and prev_timesteps (t - stride; < 0 means alphas_cumprod = 1). expected.x0_hat "
            "is the normalized output (x0_hat of the last step), positions/velocities its denormalization; "
            "x0_hat_per_step [K][B][T][2N] (small cases) is each step's x0_hat after clamp and inpaint."),
        "cases": cases,
    }
    path = out / "golden-sampler.json"
    path.write_text(json.dumps(golden, separators=(",", ":")) + "\n")
    print(json.dumps({"onnx": str(onnx_path), "onnx_bytes": onnx_path.stat().st_size, "card": str(card_path),
                      "golden": str(path), "golden_bytes": path.stat().st_size, "cases": len(cases),
                      "params": bundle["params"]}))


if __name__ == "__main__":
    sys.exit(main())
