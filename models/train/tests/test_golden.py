"""The checked-in golden fixture (tests/fixtures) must still be what the reference sampler computes."""

import json

import numpy as np
import pytest

from deft_train.card import card_normalizer, load_card, sha256_file
from deft_train.diffusion import inference_stride, inference_timesteps
from deft_train.export import check_onnx
from deft_train.golden import CASES, FIXTURES, TINY_CONFIG, run_case
from deft_train.model import ModelConfig
from deft_train.sampler import OnnxDenoiser

GOLDEN = FIXTURES / "golden-sampler.json"
ONNX = FIXTURES / "tiny-denoiser.onnx"
CARD = FIXTURES / "tiny-denoiser.json"


@pytest.fixture(scope="module")
def golden():
    return json.loads(GOLDEN.read_text())


def test_fixture_files(golden):
    assert ONNX.stat().st_size < 1_000_000
    card = load_card(CARD)
    assert golden["onnx_sha256"] == card["onnx"]["sha256"] == sha256_file(ONNX)
    check_onnx(ONNX, ModelConfig(**TINY_CONFIG), 17)
    assert golden["tolerance"] == 1e-4
    names = [c["name"] for c in golden["cases"]]
    assert names == [c[0] for c in CASES]
    cases = golden["cases"]
    assert {c["scheduler"] for c in cases} == {"ddpm", "ddim"} and {5, 25} <= {c["steps"] for c in cases}
    assert all(c["batch"] >= 3 for c in cases) and all({0, 1} <= set(c["task"]) for c in cases)
    xi = np.concatenate([np.asarray(c["embodiment"]) for c in cases])
    assert np.any(xi[:, :7] == xi[:, 7:14])  # a locked joint
    assert np.any(xi[:, 14:21] == 0) and np.any(xi[:, 21:] == 0)  # one-sided velocity ranges, both signs


def test_card_matches_urdf(robot):
    card = load_card(CARD)
    assert card["joint_names"] == list(robot.joint_names) and card["robot"] == robot.name
    norm = card_normalizer(card)
    assert np.array_equal(norm.q_lo, robot.q_lo) and np.array_equal(norm.q_hi, robot.q_hi)
    assert np.array_equal(norm.qd_max, robot.qd_max)


def test_golden_matches_reference_sampler(golden):
    card = load_card(CARD)
    den = OnnxDenoiser(ONNX, intra_op_threads=1)
    n_train = card["schedule"]["num_train_timesteps"]
    for case in golden["cases"]:
        assert case["timesteps"] == inference_timesteps(n_train, case["steps"])
        assert case["prev_timesteps"] == [t - inference_stride(n_train, case["steps"]) for t in case["timesteps"]]
        got = run_case(case, card, den)
        for key in ("x0_hat", "positions", "velocities", "x0_hat_per_step"):
            if key not in case["expected"]:
                continue
            want = np.asarray(case["expected"][key], np.float32)
            assert got[key].shape == want.shape, (case["name"], key)
            err = np.abs(got[key] - want).max()
            assert err <= 1e-5, (case["name"], key, err)
        q = got["positions"]
        xi = np.asarray(case["embodiment"], np.float32)
        assert np.all(q >= xi[:, None, :7] - 1e-5) and np.all(q <= xi[:, None, 7:14] + 1e-5)
        assert np.abs(q[:, 0] - np.asarray(case["q_start"])).max() < 1e-5
        assert np.abs(q[:, -1] - np.asarray(case["q_goal"])).max() < 1e-5
