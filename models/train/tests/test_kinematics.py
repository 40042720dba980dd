"""The training losses' differentiable FK and geometry terms against the Rust side and by construction."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from deft_train.diffusion import DiffusionTrainer, GeometryLoss, GeometryWeights, NoiseSchedule
from deft_train.kinematics import Kinematics, RobotExtras
from deft_train.normalization import Normalizer

FIXTURE = Path(__file__).parent / "fixtures" / "fk-rust.json"


@pytest.fixture(scope="module")
def geometry(robot):
    return GeometryLoss(robot)


def test_fk_matches_the_rust_kinematics(robot):
    ex = RobotExtras.load(robot)
    kin = Kinematics(robot, [ex.tcp_link, "panda_link8"])
    for case in json.loads(FIXTURE.read_text())["cases"]:
        m = kin.forward(torch.tensor(case["q"], dtype=torch.float64)).numpy()
        assert np.abs(m[0, :3, 3] - case["tcp_position"]).max() < 1e-12
        assert np.abs(m[0, :3, :3] - np.array(case["tcp_rotation"])).max() < 1e-12
        assert np.abs(m[1, :3, 3] - case["flange_position"]).max() < 1e-12


def test_fk_batches_and_has_gradients(robot):
    ex = RobotExtras.load(robot)
    kin = Kinematics(robot, [ex.tcp_link])
    q = torch.tensor(json.loads(FIXTURE.read_text())["cases"][1]["q"], dtype=torch.float64)
    qb = q.expand(3, 2, 7).clone().requires_grad_(True)
    out = kin.forward(qb)
    assert out.shape == (3, 2, 1, 4, 4)
    assert torch.allclose(out[2, 1], kin.forward(q))
    out[..., 2, 3].sum().backward()  # d(height)/dq
    assert qb.grad is not None and qb.grad.abs().sum() > 0
    assert qb.grad[..., 0].abs().max() < 1e-12  # joint 1 turns about the vertical: no height change


def _constant_trajectory(robot, q, horizon=16):
    x = np.zeros((1, horizon, 14), dtype=np.float32)
    x[0, :, :7] = Normalizer.from_robot(robot).pos(np.asarray(q))
    return torch.from_numpy(x)


def test_geometry_terms_are_zero_on_the_constraint_and_grow_off_it(robot, geometry):
    q = json.loads(FIXTURE.read_text())["cases"][0]["q"]  # READY: far above the floor
    x0 = _constant_trajectory(robot, q)
    on = geometry.terms(x0, x0, torch.ones(1))
    assert float(on["constraint"]) < 1e-8 and float(on["floor"]) == 0.0
    bent = x0.clone()
    bent[0, 5:10, 1] += 0.05  # shoulder forward on a few waypoints: the TCP drops and reaches out
    off = geometry.terms(bent, x0, torch.ones(1))
    assert float(off["plane_m"]) > 0.01 and float(off["constraint"]) > 0.5
    assert float(geometry.terms(bent, x0, torch.zeros(1))["constraint"]) == 0.0  # unconstrained: no term


def test_floor_term_sees_a_link_below_the_floor(robot, geometry):
    # Shoulder folded down past horizontal: the hand goes below z = 0 (the validator's floor check fails).
    q = [0.0, 1.7, 0.0, -0.1, 0.0, 1.5, 0.785]
    assert float(geometry.terms(_constant_trajectory(robot, q), _constant_trajectory(robot, q),
                                torch.zeros(1))["floor"]) > 1.0


def test_loss_terms_without_weights_is_the_plain_loss(small_model, rng):
    tr = DiffusionTrainer(NoiseSchedule())
    x0 = torch.from_numpy(rng.uniform(-1, 1, (4, 16, 14)).astype(np.float32))
    xi = torch.from_numpy(np.tile(np.r_[-np.ones(7), np.ones(7), -np.ones(7), np.ones(7)], (4, 1)).astype(np.float32))
    task = torch.eye(2)[[0, 1, 0, 1]]
    plain = tr.loss(small_model, x0, xi, task, generator=torch.Generator().manual_seed(3))
    terms = tr.loss_terms(small_model, x0, xi, task, generator=torch.Generator().manual_seed(3))
    assert terms["loss"].detach().item() == plain.detach().item()


def test_cond_dropout_zeroes_the_model_inputs_not_the_clamp(small_model, rng):
    seen = {}

    class Spy(torch.nn.Module):
        def forward(self, x, t, xi, task):
            seen.update(x=x, xi=xi, task=task)
            return small_model(x, t, xi, task)

    tr = DiffusionTrainer(NoiseSchedule())
    x0 = torch.from_numpy(rng.uniform(-0.5, 0.5, (64, 16, 14)).astype(np.float32))
    xi = torch.from_numpy(np.tile(np.r_[-0.5 * np.ones(7), 0.5 * np.ones(7), -np.ones(7), np.ones(7)],
                                  (64, 1)).astype(np.float32))
    task = torch.eye(2)[rng.integers(0, 2, 64)]
    tr.loss_terms(Spy(), x0, xi, task, generator=torch.Generator().manual_seed(0),
                  weights=GeometryWeights(cond_dropout=0.5))
    dropped = (seen["xi"].abs().sum(-1) == 0)
    assert 10 < int(dropped.sum()) < 54  # about half
    assert bool((seen["task"][dropped] == 0).all()) and bool((seen["task"][~dropped].sum(-1) == 1).all())
    assert float(seen["x"][..., :7].abs().max()) <= 0.5 + 1e-6  # clamped to the real ξ, dropped or not
