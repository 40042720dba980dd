import json

import numpy as np
import onnx
import pytest
import torch

from deft_train.card import CardError, load_card
from deft_train.diffusion import ScheduleConfig, inference_timesteps
from deft_train.export import ExportError, check_onnx, export_bundle, export_onnx, verify_parity
from deft_train.model import ModelConfig, TemporalUnet, count_params
from deft_train.sampler import OnnxDenoiser, TorchDenoiser


def _bundle(robot, model):
    return {"ema": model.state_dict(), "model_config": model.cfg.to_dict(),
            "schedule_config": ScheduleConfig().to_dict(),
            "params": count_params(model), "robot": robot.name, "joint_names": list(robot.joint_names),
            "normalization": {"q_lo": robot.q_lo.tolist(), "q_hi": robot.q_hi.tolist(),
                              "qd_max": robot.qd_max.tolist()},
            "horizon_s": 5.0, "dt": 5.0 / 15, "provenance": {"dataset": {"count": 0}}}


@pytest.fixture(scope="module")
def exported(tmp_path_factory, robot):
    torch.manual_seed(0)
    from conftest import SMALL
    model = TemporalUnet(ModelConfig(**SMALL)).eval()
    d = tmp_path_factory.mktemp("export")
    card = export_bundle(_bundle(robot, model), model, d / "m.onnx", d / "m.json", "m", default_steps=25)
    return model, d / "m.onnx", d / "m.json", card


def test_onnx_contract(exported):
    _, path, _, _ = exported
    m = onnx.load(str(path))
    assert [i.name for i in m.graph.input] == ["sample", "timestep", "embodiment", "task"]
    assert [o.name for o in m.graph.output] == ["x0"]
    types = [i.type.tensor_type.elem_type for i in m.graph.input]
    assert types == [onnx.TensorProto.FLOAT, onnx.TensorProto.INT64, onnx.TensorProto.FLOAT, onnx.TensorProto.FLOAT]
    dims = {i.name: [d.dim_param or d.dim_value for d in i.type.tensor_type.shape.dim]
            for i in list(m.graph.input) + list(m.graph.output)}
    assert dims == {"sample": ["batch", 16, 14], "timestep": ["batch"], "embodiment": ["batch", 28],
                    "task": ["batch", 2],
                    "x0": ["batch", 16, 14]}
    assert {o.domain: o.version for o in m.opset_import}[""] == 17
    assert sorted(p.name for p in path.parent.iterdir()) == ["m.json", "m.onnx"]  # one file, no external data


@pytest.mark.parametrize("b", [1, 5])
def test_dynamic_batch_and_parity(exported, b):
    model, path, _, _ = exported
    rng = np.random.default_rng(b)
    x = rng.standard_normal((b, 16, 14)).astype(np.float32)
    t = rng.integers(0, 100, b)
    xi = rng.uniform(-1, 1, (b, 28)).astype(np.float32)
    task = np.eye(2, dtype=np.float32)[rng.integers(0, 2, b)]
    y = OnnxDenoiser(path)(x, t, xi, task)
    assert y.shape == (b, 16, 14) and y.dtype == np.float32
    assert np.abs(y - TorchDenoiser(model)(x, t, xi, task)).max() <= 1e-4
    # per-sample timesteps in one batch: row i equals a lone call at t_i
    if b > 1:
        lone = OnnxDenoiser(path)(x[1:2], t[1:2], xi[1:2], task[1:2])
        assert np.abs(lone[0] - y[1]).max() < 1e-5


def test_parity_check_can_fail(exported):
    model, path, _, _ = exported
    other = TemporalUnet(model.cfg).eval()  # different weights
    with pytest.raises(ExportError, match="max abs error"):
        verify_parity(other, path, batches=(2,))


def test_contract_check_rejects_renamed_input(exported, tmp_path):
    model, path, _, _ = exported
    m = onnx.load(str(path))
    m.graph.input[2].name = "xi"
    for n in m.graph.node:
        n.input[:] = ["xi" if i == "embodiment" else i for i in n.input]
    bad = tmp_path / "bad.onnx"
    onnx.save(m, str(bad))
    with pytest.raises(ExportError, match=r"inputs are \['sample', 'timestep', 'xi', 'task'\]"):
        check_onnx(bad, model.cfg, 17)


def test_card_fields(exported, robot):
    model, path, card_path, card = exported
    c = load_card(card_path)
    assert c == json.loads(card_path.read_text()) and c["schema_version"] == "deft-model-card/1"
    assert c["joint_names"] == list(robot.joint_names) and c["n_joints"] == 7 and c["robot"] == "panda"
    assert c["horizon"] == 16 and np.isclose(c["dt"] * 15, c["horizon_s"])
    assert c["task_order"] == ["unconstrained", "constrained"]
    assert c["normalization"]["q_lo"] == robot.q_lo.tolist() and c["normalization"]["qd_max"] == robot.qd_max.tolist()
    assert c["schedule"]["name"] == "squaredcos_cap_v2" and len(c["schedule"]["alphas_cumprod"]) == 100
    assert c["prediction_type"] == "sample"
    assert c["inference"]["default_steps"] == 25 and c["inference"]["timesteps"] == inference_timesteps(100, 25)
    assert c["onnx"]["opset"] == 17 and c["onnx"]["bytes"] == path.stat().st_size
    assert [i["name"] for i in c["onnx"]["inputs"]] == ["sample", "timestep", "embodiment", "task"]
    assert c["architecture"]["params"] == count_params(model)
    assert c["provenance"]["export"]["parity_max_abs_err"] <= 1e-4
    assert set(c["provenance"]["export"]["versions"]) == {"torch", "onnx", "onnxruntime"}


def test_card_errors_name_field(exported, tmp_path):
    _, _, card_path, _ = exported
    c = json.loads(card_path.read_text())
    c["inference"]["timesteps"] = list(range(24, -1, -1))
    p = tmp_path / "c.json"
    p.write_text(json.dumps(c))
    with pytest.raises(CardError, match="'inference.timesteps'"):
        load_card(p)
    c = json.loads(card_path.read_text())
    c["normalization"]["q_hi"] = c["normalization"]["q_hi"][:6]
    p.write_text(json.dumps(c))
    with pytest.raises(CardError, match="'normalization.q_hi' must have 7"):
        load_card(p)


def test_default_size_exports(tmp_path):
    torch.manual_seed(0)
    model = TemporalUnet(ModelConfig()).eval()
    path = export_onnx(model, tmp_path / "d.onnx")
    assert verify_parity(model, path, batches=(1, 16)) <= 1e-4
    assert path.stat().st_size < 20e6
