import json

import numpy as np
import pytest
import safetensors.numpy

from deft_train.dataset import (
    DatasetError,
    iter_shards,
    load_dataset,
    read_manifest,
    split_indices,
    synthetic_samples,
    write_dataset,
    write_synthetic_dataset,
)
from deft_train.normalization import Normalizer, clamp_bounds


def test_normalization_formulas_and_round_trip(robot, rng):
    norm = Normalizer.from_robot(robot)
    assert np.allclose(norm.pos(robot.q_lo), -1) and np.allclose(norm.pos(robot.q_hi), 1)
    assert np.allclose(norm.vel(robot.qd_max), 1) and np.allclose(norm.vel(-robot.qd_max), -1)
    mid = (robot.q_lo + robot.q_hi) / 2
    assert np.allclose(norm.pos(mid), 0, atol=1e-6)
    q = rng.uniform(robot.q_lo, robot.q_hi, size=(5, 16, 7))
    qd = rng.uniform(-robot.qd_max, robot.qd_max, size=(5, 16, 7))
    x = norm.traj(q, qd)
    assert x.shape == (5, 16, 14) and x.dtype == np.float32
    # explicit formula, per joint
    assert np.allclose(x[..., :7], 2 * (q - robot.q_lo) / (robot.q_hi - robot.q_lo) - 1, atol=1e-6)
    assert np.allclose(x[..., 7:], qd / robot.qd_max, atol=1e-6)
    q2, qd2 = norm.traj_inv(x)
    assert np.abs(q2 - q).max() < 1e-5 and np.abs(qd2 - qd).max() < 1e-5
    xi = robot.nominal_embodiment()
    e = norm.embodiment(xi)
    assert np.allclose(e, np.repeat([-1.0, 1.0, -1.0, 1.0], 7), atol=1e-6)
    xi2 = np.concatenate([robot.q_lo + 0.1, robot.q_hi - 0.2, -0.5 * robot.qd_max, 0.0 * robot.qd_max])
    assert np.abs(norm.embodiment_inv(norm.embodiment(xi2)) - xi2).max() < 1e-5
    lo, hi = clamp_bounds(norm.embodiment(xi2)[None], 16)
    assert lo.shape == (1, 16, 14)
    assert np.allclose(lo[0, 0, 7:], -0.5) and np.allclose(hi[0, 0, 7:], 0.0)


def test_write_then_load(tmp_path, robot):
    d = write_synthetic_dataset(tmp_path / "ds", robot, 300, horizon=16, seed=3, shard_size=128)
    man = read_manifest(d)
    assert man.count == 300 and len(man.shards) == 3 and man.shards[-1]["count"] == 44
    assert abs(man.horizon_s - 5.0) < 1e-9
    shards = list(iter_shards(d, robot))
    assert [len(s.positions) for s in shards] == [128, 128, 44]
    data, _ = load_dataset(d, robot)
    assert data.x.shape == (300, 16, 14) and data.xi.shape == (300, 28) and data.task.shape == (300,)
    norm = Normalizer.from_robot(robot)
    raw = np.concatenate([s.positions for s in shards])
    assert np.array_equal(data.x[..., :7], norm.pos(raw))
    # synthetic data are valid training data: inside ξ (positions and velocities), at rest at both ends
    lo, hi = clamp_bounds(data.xi, 16)
    assert np.all(data.x >= lo - 1e-5) and np.all(data.x <= hi + 1e-5)
    assert np.allclose(data.x[:, [0, -1], 7:], 0, atol=1e-6)
    assert set(np.unique(data.task)) == {0, 1}
    data_lim, _ = load_dataset(d, robot, limit=150)
    assert len(data_lim) == 150 and np.array_equal(data_lim.x, data.x[:150])


def test_split_is_seeded_and_disjoint():
    a_tr, a_va = split_indices(1000, 0.05, seed=1)
    b_tr, b_va = split_indices(1000, 0.05, seed=1)
    c_tr, c_va = split_indices(1000, 0.05, seed=2)
    assert np.array_equal(a_va, b_va) and not np.array_equal(a_va, c_va)
    assert len(a_va) == 50 and len(a_tr) == 950 and not set(a_tr) & set(a_va)


def _dataset(tmp_path, robot, mutate=None, m=8, horizon=16):
    s = synthetic_samples(robot, m, horizon, 5.0, seed=0)
    if mutate:
        mutate(s)
    return write_dataset(tmp_path / "bad", robot, s, horizon, 5.0 / (horizon - 1))


@pytest.mark.parametrize("mutate,msg", [
    (lambda s: s.update(velocities=s["velocities"][:, :, :6].copy()),
     r"tensor 'velocities' has shape \[8, 16, 6\], expected \[8, 16, 7\]"),
    (lambda s: s.update(embodiment=s["embodiment"].astype(np.float64)),
     "tensor 'embodiment' has dtype F64, expected F32"),
    (lambda s: s.update(task=s["task"].astype(np.int32)), "tensor 'task' has dtype I32, expected U8"),
    (lambda s: s.update(seed=s["seed"][:5].copy()), r"tensor 'seed' has shape \[5\], expected \[8\]"),
    (lambda s: s.pop("seed"), "missing tensor 'seed'"),
    (lambda s: s["task"].__setitem__(2, 2), "tensor 'task' has value 2 at sample 2"),
    (lambda s: s["positions"].__setitem__((1, 3, 0), np.nan), "tensor 'positions' has a non-finite value .sample 1"),
])
def test_bad_shard_names_field(tmp_path, robot, mutate, msg):
    d = _dataset(tmp_path, robot, mutate)
    with pytest.raises(DatasetError, match=msg):
        load_dataset(d, robot)


def test_bad_manifest_names_field(tmp_path, robot):
    d = _dataset(tmp_path, robot)
    man = json.loads((d / "manifest.json").read_text())
    bad = dict(man, count=9)
    (d / "manifest.json").write_text(json.dumps(bad))
    with pytest.raises(DatasetError, match="'count' is 9 but the shards hold 8"):
        load_dataset(d, robot)
    bad = dict(man, joint_names=man["joint_names"][::-1])
    (d / "manifest.json").write_text(json.dumps(bad))
    with pytest.raises(DatasetError, match="'joint_names'"):
        load_dataset(d, robot)
    bad = {k: v for k, v in man.items() if k != "horizon"}
    (d / "manifest.json").write_text(json.dumps(bad))
    with pytest.raises(DatasetError, match="missing field 'horizon'"):
        load_dataset(d, robot)
    bad = dict(man, horizon=32)
    (d / "manifest.json").write_text(json.dumps(bad))
    with pytest.raises(DatasetError, match="metadata 'horizon' is 16, manifest says 32"):
        load_dataset(d, robot)


def test_bad_shard_schema(tmp_path, robot):
    d = _dataset(tmp_path, robot)
    s = synthetic_samples(robot, 8, 16, 5.0, seed=0)
    safetensors.numpy.save_file(s, str(d / "shard-00000.safetensors"), metadata={"schema": "other/9"})
    with pytest.raises(DatasetError, match="metadata 'schema' is 'other/9'"):
        load_dataset(d, robot)
