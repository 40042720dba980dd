"""Export the EMA denoiser to ONNX per DESIGN.md §4 and write its model card.

    python -m deft_train.export --checkpoint runs/deft/final.pt --onnx ../deft-panda.onnx [--card ../deft-panda.json] \
        [--train-data ../../data/panda-120000-s1 [--train-xi ../deft-panda.train-xi.safetensors]]

Inputs `sample` f32[B,T,2N], `timestep` i64[B], `embodiment` f32[B,4N], `task` f32[B,K]; output `x0`
f32[B,T,2N]; opset 17 (TorchScript exporter; --opset 18 uses the torch.export-based exporter); one file,
no external data; dynamic batch axis "batch". The exported graph is checked with onnx.checker and run
with onnxruntime against PyTorch on random inputs at several batch sizes (max abs error <= --tolerance).
With --train-data (the folder the model was trained on) the training ξ are written beside the card for
`deft eval`'s ID/OOD and the dataset's hashes go into the card (`card.dataset_provenance`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from . import REPO_ROOT, set_threads
from .card import build_card, io_spec, load_card, write_card, write_train_xi
from .model import GuidedUnet, ModelConfig, TemporalUnet

INPUT_NAMES = ["sample", "timestep", "embodiment", "task"]
OUTPUT_NAMES = ["x0"]
_ONNX_DTYPES = {1: "float32", 7: "int64"}


class ExportError(RuntimeError):
    pass


def example_inputs(cfg: ModelConfig, batch: int, seed: int = 0) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((batch, cfg.horizon, cfg.channels)).astype(np.float32)
    t = rng.integers(0, 100, size=batch).astype(np.int64)
    xi = rng.uniform(-1, 1, size=(batch, cfg.embodiment_dim)).astype(np.float32)
    task = np.eye(cfg.n_tasks, dtype=np.float32)[rng.integers(0, cfg.n_tasks, size=batch)]
    return x, t, xi, task


def export_onnx(model: TemporalUnet, path: str | Path, opset: int = 17) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    model = model.eval().cpu()
    args = tuple(torch.from_numpy(a) for a in example_inputs(model.cfg, 2))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if opset == 17:
            torch.onnx.export(model, args, str(path), input_names=INPUT_NAMES, output_names=OUTPUT_NAMES,
                              opset_version=17, dynamo=False, do_constant_folding=True,
                              dynamic_axes={k: {0: "batch"} for k in INPUT_NAMES + OUTPUT_NAMES})
        elif opset >= 18:
            b = torch.export.Dim("batch", min=1, max=65536)
            torch.onnx.export(model, args, str(path), input_names=INPUT_NAMES, output_names=OUTPUT_NAMES,
                              opset_version=opset, dynamo=True, external_data=False,
                              dynamic_shapes={k: {0: b} for k in INPUT_NAMES})
        else:
            raise ExportError(f"opset {opset} not supported (17 or >= 18)")
    check_onnx(path, model.cfg, opset)
    return path


def check_onnx(path: str | Path, cfg: ModelConfig, opset: int) -> None:
    """One self-contained file, the contract's names/dtypes/shapes, a symbolic batch axis, the opset."""
    import onnx
    from onnx.external_data_helper import uses_external_data

    path = Path(path)
    m = onnx.load(str(path), load_external_data=False)
    onnx.checker.check_model(m)
    ext = [t.name for t in m.graph.initializer if uses_external_data(t)]
    if ext:
        raise ExportError(f"{path}: initializers stored as external data: {ext[:5]}")
    got_opset = {o.domain: o.version for o in m.opset_import}.get("", None)
    if got_opset != opset:
        raise ExportError(f"{path}: default-domain opset is {got_opset}, expected {opset}")
    spec = io_spec(cfg.horizon, cfg.n_joints, cfg.n_tasks)
    for kind, values in (("inputs", m.graph.input), ("outputs", m.graph.output)):
        init_names = {t.name for t in m.graph.initializer}
        values = [v for v in values if v.name not in init_names]
        want = spec[kind]
        if [v.name for v in values] != [w["name"] for w in want]:
            raise ExportError(f"{path}: graph {kind} are {[v.name for v in values]}, "
                              f"expected {[w['name'] for w in want]}")
        for v, w in zip(values, want, strict=True):
            tt = v.type.tensor_type
            dtype = _ONNX_DTYPES.get(tt.elem_type, str(tt.elem_type))
            if dtype != w["dtype"]:
                raise ExportError(f"{path}: {v.name} has dtype {dtype}, expected {w['dtype']}")
            dims = [d.dim_param if d.dim_param else d.dim_value for d in tt.shape.dim]
            if len(dims) != len(w["shape"]) or not isinstance(dims[0], str) or dims[0] == "":
                raise ExportError(f"{path}: {v.name} has shape {dims}, "
                                  f"expected {w['shape']} with a symbolic batch axis")
            if dims[1:] != w["shape"][1:]:
                raise ExportError(f"{path}: {v.name} has shape {dims}, expected {w['shape']}")


