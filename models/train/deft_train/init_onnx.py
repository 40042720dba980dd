"""Torch weights back from an exported ONNX denoiser, to continue training a shipped model.

`torch.onnx.export` keeps every parameter's name except GroupNorm's affine weight and bias, which it
folds into the `Mul`/`Add` after each InstanceNorm as unnamed initializers (`onnx::Mul_N`, `onnx::Add_N`;
equal tensors may share one, as an untrained model's ones and zeros do). The graph's nodes run in the
modules' order in `TemporalUnet`, so the Mul and Add nodes fed by such initializers are assigned to the
GroupNorms in turn, and the result is checked against onnxruntime on seeded inputs before it is used.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from .model import ModelConfig, TemporalUnet


class InitError(ValueError):
    """The ONNX file does not hold this model's weights; the message says which part differs."""


def model_from_onnx(onnx_path: str | Path, card_path: str | Path | None = None,
                    tolerance: float = 1e-4) -> tuple[TemporalUnet, dict]:
    """The `TemporalUnet` of an exported model (its card beside it unless `card_path`), and a report
    (`max_abs_error` of torch vs onnxruntime on 8 seeded inputs, `onnx_sha256`)."""
    import hashlib

    import onnx
    import onnxruntime as ort
    from onnx import numpy_helper

    onnx_path = Path(onnx_path)
    card_path = Path(card_path) if card_path else onnx_path.with_suffix(".json")
    card = json.loads(card_path.read_text())
    cfg = ModelConfig.from_dict(card["architecture"]["config"])
    model = TemporalUnet(cfg)
    sd = model.state_dict()
    graph = onnx.load(str(onnx_path)).graph
    inits = {i.name: numpy_helper.to_array(i) for i in graph.initializer}
    new: dict[str, torch.Tensor] = {}
    for k, v in sd.items():
        if k in inits:
            if tuple(inits[k].shape) != tuple(v.shape):
                raise InitError(f"{onnx_path}: {k} has shape {inits[k].shape}, the model's is {tuple(v.shape)}")
            new[k] = torch.from_numpy(inits[k].copy())
    norm_w = [k for k in sd if k not in new and k.endswith(".weight")]
    norm_b = [k for k in sd if k not in new and k.endswith(".bias")]
    # A shared initializer reaches its other users through Identity nodes.
    alias = {n.output[0]: n.input[0] for n in graph.node if n.op_type == "Identity"}

    def resolve(name: str) -> str:
        while name in alias:
            name = alias[name]
        return name

    def fed(op: str) -> list[str]:
        return [resolve(i) for node in graph.node if node.op_type == op for i in node.input
                if i.startswith(f"onnx::{op}_") and resolve(i) in inits]

    muls, adds = fed("Mul"), fed("Add")
    if len(muls) != len(norm_w) or len(adds) != len(norm_b):
        raise InitError(f"{onnx_path}: {len(muls)}/{len(adds)} folded norm scales/shifts for "
                        f"{len(norm_w)}/{len(norm_b)} GroupNorm weights/biases")
    for k, n in [*zip(norm_w, muls, strict=True), *zip(norm_b, adds, strict=True)]:
        a = inits[n].reshape(-1)
        if a.shape[0] != sd[k].numel():
            raise InitError(f"{onnx_path}: {n} has {a.shape[0]} entries for {k} ({sd[k].numel()})")
        new[k] = torch.from_numpy(a.copy())
    model.load_state_dict(new)
    model.eval()
    rng = np.random.default_rng(0)
    b, h, c = 8, cfg.horizon, cfg.channels
    feeds = {
        "sample": rng.standard_normal((b, h, c)).astype(np.float32),
        "timestep": rng.integers(0, 100, b).astype(np.int64),
        "embodiment": rng.uniform(-1, 1, (b, cfg.embodiment_dim)).astype(np.float32),
        "task": np.eye(cfg.n_tasks, dtype=np.float32)[rng.integers(0, cfg.n_tasks, b)],
    }
    ref = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"]).run(None, feeds)[0]
    with torch.no_grad():
        out = model(*(torch.from_numpy(feeds[k]) for k in ("sample", "timestep", "embodiment", "task"))).numpy()
    err = float(np.abs(out - ref).max())
    if not err <= tolerance:
        raise InitError(f"{onnx_path}: torch with the recovered weights differs from onnxruntime by {err:.3g} "
                        f"(tolerance {tolerance})")
    digest = hashlib.sha256(onnx_path.read_bytes()).hexdigest()
    return model, {"onnx": onnx_path.name, "onnx_sha256": digest, "max_abs_error": err}
