"""Fixtures: the runtime tree (the container image's files, assembled by scripts/runtime_tree.py from
the release build) and `deft serve` started from it with only the image's environment."""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[2]
sys.path.insert(0, str(REPO / "scripts"))
sys.path.insert(0, str(HERE.parent))

import runtime_tree  # noqa: E402

MODEL = REPO / "tests" / "fixtures" / "tiny-denoiser.json"


@pytest.fixture(scope="session")
def tree(request) -> Path:
    """DEFT_RUNTIME_TREE when set (built by `make runtime-tree`), else a fresh tree from target/release."""
    given = os.environ.get("DEFT_RUNTIME_TREE")
    if given:
        runtime_tree.load_spec(given)  # fails when it is not a tree
        return Path(given)
    # Under target/ rather than the 0700 pytest temp folder: the tree runs as the image's user.
    base = REPO / "target" / "runtime-trees"
    base.mkdir(parents=True, exist_ok=True)
    holder = Path(tempfile.mkdtemp(prefix="pytest-", dir=base))
    os.chmod(holder, 0o755)
    request.addfinalizer(lambda: shutil.rmtree(holder, ignore_errors=True))
    out = holder / "opt-deft"
    rc = runtime_tree.main(["build", str(out), "--model", str(MODEL)])
    assert rc == 0, "runtime tree build failed (is target/release/deft built? cargo build --release --locked)"
    return out


@pytest.fixture(scope="session")
def server(tree):
    """One server for the plain tests (defaults of the image)."""
    with runtime_tree.Server(tree) as s:
        s.wait_healthy()
        yield s


@pytest.fixture(scope="module")
def slow_server(tree):
    """A server whose requests take long: one sample per denoiser call, 50 steps, one request waiting
    at most, so that a second request queues and a third is refused RESOURCE_EXHAUSTED."""
    env = {"DEFT_MAX_BATCH": "1", "DEFT_QUEUE_CAPACITY": "1", "DEFT_STEPS": "50", "DEFT_INTRA_THREADS": "1"}
    with runtime_tree.Server(tree, env=env) as s:
        s.wait_healthy()
        yield s
