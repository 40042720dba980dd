"""Measure the figures in models/train/README.md on this machine.

    python -m deft_train.bench [--down-dims 32 64 128] [--kernel-size 5] [--horizon 64] [--steps 30]

Prints JSON: parameter count; training samples/s (AdamW + EMA steps on synthetic data, after warm-up);
one onnxruntime call's latency (median of repeated runs) at batch 1 and 16 with intra-op threads 1 and 2,
and the implied K = 25 sampling time at batch 1.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from . import set_threads
from .dataset import synthetic_samples
from .diffusion import DiffusionTrainer, NoiseSchedule
from .export import example_inputs, export_onnx
from .model import ModelConfig, TemporalUnet, count_params
from .normalization import Normalizer
from .robot import load_robot
from .sampler import OnnxDenoiser
from .train import make_ema


def train_throughput(cfg: ModelConfig, batch: int, steps: int, warmup: int = 3) -> float:
    robot = load_robot()
    norm = Normalizer.from_robot(robot)
    s = synthetic_samples(robot, max(batch * 4, 1024), cfg.horizon, 5.0, seed=0)
    x = torch.from_numpy(norm.traj(s["positions"], s["velocities"]))
    xi = torch.from_numpy(norm.embodiment(s["embodiment"]))
    task = torch.nn.functional.one_hot(torch.from_numpy(s["task"].astype(np.int64)), 2).float()
    model = TemporalUnet(cfg)
    ema = make_ema(model, 0.999)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    tr = DiffusionTrainer(NoiseSchedule())
    g = torch.Generator().manual_seed(0)
    t0 = None
    for i in range(warmup + steps):
        if i == warmup:
            t0 = time.perf_counter()
        idx = torch.randint(0, len(x), (batch,), generator=g)
        loss = tr.loss(model, x[idx], xi[idx], task[idx], generator=g)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        ema.update_parameters(model)
    return steps * batch / (time.perf_counter() - t0)


def onnx_latency(path: Path, cfg: ModelConfig, batch: int, threads: int, repeats: int = 50) -> float:
    den = OnnxDenoiser(path, intra_op_threads=threads)
    x, t, xi, task = example_inputs(cfg, batch)
    for _ in range(5):
        den(x, t, xi, task)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        den(x, t, xi, task)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m deft_train.bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    d = ModelConfig()
    p.add_argument("--down-dims", type=int, nargs=3, default=list(d.down_dims))
    p.add_argument("--kernel-size", type=int, default=d.kernel_size)
    p.add_argument("--horizon", type=int, default=d.horizon)
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--steps", type=int, default=30, help="timed training steps")
    p.add_argument("--threads", type=int, default=None, help="torch threads for training")
    a = p.parse_args(argv)
    threads = set_threads(a.threads)
    cfg = ModelConfig(horizon=a.horizon, down_dims=tuple(a.down_dims), kernel_size=a.kernel_size)
    torch.manual_seed(0)
    model = TemporalUnet(cfg).eval()
    out = {"config": cfg.to_dict(), "params": count_params(model), "cpu_count": os.cpu_count(),
           "loadavg_1min": os.getloadavg()[0], "torch_threads": threads}
    with tempfile.TemporaryDirectory() as tmp:
        path = export_onnx(model, Path(tmp) / "m.onnx")
        out["onnx_bytes"] = path.stat().st_size
        lat = {}
        for b in (1, 16):
            for th in (1, 2):
                lat[f"batch{b}_threads{th}_ms"] = round(1e3 * onnx_latency(path, cfg, b, th), 3)
        out["onnx_latency"] = lat
        out["sample_k25_batch1_ms_threads1"] = round(25 * lat["batch1_threads1_ms"], 1)
    out["train_samples_per_s"] = round(train_throughput(cfg, a.batch_size, a.steps), 1)
    out["train_batch_size"] = a.batch_size
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    sys.exit(main())
