"""Fine-tuning from a shipped ONNX file, and classifier-free guidance inside the exported graph."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from deft_train.export import ExportError, export_bundle
from deft_train.init_onnx import InitError, model_from_onnx
from deft_train.model import GuidedUnet, ModelConfig, TemporalUnet
from deft_train.sampler import OnnxDenoiser, TorchDenoiser

FIXTURES = Path(__file__).resolve().parents[3] / "tests" / "fixtures"


def _inputs(b, horizon=16, seed=0):
    rng = np.random.default_rng(seed)
    return (rng.standard_normal((b, horizon, 14)).astype(np.float32), rng.integers(0, 100, b),
            rng.uniform(-1, 1, (b, 28)).astype(np.float32), np.eye(2, dtype=np.float32)[rng.integers(0, 2, b)])


def test_weights_come_back_from_the_tiny_fixture():
    model, report = model_from_onnx(FIXTURES / "tiny-denoiser.onnx")
    assert report["max_abs_error"] <= 1e-4
    x, t, xi, task = _inputs(3)
    y = OnnxDenoiser(FIXTURES / "tiny-denoiser.onnx")(x, t, xi, task)
    assert np.abs(TorchDenoiser(model)(x, t, xi, task) - y).max() <= 1e-4


def test_a_card_that_does_not_describe_the_graph_is_refused(tmp_path):
    card = json.loads((FIXTURES / "tiny-denoiser.json").read_text())
    card["architecture"]["config"]["kernel_size"] = 5  # the graph's convolutions have kernel 3
    (tmp_path / "tiny-denoiser.json").write_text(json.dumps(card))
    (tmp_path / "tiny-denoiser.onnx").write_bytes((FIXTURES / "tiny-denoiser.onnx").read_bytes())
    with pytest.raises(InitError, match="shape"):
        model_from_onnx(tmp_path / "tiny-denoiser.onnx")


def test_guidance_one_is_the_model_and_zero_is_its_unconditional_branch(small_model):
    x, t, xi, task = (torch.from_numpy(np.asarray(a)) for a in _inputs(4))
    with torch.no_grad():
        cond = small_model(x, t, xi, task)
        uncond = small_model(x, t, xi * 0, task * 0)
        assert torch.allclose(GuidedUnet(small_model, 1.0)(x, t, xi, task), cond, atol=1e-6)
        assert torch.allclose(GuidedUnet(small_model, 0.0)(x, t, xi, task), uncond, atol=1e-6)
        g2 = GuidedUnet(small_model, 2.0)(x, t, xi, task)
        assert torch.allclose(g2, 2 * cond - uncond, atol=1e-5)
        # per sample: a batch of one gives the same answer as inside a batch
        assert torch.allclose(GuidedUnet(small_model, 2.0)(x[1:2], t[1:2], xi[1:2], task[1:2]), g2[1:2], atol=1e-5)


def test_guided_export_keeps_the_contract(tmp_path, robot, small_model):
    from test_export import _bundle

    card = export_bundle(_bundle(robot, small_model), small_model, tmp_path / "g.onnx", tmp_path / "g.json", "g",
                         default_steps=5, guidance_scale=2.5)
    assert card["conditioning"]["guidance_scale"] == 2.5
    x, t, xi, task = _inputs(5)
    want = TorchDenoiser(GuidedUnet(small_model, 2.5))(x, t, xi, task)
    assert np.abs(OnnxDenoiser(tmp_path / "g.onnx")(x, t, xi, task) - want).max() <= 1e-4
    nocond = TemporalUnet(ModelConfig(**{**small_model.cfg.to_dict(), "no_conditioning": True}))
    with pytest.raises(ExportError, match="NoConditioning"):
        export_bundle(_bundle(robot, nocond), nocond, tmp_path / "n.onnx", tmp_path / "n.json", "n",
                      guidance_scale=2.0)
