import json

import numpy as np
import pytest
import torch

from conftest import SMALL
from deft_train.dataset import synthetic_samples, write_synthetic_dataset
from deft_train.diffusion import DiffusionTrainer, NoiseSchedule
from deft_train.model import ModelConfig, TemporalUnet, count_params
from deft_train.normalization import Normalizer
from deft_train.train import BatchOrder, lr_lambda, main as train_main


def _batch(robot, m=16, horizon=16):
    norm = Normalizer.from_robot(robot)
    s = synthetic_samples(robot, m, horizon, 5.0, seed=5)
    x = torch.from_numpy(norm.traj(s["positions"], s["velocities"]))
    xi = torch.from_numpy(norm.embodiment(s["embodiment"]))
    task = torch.nn.functional.one_hot(torch.from_numpy(s["task"].astype(np.int64)), 2).float()
    return x, xi, task


def test_model_shapes_and_default_size():
    m = TemporalUnet(ModelConfig())
    n = count_params(m)
    assert 1.0e6 <= n <= 1.5e6, n
    y = m(torch.zeros(2, 64, 14), torch.tensor([0, 99]), torch.zeros(2, 28), torch.eye(2))
    assert y.shape == (2, 64, 14)
    for bad in (dict(horizon=62), dict(down_dims=(8, 16)), dict(down_dims=(12, 16, 32)), dict(kernel_size=4)):
        with pytest.raises(ValueError):
            ModelConfig(**bad)


def test_no_conditioning_ignores_xi_and_task(small_model):
    torch.manual_seed(0)
    cfg = ModelConfig(**SMALL, no_conditioning=True)
    m = TemporalUnet(cfg).eval()
    x, t = torch.randn(2, 16, 14), torch.tensor([10, 50])
    a = m(x, t, torch.randn(2, 28), torch.eye(2))
    b = m(x, t, torch.randn(2, 28), torch.eye(2).flip(0))
    assert torch.equal(a, b)
    # the conditioned model does depend on them
    c = small_model(x, t, torch.randn(2, 28), torch.eye(2))
    d = small_model(x, t, torch.randn(2, 28), torch.eye(2).flip(0))
    assert (c - d).abs().max() > 1e-4


def test_loss_masks_endpoints_and_uses_clamped_input(robot):
    x, xi, task = _batch(robot, m=4)
    tr = DiffusionTrainer(NoiseSchedule())
    seen = {}

    def oracle(xt, t, e, k):  # perfect in the interior, garbage at the endpoints
        seen["xt"] = xt
        out = x.clone()
        out[:, 0] += 100
        out[:, -1] -= 100
        return out

    assert float(tr.loss(oracle, x, xi, task)) == 0.0
    xt = seen["xt"]
    n = 7
    assert torch.equal(xt[:, 0, :n], x[:, 0, :n]) and torch.equal(xt[:, -1, :n], x[:, -1, :n])
    assert torch.all(xt[:, [0, -1], n:] == 0)
    lo = torch.cat([xi[:, :n], xi[:, 2 * n:3 * n]], 1)[:, None]
    hi = torch.cat([xi[:, n:2 * n], xi[:, 3 * n:]], 1)[:, None]
    assert torch.all(xt >= lo) and torch.all(xt <= hi)
    # an error of 1 on every interior entry gives loss 1 (mean over interior entries only)
    assert abs(float(tr.loss(lambda *a: x + 1.0, x, xi, task)) - 1.0) < 1e-5


def test_few_steps_reduce_loss(robot):
    torch.manual_seed(0)
    x, xi, task = _batch(robot)
    model = TemporalUnet(ModelConfig(**SMALL))
    tr = DiffusionTrainer(NoiseSchedule())
    t_eval = torch.arange(16) * 6
    eps = torch.randn(x.shape, generator=torch.Generator().manual_seed(1))

    def eval_loss():
        with torch.no_grad():
            return float(tr.loss(model.eval(), x, xi, task, t=t_eval, eps=eps))

    before = eval_loss()
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    g = torch.Generator().manual_seed(0)
    model.train()
    for _ in range(40):
        loss = tr.loss(model, x, xi, task, generator=g)
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = eval_loss()
    assert after < 0.5 * before, (before, after)


def test_lr_schedule_and_batch_order():
    f = lr_lambda(10, 110)
    assert f(0) == pytest.approx(0.1) and f(9) == pytest.approx(1.0) and f(10) == pytest.approx(1.0)
    assert f(60) == pytest.approx(0.5) and f(110) == pytest.approx(0.0, abs=1e-12)
    o = BatchOrder(10, seed=3)
    first_epoch = np.concatenate([o.batch(s, 4) for s in range(2)] + [o.batch(2, 4)[:2]])
    assert sorted(first_epoch.tolist()) == list(range(10))  # an epoch visits every sample once
    assert np.array_equal(BatchOrder(10, 3).batch(7, 4), o.batch(7, 4))


