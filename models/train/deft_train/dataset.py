"""Reader (and a small synthetic writer) for the training shards of docs/dataset-format.md.

A dataset folder holds `manifest.json` and `shard-NNNNN.safetensors`. Shards hold raw physical units;
`load_dataset` validates every shard against the manifest and the URDF (names the field on any mismatch)
and returns the normalized arrays of DESIGN.md §4. `iter_shards` streams shard by shard for datasets that
should not be materialized at once.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import safetensors.numpy
from safetensors import safe_open

from .normalization import Normalizer
from .robot import Robot

DATASET_SCHEMA = "deft-dataset/1"
SHARD_SCHEMA = "deft-shard/1"
TASK_ORDER = ("unconstrained", "constrained")


class DatasetError(ValueError):
    """A dataset file does not match docs/dataset-format.md; the message names the file and field."""


@dataclass
class Manifest:
    path: Path
    count: int
    horizon: int
    dt: float
    joint_names: list[str]
    task_order: list[str]
    shards: list[dict]
    params: dict
    stats: dict

    @property
    def horizon_s(self) -> float:
        return self.dt * (self.horizon - 1)


@dataclass
class RawShard:
    file: str
    positions: np.ndarray  # f32 [M, T, N]
    velocities: np.ndarray  # f32 [M, T, N]
    embodiment: np.ndarray  # f32 [M, 4N]
    task: np.ndarray  # u8 [M]
    seed: np.ndarray  # u64 [M]


@dataclass
class TrajectoryData:
    """Normalized training data (float32), DESIGN.md §4."""

    x: np.ndarray  # [M, T, 2N] positions then velocities, normalized
    xi: np.ndarray  # [M, 4N] normalized ξ
    task: np.ndarray  # [M] int64 task index
    seed: np.ndarray  # [M] uint64 per-sample generator seed
    horizon: int
    dt: float

    def __len__(self) -> int:
        return int(self.x.shape[0])

    def subset(self, idx: np.ndarray) -> TrajectoryData:
        return TrajectoryData(self.x[idx], self.xi[idx], self.task[idx], self.seed[idx], self.horizon, self.dt)


def _req(d: dict, key: str, typ, where: str):
    if key not in d:
        raise DatasetError(f"{where}: missing field '{key}'")
    v = d[key]
    if typ is int and isinstance(v, bool) or not isinstance(v, typ):
        raise DatasetError(f"{where}: field '{key}' has type {type(v).__name__}, expected {typ}")
    return v


def read_manifest(data_dir: str | Path) -> Manifest:
    data_dir = Path(data_dir)
    path = data_dir / "manifest.json"
    if not path.is_file():
        raise DatasetError(f"{path}: not found (a dataset folder needs manifest.json)")
    try:
        m = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise DatasetError(f"{path}: not valid JSON: {e}") from e
    where = str(path)
    schema = _req(m, "schema", str, where)
    if schema != DATASET_SCHEMA:
        raise DatasetError(f"{where}: field 'schema' is {schema!r}, expected {DATASET_SCHEMA!r}")
    count = _req(m, "count", int, where)
    horizon = _req(m, "horizon", int, where)
    dt = float(_req(m, "dt", (int, float), where))
    joint_names = _req(m, "joint_names", list, where)
    task_order = m.get("task_order", list(TASK_ORDER))
    if list(task_order) != list(TASK_ORDER):
        raise DatasetError(f"{where}: field 'task_order' is {task_order}, expected {list(TASK_ORDER)}")
    shards = _req(m, "shards", list, where)
    if horizon < 2:
        raise DatasetError(f"{where}: field 'horizon' is {horizon}, must be >= 2")
    if not (dt > 0 and math.isfinite(dt)):
        raise DatasetError(f"{where}: field 'dt' is {dt}, must be a positive number")
    total = 0
    for i, s in enumerate(shards):
        w = f"{where}: shards[{i}]"
        if not isinstance(s, dict):
            raise DatasetError(f"{w}: expected an object with 'file' and 'count'")
        _req(s, "file", str, w)
        c = _req(s, "count", int, w)
        if c < 0:
            raise DatasetError(f"{w}: field 'count' is negative")
        total += c
    if total != count:
        raise DatasetError(f"{where}: field 'count' is {count} but the shards hold {total}")
    return Manifest(path, count, horizon, dt, list(joint_names), list(task_order), shards,
                    m.get("params", {}), m.get("stats", {}))


def _check_tensor(f, file: str, name: str, dtype: str, shape: list[int | None]) -> None:
    if name not in f.keys():
        raise DatasetError(f"{file}: missing tensor '{name}'")
    sl = f.get_slice(name)
    got_dtype, got_shape = sl.get_dtype(), list(sl.get_shape())
    if got_dtype != dtype:
        raise DatasetError(f"{file}: tensor '{name}' has dtype {got_dtype}, expected {dtype}")
    if len(got_shape) != len(shape) or any(e is not None and g != e for g, e in zip(got_shape, shape, strict=True)):
        want = "[" + ", ".join("M" if e is None else str(e) for e in shape) + "]"
        raise DatasetError(f"{file}: tensor '{name}' has shape {got_shape}, expected {want}")


def read_shard(path: str | Path, horizon: int, n_joints: int, joint_names: list[str] | None = None,
               dt: float | None = None, expected_count: int | None = None) -> RawShard:
    """Read and validate one shard (every tensor's dtype and shape, metadata, task values, finiteness)."""
    path = Path(path)
    file = str(path)
    if not path.is_file():
        raise DatasetError(f"{file}: shard not found")
    n = n_joints
    with safe_open(file, framework="numpy") as f:
        meta = f.metadata() or {}
        if meta.get("schema") != SHARD_SCHEMA:
            raise DatasetError(f"{file}: metadata 'schema' is {meta.get('schema')!r}, expected {SHARD_SCHEMA!r}")
        if "horizon" in meta and int(meta["horizon"]) != horizon:
            raise DatasetError(f"{file}: metadata 'horizon' is {meta['horizon']}, manifest says {horizon}")
        if dt is not None and "dt" in meta and not math.isclose(float(meta["dt"]), dt, rel_tol=1e-6):
            raise DatasetError(f"{file}: metadata 'dt' is {meta['dt']}, manifest says {dt}")
        if joint_names is not None and "joint_names" in meta and meta["joint_names"].split(",") != list(joint_names):
            raise DatasetError(f"{file}: metadata 'joint_names' is {meta['joint_names']!r}, "
                               f"expected {','.join(joint_names)}")
        if "positions" not in f.keys():
            raise DatasetError(f"{file}: missing tensor 'positions'")
        m = f.get_slice("positions").get_shape()[0]
        _check_tensor(f, file, "positions", "F32", [m, horizon, n])
        _check_tensor(f, file, "velocities", "F32", [m, horizon, n])
        _check_tensor(f, file, "embodiment", "F32", [m, 4 * n])
        _check_tensor(f, file, "task", "U8", [m])
        _check_tensor(f, file, "seed", "U64", [m])
        if expected_count is not None and m != expected_count:
            raise DatasetError(f"{file}: holds {m} samples, manifest 'count' says {expected_count}")
        t = {k: f.get_tensor(k) for k in ("positions", "velocities", "embodiment", "task", "seed")}
    for k in ("positions", "velocities", "embodiment"):
        if not np.all(np.isfinite(t[k])):
            bad = int(np.argwhere(~np.isfinite(t[k]))[0][0])
            raise DatasetError(f"{file}: tensor '{k}' has a non-finite value (sample {bad})")
    if t["task"].size and t["task"].max() >= len(TASK_ORDER):
        bad = int(np.argmax(t["task"] >= len(TASK_ORDER)))
        raise DatasetError(f"{file}: tensor 'task' has value {int(t['task'][bad])} at sample {bad}, expected 0 or 1")
    return RawShard(file, t["positions"], t["velocities"], t["embodiment"], t["task"], t["seed"])


def iter_shards(data_dir: str | Path, robot: Robot) -> Iterator[RawShard]:
    """Stream the dataset shard by shard (validated, raw units)."""
    data_dir = Path(data_dir)
    man = read_manifest(data_dir)
    if list(man.joint_names) != list(robot.joint_names):
        raise DatasetError(f"{man.path}: field 'joint_names' {man.joint_names} does not match the URDF "
                           f"{list(robot.joint_names)}")
    for s in man.shards:
        yield read_shard(data_dir / s["file"], man.horizon, robot.n_joints, man.joint_names, man.dt, s["count"])


def normalize_shard(shard: RawShard, norm: Normalizer) -> tuple[np.ndarray, np.ndarray]:
    return norm.traj(shard.positions, shard.velocities), norm.embodiment(shard.embodiment)


def load_dataset(data_dir: str | Path, robot: Robot, limit: int | None = None) -> tuple[TrajectoryData, Manifest]:
    """Load the whole dataset (optionally the first `limit` samples), normalized."""
    man = read_manifest(data_dir)
    norm = Normalizer.from_robot(robot)
    xs, xis, tasks, seeds = [], [], [], []
    have = 0
    for shard in iter_shards(data_dir, robot):
        x, xi = normalize_shard(shard, norm)
        xs.append(x), xis.append(xi), tasks.append(shard.task.astype(np.int64)), seeds.append(shard.seed)
        have += len(x)
        if limit is not None and have >= limit:
            break
    if not xs:
        raise DatasetError(f"{man.path}: the dataset has no shards")
    data = TrajectoryData(np.concatenate(xs), np.concatenate(xis), np.concatenate(tasks), np.concatenate(seeds),
                          man.horizon, man.dt)
    if limit is not None:
        data = data.subset(np.arange(min(limit, len(data))))
    if len(data) == 0:
        raise DatasetError(f"{man.path}: the dataset is empty")
    return data, man


def split_indices(n: int, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Seeded train/held-out split. Held-out size is round(n·val_fraction), at least 1 when val_fraction > 0."""
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    perm = np.random.default_rng(seed).permutation(n)
    n_val = int(round(n * val_fraction))
    if val_fraction > 0:
        n_val = max(1, n_val)
    n_val = min(n_val, n - 1)
    return np.sort(perm[n_val:]), np.sort(perm[:n_val])


# --------------------------------------------------------------------------------------------------
# Synthetic data (tests and benchmarks only: same format as the Rust generator, not a motion planner)
# --------------------------------------------------------------------------------------------------

def min_jerk(q0: np.ndarray, q1: np.ndarray, horizon: int, duration: float) -> tuple[np.ndarray, np.ndarray]:
    """Minimum-jerk positions and velocities [.., T, N] from q0 to q1 (at rest at both ends)."""
    s = np.linspace(0.0, 1.0, horizon)[:, None]
    d = (q1 - q0)[..., None, :]
    pos = q0[..., None, :] + d * (10 * s**3 - 15 * s**4 + 6 * s**5)
    vel = d * (30 * s**2 - 60 * s**3 + 30 * s**4) / duration
    return pos, vel


def synthetic_samples(robot: Robot, count: int, horizon: int, horizon_s: float, seed: int) -> dict[str, np.ndarray]:
    """Random ξ (some joints reduced, locked or velocity-limited, one-sided included), start/goal inside ξ
    consistent with one-sided velocity ranges, minimum-jerk trajectories whose velocities stay inside ξ."""
    rng = np.random.default_rng(seed)
    n = robot.n_joints
    lo, hi, vmax = robot.q_lo, robot.q_hi, robot.qd_max
    q_min = np.tile(lo, (count, 1))
    q_max = np.tile(hi, (count, 1))
    qd_min = np.tile(-vmax, (count, 1))
    qd_max = np.tile(vmax, (count, 1))
    for i in range(count):
        k = rng.integers(1, 3)
        for j in rng.choice(n, size=k, replace=False):
            kind = rng.integers(0, 4)
            if kind == 0:  # reduced range
                w = rng.uniform(0.05, 0.9) * (hi[j] - lo[j])
                a = rng.uniform(lo[j], hi[j] - w)
                q_min[i, j], q_max[i, j] = a, a + w
            elif kind == 1:  # locked
                q_min[i, j] = q_max[i, j] = rng.uniform(lo[j], hi[j])
            elif kind == 2:  # reduced velocity
                f = rng.uniform(0.05, 0.9)
                qd_min[i, j], qd_max[i, j] = -f * vmax[j], f * vmax[j]
            else:  # one-sided velocity
                f = rng.uniform(0.05, 0.9)
                if rng.random() < 0.5:
                    qd_min[i, j], qd_max[i, j] = 0.0, f * vmax[j]
                else:
                    qd_min[i, j], qd_max[i, j] = -f * vmax[j], 0.0
    q0 = rng.uniform(q_min, q_max)
    q1 = rng.uniform(q_min, q_max)
    d = q1 - q0
    # respect one-sided ranges (move only the allowed way) and the velocity range (min-jerk peaks at 1.875×).
    d = np.where(qd_min >= 0, np.abs(d), d)
    d = np.where(qd_max <= 0, -np.abs(d), d)
    reach = np.where(d >= 0, qd_max, -qd_min) * horizon_s / 1.875 * 0.99
    d = np.sign(d) * np.minimum(np.abs(d), reach)
    q1 = np.clip(q0 + d, q_min, q_max)
    pos, vel = min_jerk(q0, q1, horizon, horizon_s)
    xi = np.concatenate([q_min, q_max, qd_min, qd_max], axis=1)
    return {
        "positions": pos.astype(np.float32),
        "velocities": vel.astype(np.float32),
        "embodiment": xi.astype(np.float32),
        "task": rng.integers(0, 2, size=count).astype(np.uint8),
        "seed": (np.uint64(seed) * np.uint64(1_000_003) + np.arange(count, dtype=np.uint64)).astype(np.uint64),
    }


def write_dataset(out_dir: str | Path, robot: Robot, samples: dict[str, np.ndarray], horizon: int, dt: float,
                  shard_size: int = 4096, params: dict | None = None) -> Path:
    """Write `samples` (the five shard tensors, raw units) as a dataset folder in the generator's format."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    m = len(samples["positions"])
    meta = {"schema": SHARD_SCHEMA, "horizon": str(horizon), "dt": repr(float(dt)),
            "joint_names": ",".join(robot.joint_names)}
    shards = []
    for k, start in enumerate(range(0, m, shard_size)):
        name = f"shard-{k:05d}.safetensors"
        part = {key: np.ascontiguousarray(v[start:start + shard_size]) for key, v in samples.items()}
        safetensors.numpy.save_file(part, str(out / name), metadata=meta)
        shards.append({"file": name, "count": len(part["positions"])})
    manifest = {
        "schema": DATASET_SCHEMA, "count": m, "horizon": horizon, "dt": float(dt),
        "joint_names": list(robot.joint_names), "task_order": list(TASK_ORDER), "shards": shards,
        "params": params or {}, "stats": {},
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2))
    return out


def write_synthetic_dataset(out_dir: str | Path, robot: Robot, count: int, horizon: int = 64, horizon_s: float = 5.0,
                            seed: int = 0, shard_size: int = 4096) -> Path:
    samples = synthetic_samples(robot, count, horizon, horizon_s, seed)
    return write_dataset(out_dir, robot, samples, horizon, horizon_s / (horizon - 1), shard_size,
                         params={"synthetic": True, "seed": seed, "task": "both"})
