"""Fixtures: the runtime tree (the container image's files, assembled by scripts/runtime_tree.py from
the release build) and `deft serve` started from it with only the image's environment.

The tests use the INSTALLED client (`pip install ./clients/python`, as `make test-ship` does): the
package's source is under src/, so nothing here puts it on sys.path; this folder's parent is on it for
the example script cell_controller.py only."""

from __future__ import annotations

import hashlib
import os
import shutil
import sys
import tempfile
from importlib import metadata
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[2]
sys.path.insert(0, str(REPO / "scripts"))
sys.path.insert(0, str(HERE.parent))

import runtime_tree  # noqa: E402 (scripts/ is put on sys.path just above)

MODEL = REPO / "tests" / "fixtures" / "tiny-denoiser.json"
PROTO = REPO / "proto" / "deft" / "v1" / "planner.proto"


def _installed_client() -> Path:
    """The installed deft_client's folder; fails when there is none or its stubs are of another proto."""
    try:
        import deft_client
    except ImportError as e:
        raise pytest.UsageError(f"deft_client is not installed ({e}): pip install ./clients/python") from None
    pkg = Path(deft_client.__file__).resolve().parent
    stamp = pkg / "_gen" / "PROTO_SHA256"
    if stamp.is_file() and stamp.read_text().strip() != hashlib.sha256(PROTO.read_bytes()).hexdigest():
        raise pytest.UsageError(f"the installed deft_client ({pkg}) was built from another {PROTO.name}: "
                                "reinstall it (pip install ./clients/python)")
    return pkg


def pytest_report_header(config):
    pkg = _installed_client()
    return f"deft_client {metadata.version('deft-client')} from {pkg}"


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
