"""Build hook of the deft-client package (pyproject.toml has the rest): `build_py` generates the deft.v1
gRPC stubs from proto/deft/v1/planner.proto into deft_client/_gen/ with grpcio-tools (a build
requirement), so that every wheel, and `pip install clients/python`, carries stubs of the proto it was
built from.

The proto is looked for in $DEFT_PROTO_DIR, else ./proto (an sdist carries it there), else ../../proto
(the repository's; pip >= 21.3 builds a local folder in place, so the relative path holds).
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import tempfile
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py
from setuptools.command.sdist import sdist

HERE = Path(__file__).resolve().parent
PROTO = "deft/v1/planner.proto"


def proto_dir() -> Path:
    given = os.environ.get("DEFT_PROTO_DIR")
    candidates = [Path(given)] if given else [HERE / "proto", HERE.parents[1] / "proto"]
    for d in candidates:
        if (d / PROTO).is_file():
            return d
    tried = ", ".join(str(d / PROTO) for d in candidates)
    raise SystemExit(
        f"deft-client: {PROTO} not found (tried {tried}). Build the client from the repository "
        "(pip install ./clients/python from its root), or set DEFT_PROTO_DIR to the folder holding "
        f"{PROTO}."
    )


def _rewrite(path: Path, pattern: str, repl: str) -> None:
    text, n = re.subn(pattern, repl, path.read_text(), flags=re.M)
    if n != 1:
        raise SystemExit(f"deft-client: the generated {path.name} does not have the expected line /{pattern}/")
    path.write_text(text)


def generate(out: Path) -> None:
    """grpc_tools.protoc on the proto into `out` (deft/v1/planner_pb2.py, .pyi, planner_pb2_grpc.py; the
    proto's SHA-256 in PROTO_SHA256, which the client tests compare with the repository's proto).
    The stubs live inside the package (deft_client._gen.deft.v1), without a top-level `deft` on sys.path:
    the grpc module's `from deft.v1 import planner_pb2` becomes relative, and the messages' module is the
    one they are in (protoc writes 'deft.v1.planner_pb2'; pickle looks classes up by it)."""
    from grpc_tools import protoc  # a build requirement (pyproject.toml)

    src = proto_dir()
    include = Path(protoc.__file__).resolve().parent / "_proto"  # the well-known types (google/protobuf/*)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix="_gen.", dir=out.parent))
    try:
        args = ["grpc_tools.protoc", f"-I{src}", f"-I{include}", f"--python_out={tmp}", f"--pyi_out={tmp}",
                f"--grpc_python_out={tmp}", PROTO]
        rc = protoc.main(args)
        if rc != 0:
            raise SystemExit(f"deft-client: grpc_tools.protoc failed ({rc}) on {src / PROTO}")
        v1 = tmp / "deft" / "v1"
        _rewrite(v1 / "planner_pb2_grpc.py", r"^from deft\.v1 import planner_pb2 as", "from . import planner_pb2 as")
        _rewrite(v1 / "planner_pb2.py", r"(BuildTopDescriptorsAndMessages\(DESCRIPTOR, )'deft\.v1\.planner_pb2'",
                 r"\1__name__")
        for f in tmp.rglob("*.py*"):
            if re.search(r"^\s*(from|import) deft\b", f.read_text(), flags=re.M):
                raise SystemExit(f"deft-client: the generated {f.name} imports deft.* absolutely")
        for d in (tmp, tmp / "deft", tmp / "deft" / "v1"):
            (d / "__init__.py").touch()
        (tmp / "PROTO_SHA256").write_text(hashlib.sha256((src / PROTO).read_bytes()).hexdigest() + "\n")
        if out.exists():
            shutil.rmtree(out)
        tmp.rename(out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)


class BuildPyWithStubs(build_py):
    def run(self):
        super().run()
        # An editable install imports the package from src/: the stubs go there (git-ignored).
        root = HERE / "src" if self.editable_mode else Path(self.build_lib)
        generate(root / "deft_client" / "_gen")


class SdistWithProto(sdist):
    def make_release_tree(self, base_dir, files):
        super().make_release_tree(base_dir, files)
        dst = Path(base_dir) / "proto" / PROTO
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(proto_dir() / PROTO, dst)


setup(cmdclass={"build_py": BuildPyWithStubs, "sdist": SdistWithProto})
