"""The model card (models/deft-panda.json): everything the Rust engine needs, nothing hard-coded twice.

Schema "deft-model-card/1" (field by field in models/train/README.md). `build_card` writes it from a
trained (final.pt-style) bundle and the exported ONNX file; `load_card` reads and checks one, and gives
the schedule and the normalizer back exactly as the card states them.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from .dataset import TASK_ORDER
from .diffusion import NoiseSchedule, ScheduleConfig, inference_stride, inference_timesteps
from .normalization import Normalizer

CARD_SCHEMA = "deft-model-card/1"
TIMESTEP_FORMULA = ("stride = num_train_timesteps // K; timesteps[i] = (K - 1 - i) * stride for i = 0..K-1 "
                    "(descending, last is 0); prev(t) = t - stride; alphas_cumprod(prev) = 1.0 when prev < 0")


class CardError(ValueError):
    pass


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def io_spec(horizon: int, n_joints: int, n_tasks: int) -> dict:
    c = 2 * n_joints
    return {
        "inputs": [
            {"name": "sample", "dtype": "float32", "shape": ["batch", horizon, c]},
            {"name": "timestep", "dtype": "int64", "shape": ["batch"]},
            {"name": "embodiment", "dtype": "float32", "shape": ["batch", 4 * n_joints]},
            {"name": "task", "dtype": "float32", "shape": ["batch", n_tasks]},
        ],
        "outputs": [{"name": "x0", "dtype": "float32", "shape": ["batch", horizon, c]}],
    }


def build_card(bundle: dict, onnx_path: str | Path, opset: int, name: str, default_steps: int = 25,
               default_scheduler: str = "ddpm", export_info: dict | None = None) -> dict:
    mcfg = bundle["model_config"]
    scfg = ScheduleConfig(**bundle["schedule_config"])
    schedule = NoiseSchedule(scfg)
    n, horizon, n_tasks = mcfg["n_joints"], mcfg["horizon"], mcfg["n_tasks"]
    joints = list(bundle["joint_names"])
    if len(joints) != n:
        raise CardError(f"joint_names has {len(joints)} names, model n_joints is {n}")
    onnx_path = Path(onnx_path)
    inference_stride(scfg.num_train_timesteps, default_steps)  # validates K
    card = {
        "schema_version": CARD_SCHEMA,
        "name": name,
        "onnx": {"file": onnx_path.name, "sha256": sha256_file(onnx_path), "bytes": onnx_path.stat().st_size,
                 "opset": opset, "dynamic_axes": {"batch": "dimension 0 of every input and of the output"},
                 **io_spec(horizon, n, n_tasks)},
        "robot": bundle["robot"],
        "joint_names": joints,
        "n_joints": n,
        "horizon": horizon,
        "dt": float(bundle["dt"]),
        "horizon_s": float(bundle["horizon_s"]),
        "channels": {
            "layout": "positions_then_velocities",
            "count": 2 * n,
            "names": [f"{j}/position" for j in joints] + [f"{j}/velocity" for j in joints],
        },
        "embodiment_layout": {"order": ["q_min", "q_max", "qd_min", "qd_max"], "count": 4 * n,
                              "units_raw": ["rad", "rad", "rad/s", "rad/s"]},
        "task_order": list(TASK_ORDER)[:n_tasks],
        "normalization": {
            **{k: [float(v) for v in bundle["normalization"][k]] for k in ("q_lo", "q_hi", "qd_max")},
            "position": "p = 2 * (q - q_lo) / (q_hi - q_lo) - 1",
            "velocity": "v = qd / qd_max",
            "embodiment": "[p(q_min), p(q_max), v(qd_min), v(qd_max)]",
        },
        "schedule": schedule.to_card(),
        "prediction_type": "sample",
        "inference": {
            "default_steps": default_steps,
            "default_scheduler": default_scheduler,
            "schedulers": ["ddpm", "ddim"],
            "timestep_spacing": "leading",
            "steps_offset": 0,
            "timestep_formula": TIMESTEP_FORMULA,
            "timesteps": inference_timesteps(scfg.num_train_timesteps, default_steps),
            "final_alpha_cumprod": 1.0,
            "ddpm_variance_type": "fixed_small",
            "ddpm_variance_min": 1e-20,
            "ddim_eta": 0.0,
            "clip_sample": False,
            "returns": "x0_hat of the last step (clamped, then inpainted)",
        },
        "conditioning": {
            "inpaint": {"waypoints": [0, horizon - 1], "positions": "normalized start (waypoint 0) and goal (waypoint T-1)",
                        "velocities": 0.0},
            "clamp": {"positions": "[p(q_min), p(q_max)] per joint", "velocities": "[qd_min/qd_max_nominal, qd_max/qd_max_nominal] per joint"},
            "order": "per step: x <- clamp(inpaint(x)); x0_hat <- model(x, t, xi, tau); x0_hat <- inpaint(clamp(x0_hat)); x <- step(x, x0_hat, t -> prev(t))",
            "no_conditioning": bool(mcfg.get("no_conditioning", False)),
        },
        "architecture": {"type": "ConditionalUnet1D (Chi et al., Diffusion Policy)", "params": int(bundle["params"]),
                         "config": dict(mcfg)},
        "provenance": {**bundle.get("provenance", {}), "export": export_info or {}},
    }
    return card


def write_card(card: dict, path: str | Path) -> None:
    Path(path).write_text(json.dumps(card, indent=1) + "\n")


def load_card(path: str | Path) -> dict:
    path = Path(path)
    try:
        card = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise CardError(f"{path}: cannot read model card: {e}") from e
    if card.get("schema_version") != CARD_SCHEMA:
        raise CardError(f"{path}: field 'schema_version' is {card.get('schema_version')!r}, expected {CARD_SCHEMA!r}")
    for key in ("joint_names", "n_joints", "horizon", "dt", "normalization", "schedule", "inference", "task_order"):
        if key not in card:
            raise CardError(f"{path}: missing field '{key}'")
    n = card["n_joints"]
    if len(card["joint_names"]) != n:
        raise CardError(f"{path}: field 'joint_names' has {len(card['joint_names'])} names, n_joints is {n}")
    for k in ("q_lo", "q_hi", "qd_max"):
        if len(card["normalization"].get(k, [])) != n:
            raise CardError(f"{path}: field 'normalization.{k}' must have {n} entries")
    sched = card["schedule"]
    if len(sched.get("alphas_cumprod", [])) != sched.get("num_train_timesteps"):
        raise CardError(f"{path}: field 'schedule.alphas_cumprod' length differs from 'schedule.num_train_timesteps'")
    inf = card["inference"]
    want = inference_timesteps(sched["num_train_timesteps"], inf["default_steps"])
    if inf.get("timesteps") != want:
        raise CardError(f"{path}: field 'inference.timesteps' is {inf.get('timesteps')}, the formula gives {want}")
    return card


def card_normalizer(card: dict) -> Normalizer:
    nm = card["normalization"]
    return Normalizer(np.asarray(nm["q_lo"]), np.asarray(nm["q_hi"]), np.asarray(nm["qd_max"]))


def card_schedule(card: dict) -> NoiseSchedule:
    return NoiseSchedule.from_card(card["schedule"])