def verify_parity(model: TemporalUnet, path: str | Path, batches=(1, 5, 16), tolerance: float = 1e-4,
                  threads: int = 1) -> float:
    """Max abs difference onnxruntime vs PyTorch over random inputs at each batch size; raises past tolerance."""
    from .sampler import OnnxDenoiser, TorchDenoiser

    ort_fn, torch_fn = OnnxDenoiser(path, threads), TorchDenoiser(model)
    worst = 0.0
    for i, b in enumerate(batches):
        x, t, xi, task = example_inputs(model.cfg, b, seed=100 + i)
        y_ort, y_t = ort_fn(x, t, xi, task), torch_fn(x, t, xi, task)
        if y_ort.shape != (b, model.cfg.horizon, model.cfg.channels):
            raise ExportError(f"onnxruntime output at batch {b} has shape {y_ort.shape}")
        err = float(np.max(np.abs(y_ort - y_t)))
        worst = max(worst, err)
        if not err <= tolerance:
            raise ExportError(f"onnxruntime vs torch at batch {b}: max abs error {err:.3g} > {tolerance}")
    return worst


def load_bundle(path: str | Path) -> tuple[dict, TemporalUnet]:
    path = Path(path)
    if not path.is_file():
        raise SystemExit(f"checkpoint not found: {path}")
    bundle = torch.load(path, map_location="cpu", weights_only=False)
    if "ema" not in bundle or "model_config" not in bundle:
        raise SystemExit(f"{path}: not a training output (expected final.pt with 'ema' and 'model_config')")
    if "optimizer" in bundle:
        raise SystemExit(f"{path}: this is a resumable checkpoint; export final.pt (written at the end of training)")
    model = TemporalUnet(ModelConfig.from_dict(bundle["model_config"]))
    model.load_state_dict(bundle["ema"])
    return bundle, model.eval()


def export_bundle(bundle: dict, model: TemporalUnet, onnx_path: str | Path, card_path: str | Path, name: str,
                  opset: int = 17, default_steps: int = 25, default_scheduler: str = "ddpm",
                  tolerance: float = 1e-4, data_dir: str | Path | None = None,
                  train_xi_path: str | Path | None = None, guidance_scale: float = 1.0) -> dict:
    import onnx
    import onnxruntime

    t0 = time.time()
    if guidance_scale != 1.0:
        if not (0.0 <= guidance_scale <= 10.0):
            raise ExportError(f"guidance scale must be in [0, 10], got {guidance_scale}")
        if model.cfg.no_conditioning:
            raise ExportError("guidance needs a conditioned model; this one is DEFT-NoConditioning")
        model = GuidedUnet(model, guidance_scale).eval()
    export_onnx(model, onnx_path, opset)
    err = verify_parity(model, onnx_path, tolerance=tolerance)
    info = {"exporter": "torch.onnx (TorchScript)" if opset == 17 else "torch.onnx (dynamo)", "opset": opset,
            "parity_max_abs_err": err, "parity_batches": [1, 5, 16], "parity_tolerance": tolerance,
            "versions": {"torch": torch.__version__, "onnx": onnx.__version__, "onnxruntime": onnxruntime.__version__},
            "export_s": round(time.time() - t0, 2), "exported_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    train_xi = None
    if data_dir is not None:
        card_path = Path(card_path)
        default_xi = card_path.with_name(card_path.stem + ".train-xi.safetensors")
        xi_path = Path(train_xi_path) if train_xi_path else default_xi
        if xi_path.resolve().parent != card_path.resolve().parent:
            raise ExportError(f"{xi_path}: the training ξ must lie beside the card ({card_path.parent})")
        train_xi = write_train_xi(data_dir, xi_path)
    card = build_card(bundle, onnx_path, opset, name, default_steps, default_scheduler, info, data_dir, train_xi,
                      guidance_scale)
    write_card(card, card_path)
    load_card(card_path)  # round-trip check
    return card


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m deft_train.export", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", required=True, help="final.pt written by deft_train.train")
    p.add_argument("--onnx", default=str(REPO_ROOT / "models" / "deft-panda.onnx"))
    p.add_argument("--card", default=None, help="model card path (default: the .onnx path with .json)")
    p.add_argument("--name", default=None, help="model name in the card (default: the file stem)")
    p.add_argument("--opset", type=int, default=17)
    p.add_argument("--default-steps", type=int, default=25, help="K written into the card")
    p.add_argument("--default-scheduler", default="ddpm", choices=["ddpm", "ddim"])
    p.add_argument("--tolerance", type=float, default=1e-4)
    p.add_argument("--guidance-scale", type=float, default=1.0,
                   help="classifier-free guidance w inside the graph (1 = the conditional model as trained, "
                        "0 = its unconditional branch); needs a model trained with --cond-dropout")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--train-data", default=None, help="the deft gen-data folder the model was trained on: its ξ go "
                   "beside the card (ID/OOD of deft eval), its hashes into the card")
    p.add_argument("--train-xi", default=None, help="the training ξ file (default: <card stem>.train-xi.safetensors)")
    a = p.parse_args(argv)
    set_threads(a.threads)
    onnx_path = Path(a.onnx)
    card_path = Path(a.card) if a.card else onnx_path.with_suffix(".json")
    bundle, model = load_bundle(a.checkpoint)
    card = export_bundle(bundle, model, onnx_path, card_path, a.name or onnx_path.stem, a.opset, a.default_steps,
                         a.default_scheduler, a.tolerance, a.train_data, a.train_xi, a.guidance_scale)
    print(json.dumps({"onnx": str(onnx_path), "card": str(card_path), "bytes": card["onnx"]["bytes"],
                      "params": card["architecture"]["params"],
                      "parity_max_abs_err": card["provenance"]["export"]["parity_max_abs_err"]}))


if __name__ == "__main__":
    sys.exit(main())
