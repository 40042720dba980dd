"""Train the DEFT denoiser.

    python -m deft_train.train --data DIR --out runs/deft [--max-steps N] [--batch-size B] [--device cpu|cuda]
                               [--no-conditioning] [--resume] ...

AdamW, linear warmup then cosine decay of the learning rate, EMA of the weights (the EMA model is what
is validated and exported), seeded (the batch order, timesteps and noise of step s depend only on
(seed, s), so a resumed run continues exactly), a held-out split, checkpoints that resume.

Files in --out: checkpoint.pt (everything needed to resume), final.pt (small: EMA weights, configs,
provenance; the input of export), train_log.jsonl (one line per log/validation event), heldout.json
(seeds and indices of the held-out samples).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch.optim.swa_utils import AveragedModel
from tqdm import tqdm

from . import REPO_ROOT, set_threads
from .dataset import TrajectoryData, load_dataset, split_indices
from .diffusion import DiffusionTrainer, GeometryLoss, GeometryWeights, NoiseSchedule, ScheduleConfig
from .model import ModelConfig, TemporalUnet, count_params
from .robot import load_robot


def git_commit() -> str:
    try:
        out = subprocess.run(["git", "-C", str(REPO_ROOT), "rev-parse", "HEAD"], capture_output=True, text=True,
                             timeout=10)
        if out.returncode != 0:
            return "unknown"
        dirty = subprocess.run(["git", "-C", str(REPO_ROOT), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10).stdout.strip()
        return out.stdout.strip() + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def lr_lambda(warmup: int, total: int):
    def f(step: int) -> float:
        if warmup > 0 and step < warmup:
            return (step + 1) / warmup
        progress = (step - warmup) / max(1, total - warmup)
        return 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))
    return f


def make_ema(model: torch.nn.Module, max_decay: float) -> AveragedModel:
    """EMA with the usual warm-up: decay_n = min(max_decay, (1 + n) / (10 + n))."""
    def avg_fn(avg_p, p, n):
        n = int(n)
        d = min(max_decay, (1.0 + n) / (10.0 + n))
        return d * avg_p + (1.0 - d) * p
    return AveragedModel(model, avg_fn=avg_fn, use_buffers=True)


class BatchOrder:
    """Epoch-wise seeded permutations: the indices of global sample g depend only on (seed, g)."""

    def __init__(self, n: int, seed: int):
        self.n, self.seed = n, seed
        self._cache: dict[int, np.ndarray] = {}

    def perm(self, epoch: int) -> np.ndarray:
        if epoch not in self._cache:
            if len(self._cache) > 2:
                self._cache.clear()
            self._cache[epoch] = np.random.default_rng([self.seed, epoch]).permutation(self.n)
        return self._cache[epoch]

    def batch(self, step: int, batch_size: int) -> np.ndarray:
        g = np.arange(step * batch_size, (step + 1) * batch_size)
        out = np.empty(batch_size, dtype=np.int64)
        for e in np.unique(g // self.n):
            sel = (g // self.n) == e
            out[sel] = self.perm(int(e))[g[sel] % self.n]
        return out


def to_tensors(data: TrajectoryData, n_tasks: int, device) -> dict[str, torch.Tensor]:
    return {
        "x": torch.from_numpy(data.x).to(device),
        "xi": torch.from_numpy(data.xi).to(device),
        "task": torch.nn.functional.one_hot(torch.from_numpy(data.task), n_tasks).float().to(device),
    }


@torch.no_grad()
def evaluate(model, trainer: DiffusionTrainer, t: dict[str, torch.Tensor], seed: int, batch_size: int,
             max_n: int = 1024) -> float:
    """Masked x0 MSE on held-out data with fixed timesteps and noise (comparable across steps)."""
    model.eval()
    n = min(max_n, t["x"].shape[0])
    g = torch.Generator(device=t["x"].device).manual_seed(seed)
    total, count = 0.0, 0
    for s in range(0, n, batch_size):
        sl = slice(s, min(n, s + batch_size))
        loss = trainer.loss(model, t["x"][sl], t["xi"][sl], t["task"][sl], generator=g)
        total += float(loss) * (sl.stop - sl.start)
        count += sl.stop - sl.start
    return total / max(1, count)


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m deft_train.train", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="dataset folder (manifest.json + shards), docs/dataset-format.md")
    p.add_argument("--out", required=True, help="output folder for checkpoints and logs")
    p.add_argument("--urdf", default=None, help="robot URDF (default: $DEFT_URDF or models/panda.urdf)")
    p.add_argument("--limit", type=int, default=None, help="use only the first N samples of the dataset")
    p.add_argument("--val-fraction", type=float, default=0.02, help="held-out share of the dataset")
    p.add_argument("--max-steps", type=int, default=20000)
    p.add_argument("--stop-at", type=int, default=None,
                   help="stop after this step as if interrupted (schedule still spans --max-steps); "
                        "continue with --resume")
    p.add_argument("--max-minutes", type=float, default=None, help="stop (and finish cleanly) after this wall time")
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--weight-decay", type=float, default=1e-6)
    p.add_argument("--warmup-steps", type=int, default=500)
    p.add_argument("--ema-decay", type=float, default=0.999)
    p.add_argument("--grad-clip", type=float, default=1.0, help="max gradient norm (0 = off)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default min(2, cores))")
    p.add_argument("--no-conditioning", action="store_true", help="ablation DEFT-NoConditioning: ξ and τ zeroed")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    p.add_argument("--init-onnx", default=None,
                   help="start from the weights of an exported model (its card beside it): fine-tuning a "
                        "shipped model; its card's architecture replaces the model options")
    p.add_argument("--constraint-weight", type=float, default=0.0,
                   help="weight of the constrained samples' plane/line/orientation term through FK (0 = off)")
    p.add_argument("--floor-weight", type=float, default=0.0,
                   help="weight of the floor-penetration term through FK (0 = off)")
    p.add_argument("--cond-dropout", type=float, default=0.0,
                   help="share of samples trained with xi and the task zeroed (classifier-free guidance)")
    p.add_argument("--log-every", type=int, default=50)
    p.add_argument("--val-every", type=int, default=1000)
    p.add_argument("--ckpt-every", type=int, default=1000)
    p.add_argument("--no-progress", action="store_true", help="no tqdm bar (logs still go to train_log.jsonl)")
    # model
    d = ModelConfig()
    p.add_argument("--down-dims", type=int, nargs=3, default=list(d.down_dims))
    p.add_argument("--kernel-size", type=int, default=d.kernel_size)
    p.add_argument("--n-groups", type=int, default=d.n_groups)
    p.add_argument("--timestep-embed-dim", type=int, default=d.timestep_embed_dim)
    p.add_argument("--embodiment-embed-dim", type=int, default=d.embodiment_embed_dim)
    p.add_argument("--embodiment-hidden-dim", type=int, default=d.embodiment_hidden_dim)
    # schedule
    s = ScheduleConfig()
    p.add_argument("--schedule", default=s.name, choices=["squaredcos_cap_v2", "linear"])
    p.add_argument("--num-train-timesteps", type=int, default=s.num_train_timesteps)
    return p.parse_args(argv)


def _atomic_save(obj, path: Path) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def train(args) -> dict:
    threads = set_threads(args.threads)
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit("--device cuda: no CUDA device is available")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    robot = load_robot(args.urdf)
    t_load = time.time()
    data, manifest = load_dataset(args.data, robot, limit=args.limit)
    load_s = time.time() - t_load
    tr_idx, va_idx = split_indices(len(data), args.val_fraction, args.seed)
    train_data, val_data = data.subset(tr_idx), data.subset(va_idx)
    (out / "heldout.json").write_text(json.dumps({
        "data": str(Path(args.data).resolve()), "indices": va_idx.tolist(), "seeds": [int(s) for s in val_data.seed],
    }))

    mcfg = ModelConfig(horizon=data.horizon, n_joints=robot.n_joints, down_dims=tuple(args.down_dims),
                       kernel_size=args.kernel_size, n_groups=args.n_groups, timestep_embed_dim=args.timestep_embed_dim,
                       embodiment_embed_dim=args.embodiment_embed_dim, embodiment_hidden_dim=args.embodiment_hidden_dim,
                       no_conditioning=args.no_conditioning)
    scfg = ScheduleConfig(name=args.schedule, num_train_timesteps=args.num_train_timesteps)
    for name in ("constraint_weight", "floor_weight"):
        if not getattr(args, name) >= 0:
            raise SystemExit(f"--{name.replace('_', '-')}: must be >= 0, got {getattr(args, name)}")
    if not 0.0 <= args.cond_dropout < 1.0:
        raise SystemExit(f"--cond-dropout: must be in [0, 1), got {args.cond_dropout}")
    weights = GeometryWeights(constraint=args.constraint_weight, floor=args.floor_weight,
                              cond_dropout=args.cond_dropout)
    geometry = GeometryLoss(robot, device) if (weights.constraint > 0 or weights.floor > 0) else None
    schedule = NoiseSchedule(scfg)
    torch.manual_seed(args.seed)
    init, start_model = None, None
    if args.init_onnx:
        # The architecture is the card's (the model options are ignored); on --resume the checkpoint
        # holds the weights, but its config is checked against the same card.
        from .init_onnx import model_from_onnx

        start_model, init = model_from_onnx(args.init_onnx)
        if (start_model.cfg.horizon, start_model.cfg.n_joints) != (mcfg.horizon, mcfg.n_joints):
            raise SystemExit(f"--init-onnx: the model's horizon/joints {start_model.cfg.horizon}/"
                             f"{start_model.cfg.n_joints} differ from the data's {mcfg.horizon}/{mcfg.n_joints}")
        if start_model.cfg.no_conditioning != mcfg.no_conditioning:
            raise SystemExit("--init-onnx: --no-conditioning differs from the card's")
        mcfg = start_model.cfg
    model = TemporalUnet(mcfg).to(device)
    if start_model is not None and not args.resume:
        model.load_state_dict(start_model.state_dict())
    ema = make_ema(model, args.ema_decay)
    opt = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=args.weight_decay, betas=(0.95, 0.999))
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lr_lambda(args.warmup_steps, args.max_steps))
    trainer = DiffusionTrainer(schedule, device)
    step, elapsed_prev, seen_prev = 0, 0.0, 0
    history: list[dict] = []
    ckpt_path = out / "checkpoint.pt"
    if args.resume:
        if not ckpt_path.is_file():
            raise SystemExit(f"--resume: {ckpt_path} not found")
        ck = torch.load(ckpt_path, map_location=device, weights_only=False)
        if ck["model_config"] != mcfg.to_dict():
            raise SystemExit(f"--resume: model config differs from the checkpoint's: {ck['model_config']} "
                             f"vs {mcfg.to_dict()}")
        if ck["schedule_config"] != scfg.to_dict():
            raise SystemExit("--resume: schedule differs from the checkpoint's")
        if ck["data_count"] != len(data) or ck["seed"] != args.seed:
            raise SystemExit(f"--resume: data size/seed differ (checkpoint {ck['data_count']}/{ck['seed']}, "
                             f"now {len(data)}/{args.seed})")
        model.load_state_dict(ck["model"])
        ema.load_state_dict(ck["ema"])
        opt.load_state_dict(ck["optimizer"])
        sched.load_state_dict(ck["lr_scheduler"])
        step, elapsed_prev, seen_prev = ck["step"], ck["elapsed_s"], ck["samples_seen"]
        history = ck.get("history", [])
        init = ck.get("init")
        if ck.get("objective", GeometryWeights().to_dict()) != weights.to_dict():
            raise SystemExit(f"--resume: objective differs from the checkpoint's: {ck.get('objective')} vs "
                             f"{weights.to_dict()}")
    tt = to_tensors(train_data, mcfg.n_tasks, device)
    vt = to_tensors(val_data, mcfg.n_tasks, device) if len(val_data) else None
    order = BatchOrder(len(train_data), args.seed)
    n_params = count_params(model)
    log_f = open(out / "train_log.jsonl", "a")

    def log(ev: dict):
        history.append(ev)
        log_f.write(json.dumps(ev) + "\n")
        log_f.flush()

    log({"event": "start", "step": step, "params": n_params, "train": len(train_data), "val": len(val_data),
         "device": str(device), "threads": threads, "data_load_s": round(load_s, 3), "args": vars(args)})

    def save_checkpoint():
        _atomic_save({
            "model": model.state_dict(), "ema": ema.state_dict(), "optimizer": opt.state_dict(),
            "lr_scheduler": sched.state_dict(), "step": step, "elapsed_s": elapsed_prev + (time.time() - t0),
            "samples_seen": seen_prev + seen, "model_config": mcfg.to_dict(), "schedule_config": scfg.to_dict(),
            "data_count": len(data), "seed": args.seed, "history": history,
            "objective": weights.to_dict(), "init": init,
        }, ckpt_path)

    t0 = time.time()
    seen = 0
    window_loss, window_n, window_t = 0.0, 0, time.time()
    window_parts: dict[str, list[float]] = {}
    last_loss = float("nan")
    val_loss = float("nan")
    bar = tqdm(total=args.max_steps, initial=step, disable=args.no_progress, dynamic_ncols=True, desc="train")
    deadline = t0 + args.max_minutes * 60 if args.max_minutes else None
    model.train()
    while step < args.max_steps:
        idx = torch.from_numpy(order.batch(step, args.batch_size)).to(device)
        g = torch.Generator(device=device).manual_seed(int(np.random.default_rng([args.seed, step, 1]).integers(2**62)))
        terms = trainer.loss_terms(model, tt["x"][idx], tt["xi"][idx], tt["task"][idx], generator=g,
                                   geometry=geometry, weights=weights)
        loss = terms["loss"]
        for k, v in terms.items():
            if k != "loss":
                window_parts.setdefault(k, []).append(float(v.detach()))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if args.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(model.parameters(), args.grad_clip)
        opt.step()
        sched.step()
        ema.update_parameters(model)
        step += 1
        seen += args.batch_size
        lv = loss.detach().item()
        window_loss += lv
        window_n += 1
        bar.update(1)
        if step % args.log_every == 0 or step == args.max_steps:
            now = time.time()
            last_loss = window_loss / window_n
            sps = window_n * args.batch_size / max(1e-9, now - window_t)
            bar.set_postfix(loss=f"{last_loss:.4f}", lr=f"{sched.get_last_lr()[0]:.2e}", sps=f"{sps:.0f}")
            parts = {k: float(np.nanmedian(v)) if k.endswith(("_m", "orientation")) else float(np.mean(v))
                     for k, v in window_parts.items()} if len(window_parts) > 1 else {}
            log({"event": "train", "step": step, "loss": last_loss, "lr": sched.get_last_lr()[0], "samples_per_s": sps,
                 "elapsed_s": elapsed_prev + now - t0, **parts})
            window_loss, window_n, window_t = 0.0, 0, time.time()
            window_parts = {}
        if vt is not None and (step % args.val_every == 0 or step == args.max_steps):
            tv = time.time()
            val_loss = evaluate(ema.module, trainer, vt, args.seed + 7, args.batch_size)
            model.train()
            log({"event": "val", "step": step, "val_loss_ema": val_loss})
            bar.set_postfix(loss=f"{last_loss:.4f}", val=f"{val_loss:.4f}")
            window_t += time.time() - tv  # validation time does not count in samples/s
        if step % args.ckpt_every == 0:
            tc = time.time()
            save_checkpoint()
            window_t += time.time() - tc
        if args.stop_at is not None and step >= args.stop_at:
            log({"event": "stopped", "step": step, "reason": f"--stop-at {args.stop_at}"})
            break
        if deadline and time.time() > deadline:
            log({"event": "stopped", "step": step, "reason": f"--max-minutes {args.max_minutes}"})
            break
    bar.close()
    if window_n:  # stopped mid-window (--max-minutes): report the partial window
        last_loss = window_loss / window_n
    if vt is not None and (not history or history[-1].get("event") != "val"):
        val_loss = evaluate(ema.module, trainer, vt, args.seed + 7, args.batch_size)
        log({"event": "val", "step": step, "val_loss_ema": val_loss})
    save_checkpoint()
    wall = elapsed_prev + (time.time() - t0)
    train_events = [h for h in history if h.get("event") == "train"]
    sps_all = [h["samples_per_s"] for h in train_events]
    provenance = {
        "dataset": {"dir": str(Path(args.data).resolve()), "count": len(data), "train": len(train_data),
                    "heldout": len(val_data), "horizon": data.horizon, "dt": data.dt,
                    "seed": manifest.params.get("seed"), "tasks": manifest.params.get("task"),
                    "bytes": sum((Path(args.data) / sh["file"]).stat().st_size for sh in manifest.shards),
                    "generator_params": manifest.params, "generator_stats": manifest.stats, "split_seed": args.seed},
        "training": {"steps": step, "batch_size": args.batch_size, "samples_seen": seen_prev + seen, "lr": args.lr,
                     "weight_decay": args.weight_decay, "warmup_steps": args.warmup_steps,
                     "lr_schedule": "warmup+cosine",
                     "ema_decay": args.ema_decay, "grad_clip": args.grad_clip, "seed": args.seed,
                     "final_train_loss": last_loss, "final_val_loss_ema": val_loss,
                     "samples_per_s_median": float(np.median(sps_all)) if sps_all else None,
                     "wall_time_s": wall, "device": str(device),
                     "device_name": torch.cuda.get_device_name(device) if device.type == "cuda" else cpu_name(),
                     "threads": threads, "no_conditioning": args.no_conditioning,
                     "objective": {"x0_mse": 1.0, **weights.to_dict()}, "init": init},
        "git_commit": git_commit(),
        "versions": {"python": platform.python_version(), "torch": torch.__version__, "numpy": np.__version__},
    }
    final = {"ema": {k: v.detach().cpu() for k, v in ema.module.state_dict().items()}, "model_config": mcfg.to_dict(),
             "schedule_config": scfg.to_dict(), "params": n_params, "robot": robot.name,
             "joint_names": list(robot.joint_names),
             "normalization": {"q_lo": robot.q_lo.tolist(), "q_hi": robot.q_hi.tolist(),
                               "qd_max": robot.qd_max.tolist()},
             "horizon_s": data.dt * (data.horizon - 1), "dt": data.dt,
             "provenance": provenance}
    _atomic_save(final, out / "final.pt")
    log({"event": "done", "step": step, "wall_time_s": wall, "final_train_loss": last_loss,
         "final_val_loss_ema": val_loss})
    log_f.close()
    return final


def main(argv=None):
    args = parse_args(argv)
    final = train(args)
    tr = final["provenance"]["training"]
    print(json.dumps({"steps": tr["steps"], "final_train_loss": tr["final_train_loss"],
                      "final_val_loss_ema": tr["final_val_loss_ema"], "wall_time_s": round(tr["wall_time_s"], 1),
                      "samples_per_s_median": tr["samples_per_s_median"], "params": final["params"],
                      "out": str(Path(args.out) / "final.pt")}))


if __name__ == "__main__":
    sys.exit(main())
