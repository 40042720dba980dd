"""The model card (models/deft-panda.json): everything the Rust engine needs, nothing hard-coded twice.

Schema "deft-model-card/1" (field by field in models/train/README.md). `build_card` writes it from a
trained (final.pt-style) bundle and the exported ONNX file; `load_card` reads and checks one, and gives
the schedule and the normalizer back exactly as the card states them.

The card's `provenance.dataset` says how the training data was made (the `deft gen-data` command, seed,
counts, the sha256 of its manifest and shards), never where it lay on the machine that trained the model,
and names the training ξ shipped beside the card (`train_xi`: `write_train_xi`, format "deft-train-xi/1",
the same bytes as the Rust writer `crates/bench/src/eval/train_xi.rs`), which `deft eval` fits ID/OOD on.

    python -m deft_train.card --card ../deft-panda.json --train-data ../../data/panda-120000-s1 \
        [--train-xi ../deft-panda.train-xi.safetensors]     # attach the training ξ to an existing card
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shlex
from pathlib import Path

import numpy as np

from .dataset import TASK_ORDER, read_manifest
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


TRAIN_XI_SCHEMA = "deft-train-xi/1"
TRAIN_XI_TENSOR = "embodiment"
TRAIN_XI_LAYOUT = "q_min[7] q_max[7] qd_min[7] qd_max[7]; rad, rad/s; raw, not normalized; dataset order"
# generator_params keys that are `deft gen-data` flags, in the order the command names them.
_GEN_FLAGS = (("count", "--count"), ("task", "--task"), ("seed", "--seed"), ("shard_size", "--shard-size"))
_GEN_SAMPLE_FLAGS = (("hard_share", "--hard-share"), ("horizon", "--horizon"), ("duration", "--duration"))


def encode_train_xi(xi: np.ndarray) -> bytes:
    """The "deft-train-xi/1" file of raw ξ rows [N, 28] (f32, dataset order): one safetensors tensor
    `embodiment`, metadata and entry keys sorted, compact JSON, header padded with spaces to a multiple of 8,
    so that the same ξ give the same bytes here and in Rust (`crates/bench/src/eval/train_xi.rs`)."""
    xi = np.asarray(xi)
    if xi.ndim != 2 or xi.shape[1] != 28 or xi.dtype != np.float32:
        raise CardError(f"training ξ: array of shape {xi.shape} and dtype {xi.dtype}, expected [N, 28] float32")
    n = int(xi.shape[0])
    data = np.ascontiguousarray(xi, dtype="<f4").tobytes()
    header = {"__metadata__": {"count": str(n), "layout": TRAIN_XI_LAYOUT, "schema": TRAIN_XI_SCHEMA},
              TRAIN_XI_TENSOR: {"data_offsets": [0, len(data)], "dtype": "F32", "shape": [n, 28]}}
    h = json.dumps(header, sort_keys=True, separators=(",", ":"), ensure_ascii=False).encode()
    h += b" " * (-len(h) % 8)
    return len(h).to_bytes(8, "little") + h + data


def read_dataset_xi(data_dir: str | Path) -> np.ndarray:
    """Every raw ξ of a dataset folder as stored (f32), in dataset order (manifest's shards, shard order)."""
    from safetensors import safe_open

    data_dir = Path(data_dir)
    man = read_manifest(data_dir)
    parts = []
    for s in man.shards:
        with safe_open(str(data_dir / s["file"]), framework="numpy") as f:
            parts.append(f.get_tensor("embodiment"))
    xi = np.concatenate(parts) if parts else np.zeros((0, 28), np.float32)
    if len(xi) != man.count:
        raise CardError(f"{man.path}: 'count' is {man.count}, the shards hold {len(xi)} ξ")
    return xi


def write_train_xi(data_dir: str | Path, out_path: str | Path) -> dict:
    """Write the dataset's ξ to `out_path`; return the card's `train_xi` entry (file name, sha256, bytes, count)."""
    out_path = Path(out_path)
    b = encode_train_xi(read_dataset_xi(data_dir))
    out_path.write_bytes(b)
    n = int.from_bytes(b[:8], "little")
    count = (len(b) - 8 - n) // (28 * 4)
    return {"file": out_path.name, "format": TRAIN_XI_SCHEMA, "sha256": hashlib.sha256(b).hexdigest(),
            "bytes": len(b), "count": count}


def gen_data_command(params: dict, name: str) -> str:
    """The `deft gen-data` command line that regenerates a dataset from its manifest's params."""
    words = ["deft", "gen-data"]
    for key, flag in _GEN_FLAGS:
        if key in params:
            words += [flag, str(params[key])]
    sample = params.get("sample", {})
    for key, flag in _GEN_SAMPLE_FLAGS:
        if key in sample:
            words += [flag, str(sample[key])]
    return shlex.join(words + ["--out", f"data/{name}"])


def dataset_hashes(data_dir: str | Path) -> dict:
    """sha256 of the dataset's manifest.json and of its shards concatenated in the manifest's order."""
    data_dir = Path(data_dir)
    man = read_manifest(data_dir)
    h = hashlib.sha256()
    for s in man.shards:
        with open(data_dir / s["file"], "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
    return {"manifest_sha256": sha256_file(data_dir / "manifest.json"), "shards_sha256": h.hexdigest()}


def dataset_provenance(dataset: dict, data_dir: str | Path | None = None, train_xi: dict | None = None) -> dict:
    """The card's `provenance.dataset`: the training run's record without the machine path (`dir`), plus
    the dataset's name and the command that regenerates it; with `data_dir`, its hashes (checked against
    the record's count and generator params first); with `train_xi`, the shipped ξ file's entry."""
    d = dict(dataset)
    where = d.pop("dir", None)
    name = d.get("name") or (Path(where).name if where else None) or (Path(data_dir).name if data_dir else None)
    if data_dir is not None:
        man = read_manifest(data_dir)
        if "count" in d and d["count"] != man.count:
            raise CardError(f"{man.path}: {man.count} trajectories, the card's dataset has {d['count']}")
        if "generator_params" in d and d["generator_params"] != man.params:
            raise CardError(f"{man.path}: generator params differ from the card's dataset")
        d.update(dataset_hashes(data_dir))
    if name:
        d["name"] = name
        if "generator_params" in d:
            d["command"] = gen_data_command(d["generator_params"], name)
    if train_xi is not None:
        if "count" in d and train_xi["count"] != d["count"]:
            raise CardError(f"training ξ: {train_xi['count']} vectors, the card's dataset has {d['count']}")
        d["train_xi"] = train_xi
    return d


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
               default_scheduler: str = "ddpm", export_info: dict | None = None,
               data_dir: str | Path | None = None, train_xi: dict | None = None,
               guidance_scale: float = 1.0) -> dict:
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
            "inpaint": {"waypoints": [0, horizon - 1],
                        "positions": "normalized start (waypoint 0) and goal (waypoint T-1)",
                        "velocities": 0.0},
            "clamp": {"positions": "[p(q_min), p(q_max)] per joint",
                      "velocities": "[qd_min/qd_max_nominal, qd_max/qd_max_nominal] per joint"},
            "order": "per step: x <- clamp(inpaint(x)); x0_hat <- model(x, t, xi, tau); "
                     "x0_hat <- inpaint(clamp(x0_hat)); x <- step(x, x0_hat, t -> prev(t))",
            "no_conditioning": bool(mcfg.get("no_conditioning", False)),
            "guidance_scale": float(guidance_scale),
            "guidance": "x0 = x0(0, 0) + w * (x0(xi, tau) - x0(0, 0)) inside the graph (one pass over the doubled "
                        "batch); w = 1: the conditional model alone",
        },
        "architecture": {"type": "ConditionalUnet1D (Chi et al., Diffusion Policy)", "params": int(bundle["params"]),
                         "config": dict(mcfg)},
        "provenance": {**bundle.get("provenance", {}), "export": export_info or {}},
    }
    prov = card["provenance"]
    if "dataset" in prov or train_xi is not None:
        prov["dataset"] = dataset_provenance(prov.get("dataset", {}), data_dir, train_xi)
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


