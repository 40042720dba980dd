"""The deft.v1 stubs, generated from proto/deft/v1/planner.proto with grpcio-tools (never committed).

`load()` generates them into deft_client/_gen/ on first use and again whenever the proto changes (the
proto's SHA-256 is kept beside them), then imports them. `python -m deft_client.stubs` generates them
ahead of time (for an installed client without write access to its folder, say).

The proto is found through DEFT_PROTO_DIR, else the repository's proto/ folder (three levels up).
"""

from __future__ import annotations

import hashlib
import importlib
import os
import shutil
import sys
import tempfile
from pathlib import Path
from types import ModuleType

PROTO = "deft/v1/planner.proto"
GEN = Path(__file__).resolve().parent / "_gen"


def proto_dir() -> Path:
    d = os.environ.get("DEFT_PROTO_DIR")
    if d:
        return Path(d)
    return Path(__file__).resolve().parents[3] / "proto"


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def generate(out: Path = GEN) -> Path:
    """Run grpc_tools.protoc on the proto into `out` (atomically: a temporary folder, then renamed)."""
    from grpc_tools import protoc  # noqa: PLC0415 (only needed when generating)

    src = proto_dir()
    proto = src / PROTO
    if not proto.exists():
        raise FileNotFoundError(f"{proto} not found: set DEFT_PROTO_DIR to the folder holding {PROTO}")
    include = Path(protoc.__file__).resolve().parent / "_proto"  # the well-known types
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix="_gen.", dir=out.parent))
    try:
        rc = protoc.main(
            [
                "grpc_tools.protoc",
                f"-I{src}",
                f"-I{include}",
                f"--python_out={tmp}",
                f"--pyi_out={tmp}",
                f"--grpc_python_out={tmp}",
                PROTO,
            ]
        )
        if rc != 0:
            raise RuntimeError(f"grpc_tools.protoc failed ({rc}) on {proto}")
        for d in (tmp / "deft", tmp / "deft" / "v1"):
            (d / "__init__.py").touch()
        (tmp / "PROTO_SHA256").write_text(_digest(proto) + "\n")
        if out.exists():
            shutil.rmtree(out)
        tmp.rename(out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return out


def up_to_date(out: Path = GEN) -> bool:
    stamp = out / "PROTO_SHA256"
    proto = proto_dir() / PROTO
    if not stamp.exists():
        return False
    if not proto.exists():  # an installed client without the proto: trust what was generated
        return True
    return stamp.read_text().strip() == _digest(proto)


def load() -> tuple[ModuleType, ModuleType]:
    """(planner_pb2, planner_pb2_grpc), generated first when missing or stale."""
    if not up_to_date():
        generate()
    if str(GEN) not in sys.path:
        sys.path.insert(0, str(GEN))
    pb2 = importlib.import_module("deft.v1.planner_pb2")
    grpc_mod = importlib.import_module("deft.v1.planner_pb2_grpc")
    return pb2, grpc_mod


if __name__ == "__main__":
    print(f"generated {generate()} from {proto_dir() / PROTO}")
