"""How much the denoiser's x0 prediction depends on the embodiment xi: the same noisy input (smooth
straight motions noised to timestep t), predicted under nominal xi, under a failure's xi and under the
other task. Prints the mean change of x0 for each, and how much of the failed channel lies outside the
failure's limits under either conditioning (a model that uses xi keeps it inside when told).

    .venv/bin/python scripts/probe_xi_sensitivity.py models/deft-panda.json

A diagnostic for the model-conditioning work, not a test: the inputs are synthetic, so the absolute
excess says little; the difference between the two conditionings on the same input is the point.
"""

import json
import sys
from pathlib import Path

import numpy as np
import onnxruntime as ort

BATCH = 64
NOMINAL = np.concatenate([-np.ones(7), np.ones(7), -np.ones(7), np.ones(7)]).astype(np.float32)


def velocity_failure(joint: int, factor: float) -> np.ndarray:
    xi = NOMINAL.copy()
    xi[14 + joint], xi[21 + joint] = -factor, factor
    return xi


def locked(joint: int, p: float) -> np.ndarray:
    xi = NOMINAL.copy()
    xi[joint], xi[7 + joint] = p, p
    return xi


def main(card_path: str) -> None:
    card = json.loads(Path(card_path).read_text())
    session = ort.InferenceSession(str(Path(card_path).parent / card["onnx"]["file"]),
                                   providers=["CPUExecutionProvider"])
    alpha_bar = np.cumprod(1 - np.array(card["schedule"]["betas"]))
    horizon = card["horizon"]
    rng = np.random.default_rng(0)

    def predict(xt, t, xi, task):
        feeds = {
            "sample": xt,
            "timestep": np.full(BATCH, t, np.int64),
            "embodiment": np.repeat(xi[None], BATCH, 0),
            "task": np.repeat(np.array([task], np.float32), BATCH, 0),
        }
        return session.run(None, feeds)[0]

    # Smooth straight motions between random normalized starts and goals, velocities from them.
    p0, p1 = rng.uniform(-0.6, 0.6, (BATCH, 7)), rng.uniform(-0.6, 0.6, (BATCH, 7))
    s = np.linspace(0, 1, horizon)[None, :, None]
    pos = p0[:, None] + (p1 - p0)[:, None] * (3 * s**2 - 2 * s**3)
    x0 = np.concatenate([pos, np.gradient(pos, axis=1) * 3], -1).astype(np.float32)
    cases = [
        ("velocity joint 1 x0.1", velocity_failure(0, 0.1), "velocity", 0, 0.1),
        ("velocity joint 4 x0.2", velocity_failure(3, 0.2), "velocity", 3, 0.2),
        ("lock joint 2 at p=0.3", locked(1, 0.3), "position", 1, 0.3),
    ]
    for name, xi, kind, joint, limit in cases:
        channel = 7 + joint if kind == "velocity" else joint
        for t in (90, 50, 10):
            noise = rng.standard_normal(x0.shape).astype(np.float32)
            xt = (np.sqrt(alpha_bar[t]) * x0 + np.sqrt(1 - alpha_bar[t]) * noise).astype(np.float32)
            nominal = predict(xt, t, NOMINAL, [1, 0])
            failed = predict(xt, t, xi, [1, 0])
            other_task = predict(xt, t, NOMINAL, [0, 1])
            if kind == "velocity":
                excess = [np.maximum(np.abs(y[:, :, channel]) - limit, 0) for y in (nominal, failed)]
            else:
                excess = [np.abs(y[:, :, channel] - limit) for y in (nominal, failed)]
            print(f"{name} t={t:2d}: x0 change with xi {np.mean(np.abs(failed - nominal)):.4f}, "
                  f"with the task {np.mean(np.abs(other_task - nominal)):.4f}; "
                  f"mean excess over the failure: nominal xi {np.mean(excess[0]):.3f}, "
                  f"failure xi {np.mean(excess[1]):.3f}")


if __name__ == "__main__":
    main(sys.argv[1])
