"""Fixtures: the runtime tree (scripts/runtime_tree.py) and a server started from it."""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
DEPLOY = HERE.parent
REPO = DEPLOY.parent
sys.path.insert(0, str(REPO / "scripts"))
sys.path.insert(0, str(DEPLOY))

import runtime_tree  # noqa: E402

MODEL = REPO / "tests" / "fixtures" / "tiny-denoiser.json"


def fresh_tree(request, *extra: str) -> Path:
    """A new tree under target/ (world-searchable, unlike pytest's 0700 temp folders: the tree runs as
    the image's user), removed after the test session."""
    base = REPO / "target" / "runtime-trees"
    base.mkdir(parents=True, exist_ok=True)
    holder = Path(tempfile.mkdtemp(prefix="pytest-", dir=base))
    os.chmod(holder, 0o755)
    request.addfinalizer(lambda: shutil.rmtree(holder, ignore_errors=True))
    out = holder / "opt-deft"
    rc = runtime_tree.main(["build", str(out), "--model", str(MODEL), *extra])
    assert rc == 0, "runtime tree build failed (is target/release/deft built? cargo build --release --locked)"
    return out


@pytest.fixture(scope="session")
def tree(request) -> Path:
    given = os.environ.get("DEFT_RUNTIME_TREE")
    if given:
        runtime_tree.load_spec(given)
        return Path(given)
    return fresh_tree(request)


@pytest.fixture(scope="session")
def server(tree):
    with runtime_tree.Server(tree) as s:
        s.wait_healthy()
        yield s
