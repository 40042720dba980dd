"""The card's dataset provenance and the training ξ shipped beside it (deft-train-xi/1)."""

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import safetensors.numpy

from deft_train import REPO_ROOT
from deft_train.card import (
    TRAIN_XI_SCHEMA,
    CardError,
    attach_train_xi,
    build_card,
    dataset_provenance,
    encode_train_xi,
    gen_data_command,
    read_dataset_xi,
    write_card,
    write_train_xi,
)
from deft_train.dataset import write_synthetic_dataset

SHIPPED_CARDS = ["deft-panda.json", "deft-panda-guidance0.json", "deft-panda-nocond.json"]


def _strings(x):
    if isinstance(x, dict):
        for v in x.values():
            yield from _strings(v)
    elif isinstance(x, list):
        for v in x:
            yield from _strings(v)
    elif isinstance(x, str):
        yield x


def test_train_xi_file_layout_round_trips(tmp_path):
    xi = np.arange(3 * 28, dtype=np.float32).reshape(3, 28) * np.float32(0.37) - np.float32(3)
    b = encode_train_xi(xi)
    n = int.from_bytes(b[:8], "little")
    assert n % 8 == 0 and len(b) == 8 + n + xi.nbytes
    header = json.loads(b[8:8 + n])
    assert header["__metadata__"]["schema"] == TRAIN_XI_SCHEMA and header["__metadata__"]["count"] == "3"
    assert header["embodiment"] == {"data_offsets": [0, xi.nbytes], "dtype": "F32", "shape": [3, 28]}
    # Compact, sorted keys: the bytes the Rust writer makes (tests/suite/eval_ood.rs compares them).
    assert b[8:8 + n].rstrip(b" ") == json.dumps(header, sort_keys=True, separators=(",", ":")).encode()
    p = tmp_path / "x.safetensors"
    p.write_bytes(b)
    np.testing.assert_array_equal(safetensors.numpy.load_file(str(p))["embodiment"], xi)
    assert encode_train_xi(xi.copy()) == b
    with pytest.raises(CardError, match="float32"):
        encode_train_xi(xi.astype(np.float64))


def test_write_train_xi_is_the_datasets_xi_in_order(tmp_path, robot):
    data = write_synthetic_dataset(tmp_path / "ds", robot, 50, horizon=8, seed=3, shard_size=16)
    entry = write_train_xi(data, tmp_path / "m.train-xi.safetensors")
    raw = read_dataset_xi(data)
    assert raw.shape == (50, 28) and raw.dtype == np.float32
    stored = safetensors.numpy.load_file(str(tmp_path / "m.train-xi.safetensors"))["embodiment"]
    np.testing.assert_array_equal(stored, raw)
    b = (tmp_path / "m.train-xi.safetensors").read_bytes()
    assert entry == {"file": "m.train-xi.safetensors", "format": TRAIN_XI_SCHEMA,
                     "sha256": hashlib.sha256(b).hexdigest(), "bytes": len(b), "count": 50}


def test_dataset_provenance_has_the_command_and_no_machine_path(tmp_path, robot):
    data = write_synthetic_dataset(tmp_path / "panda-50-s3", robot, 50, horizon=8, seed=3, shard_size=16)
    manifest = json.loads((data / "manifest.json").read_text())
    params = {"count": 50, "task": "both", "seed": 3, "shard_size": 16,
              "sample": {"horizon": 8, "duration": 5.0, "hard_share": 0.5}}
    recorded = {"dir": str(data.resolve()), "count": 50, "generator_params": manifest["params"]}
    d = dataset_provenance(recorded, data)
    assert "dir" not in d and d["name"] == "panda-50-s3"
    assert not any(s.startswith("/") for s in _strings(d))
    assert len(d["manifest_sha256"]) == 64 and len(d["shards_sha256"]) == 64
    assert gen_data_command(params, "panda-50-s3") == (
        "deft gen-data --count 50 --task both --seed 3 --shard-size 16 --hard-share 0.5 --horizon 8 --duration 5.0 "
        "--out data/panda-50-s3")
    # Another dataset than the one the model was trained on is refused.
    with pytest.raises(CardError, match="trajectories"):
        dataset_provenance({**recorded, "count": 51}, data)
    with pytest.raises(CardError, match="generator params"):
        dataset_provenance({**recorded, "generator_params": {"seed": 4}}, data)