def _train_args(data, out, *extra):
    return ["--data", str(data), "--out", str(out), "--batch-size", "16", "--max-steps", "6", "--warmup-steps", "2",
            "--log-every", "2", "--val-every", "3", "--ckpt-every", "3", "--val-fraction", "0.1", "--no-progress",
            "--down-dims", "8", "16", "32", "--kernel-size", "3", "--timestep-embed-dim", "16",
            "--embodiment-embed-dim", "16", "--embodiment-hidden-dim", "32", "--threads", "1", *extra]


def test_train_cli_resume_is_exact(tmp_path, robot, capsys):
    data = write_synthetic_dataset(tmp_path / "ds", robot, 120, horizon=16, seed=2)
    train_main(_train_args(data, tmp_path / "a"))
    train_main(_train_args(data, tmp_path / "b", "--stop-at", "3"))
    ck = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=False)
    assert ck["step"] == 3
    train_main(_train_args(data, tmp_path / "b", "--resume"))
    fa = torch.load(tmp_path / "a" / "final.pt", weights_only=False)
    fb = torch.load(tmp_path / "b" / "final.pt", weights_only=False)
    for k in fa["ema"]:
        assert torch.allclose(fa["ema"][k], fb["ema"][k], atol=1e-6), k
    prov = fa["provenance"]
    assert prov["training"]["steps"] == 6 and prov["dataset"]["count"] == 120 and prov["dataset"]["heldout"] == 12
    assert np.isfinite(prov["training"]["final_train_loss"]) and np.isfinite(prov["training"]["final_val_loss_ema"])
    assert prov["training"]["samples_per_s_median"] > 0
    held = json.loads((tmp_path / "a" / "heldout.json").read_text())
    assert len(held["seeds"]) == 12
    events = [json.loads(line)["event"] for line in (tmp_path / "a" / "train_log.jsonl").read_text().splitlines()]
    assert events[0] == "start" and events[-1] == "done" and "val" in events
    # a resume with another model size is refused
    with pytest.raises(SystemExit, match="model config differs"):
        train_main(_train_args(data, tmp_path / "b", "--resume", "--kernel-size", "5"))


def test_fine_tuning_from_onnx_with_the_geometry_terms_resumes_exactly(tmp_path, robot, small_model):
    from deft_train.export import export_bundle
    from test_export import _bundle

    export_bundle(_bundle(robot, small_model), small_model, tmp_path / "start.onnx", tmp_path / "start.json", "start")
    data = write_synthetic_dataset(tmp_path / "ds", robot, 120, horizon=16, seed=2)
    recipe = ("--init-onnx", str(tmp_path / "start.onnx"), "--constraint-weight", "2e-5", "--floor-weight", "2e-4",
              "--cond-dropout", "0.25")
    # No step: the exported weights come back as they were (EMA included).
    train_main(_train_args(data, tmp_path / "zero", *recipe, "--max-steps", "0"))
    f0 = torch.load(tmp_path / "zero" / "final.pt", weights_only=False)
    for k, v in small_model.state_dict().items():
        assert torch.allclose(f0["ema"][k], v, atol=1e-6), k
    train_main(_train_args(data, tmp_path / "a", *recipe))
    train_main(_train_args(data, tmp_path / "b", *recipe, "--stop-at", "3"))
    train_main(_train_args(data, tmp_path / "b", *recipe, "--resume"))
    fa = torch.load(tmp_path / "a" / "final.pt", weights_only=False)
    fb = torch.load(tmp_path / "b" / "final.pt", weights_only=False)
    for k in fa["ema"]:
        assert torch.allclose(fa["ema"][k], fb["ema"][k], atol=1e-6), k
        assert not torch.equal(fa["ema"][k], f0["ema"][k]) or k.endswith("num_batches_tracked")
    tr = fa["provenance"]["training"]
    assert tr["objective"] == {"x0_mse": 1.0, "constraint": 2e-5, "floor": 2e-4, "cond_dropout": 0.25}
    assert tr["init"]["onnx"] == "start.onnx" and tr["init"]["max_abs_error"] <= 1e-4
    logged = [json.loads(line) for line in (tmp_path / "a" / "train_log.jsonl").read_text().splitlines()]
    parts = [e for e in logged if e["event"] == "train"]
    assert all({"mse", "constraint", "floor"} <= set(e) for e in parts)
    # another objective on resume is refused
    with pytest.raises(SystemExit, match="objective differs"):
        train_main(_train_args(data, tmp_path / "b", "--init-onnx", str(tmp_path / "start.onnx"), "--resume"))
