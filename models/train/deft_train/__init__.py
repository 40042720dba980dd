"""DEFT training pipeline (see models/train/README.md).

Modules: robot (nominal limits from the URDF), dataset (shard reader + normalization), model (temporal
conditional UNet), diffusion (noise schedule + training loss), sampler (numpy reference sampler), train,
export (ONNX + model card), golden (Rust parity fixture), bench (measurements).
"""

import os
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
TRAIN_DIR = PACKAGE_DIR.parent
REPO_ROOT = TRAIN_DIR.parent.parent


def set_threads(n: int | None = None) -> int:
    """Set torch intra-op threads: `n`, else $DEFT_THREADS, else min(2, cpu count). Returns the count."""
    import torch

    if n is None:
        env = os.environ.get("DEFT_THREADS")
        n = int(env) if env else min(2, os.cpu_count() or 1)
    torch.set_num_threads(max(1, n))
    return torch.get_num_threads()