def test_build_card_and_attach_write_no_machine_path(tmp_path, robot):
    import torch

    from conftest import SMALL
    from deft_train.export import export_onnx
    from deft_train.model import ModelConfig, TemporalUnet
    from test_export import _bundle

    torch.manual_seed(0)
    model = TemporalUnet(ModelConfig(**SMALL)).eval()
    data = write_synthetic_dataset(tmp_path / "ds", robot, 40, horizon=16, seed=1, shard_size=16)
    bundle = _bundle(robot, model)
    bundle["provenance"] = {"dataset": {"dir": str(data.resolve()), "count": 40,
                                        "generator_params": json.loads((data / "manifest.json").read_text())["params"]}}
    onnx_path = export_onnx(model, tmp_path / "m.onnx")
    card = build_card(bundle, onnx_path, 17, "m")
    assert "dir" not in card["provenance"]["dataset"] and card["provenance"]["dataset"]["name"] == "ds"
    write_card(card, tmp_path / "m.json")
    attach_train_xi(tmp_path / "m.json", data)
    ds = json.loads((tmp_path / "m.json").read_text())["provenance"]["dataset"]
    assert ds["train_xi"]["file"] == "m.train-xi.safetensors" and ds["train_xi"]["count"] == 40
    assert (tmp_path / "m.train-xi.safetensors").is_file()
    assert not any(s.startswith("/") for s in _strings(ds))
    with pytest.raises(CardError, match="beside the card"):
        attach_train_xi(tmp_path / "m.json", data, tmp_path / "sub" / "x.safetensors")


@pytest.mark.parametrize("name", SHIPPED_CARDS)
def test_shipped_cards_name_their_training_data_by_command_and_hash(name):
    card = json.loads((REPO_ROOT / "models" / name).read_text())
    ds = card["provenance"]["dataset"]
    assert "dir" not in ds
    assert not any(s.startswith("/") for s in _strings(card["provenance"])), "a machine path in the provenance"
    assert ds["command"] == ("deft gen-data --count 120000 --task both --seed 1 --shard-size 4096 --hard-share 0.5 "
                             "--horizon 64 --duration 5.0 --out data/panda-120000-s1")
    assert ds["count"] == 120000 and len(ds["manifest_sha256"]) == 64 and len(ds["shards_sha256"]) == 64
    xi = ds["train_xi"]
    path = REPO_ROOT / "models" / xi["file"]
    b = path.read_bytes()
    assert hashlib.sha256(b).hexdigest() == xi["sha256"] and len(b) == xi["bytes"]
    stored = safetensors.numpy.load_file(str(path))["embodiment"]
    assert stored.shape == (120000, 28) == (xi["count"], 28)


def test_each_shipped_card_names_the_training_set_it_was_trained_on():
    deft, guided, nocond = (json.loads((REPO_ROOT / "models" / n).read_text())["provenance"]["dataset"]
                            for n in SHIPPED_CARDS)
    # The model and its guidance-0 export are one network: one training set, one ξ file.
    assert deft["train_xi"] == guided["train_xi"] and deft["shards_sha256"] == guided["shards_sha256"]
    # The NoConditioning ablation was trained on the same command's output before the generator's timing
    # changed: other shards, and its own ξ file beside its card (ID/OOD of its own training set).
    assert nocond["shards_sha256"] != deft["shards_sha256"]
    assert nocond["train_xi"]["file"] == "deft-panda-nocond.train-xi.safetensors"
    assert nocond["train_xi"]["sha256"] != deft["train_xi"]["sha256"]
    for ds in (deft, nocond):
        assert Path(ds["train_xi"]["file"]).name == ds["train_xi"]["file"]