def attach_train_xi(card_path: str | Path, data_dir: str | Path, train_xi_path: str | Path | None = None) -> dict:
    """Rewrite an existing card's `provenance.dataset` from its training data: no machine path, the command,
    the hashes, and the training ξ written beside the card (default `<card stem>.train-xi.safetensors`)."""
    card_path = Path(card_path)
    card = load_card(card_path)
    out = Path(train_xi_path) if train_xi_path else card_path.with_name(card_path.stem + ".train-xi.safetensors")
    if out.resolve().parent != card_path.resolve().parent:
        raise CardError(f"{out}: the training ξ must lie beside the card ({card_path.parent})")
    entry = write_train_xi(data_dir, out)
    prov = card.setdefault("provenance", {})
    prov["dataset"] = dataset_provenance(prov.get("dataset", {}), data_dir, entry)
    write_card(card, card_path)
    return card


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m deft_train.card", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--card", required=True, help="the model card to update")
    p.add_argument("--train-data", required=True, help="the deft gen-data folder the model was trained on")
    p.add_argument("--train-xi", default=None,
                   help="where to write the ξ (beside the card; default <stem>.train-xi.safetensors)")
    a = p.parse_args(argv)
    card = attach_train_xi(a.card, a.train_data, a.train_xi)
    print(json.dumps({k: v for k, v in card["provenance"]["dataset"].items()
                      if k in ("name", "command", "count", "manifest_sha256", "shards_sha256", "train_xi")}, indent=1))


if __name__ == "__main__":
    main()
