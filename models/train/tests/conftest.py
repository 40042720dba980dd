import numpy as np
import pytest
import torch

from deft_train import set_threads
from deft_train.model import ModelConfig, TemporalUnet
from deft_train.robot import load_robot

# One thread: the test models are tiny, and on a loaded 2-core machine (CI builds Rust alongside) two
# OpenMP threads contend and run many times slower.
set_threads(1)

# Small enough that every test runs in well under a second of model time.
SMALL = dict(horizon=16, down_dims=(8, 16, 32), kernel_size=3, timestep_embed_dim=16, embodiment_embed_dim=16,
             embodiment_hidden_dim=32)


@pytest.fixture(scope="session")
def robot():
    return load_robot()


@pytest.fixture
def small_model():
    torch.manual_seed(0)
    return TemporalUnet(ModelConfig(**SMALL)).eval()


@pytest.fixture
def rng():
    return np.random.default_rng(0)
