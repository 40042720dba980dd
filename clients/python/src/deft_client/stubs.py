"""The deft.v1 stubs (planner_pb2, planner_pb2_grpc) of the installed package.

They are generated from proto/deft/v1/planner.proto with grpcio-tools when the package is built
(clients/python/setup.py) into deft_client/_gen/, never committed: install the client with
`pip install ./clients/python` (from the repository root) and rebuild it when the proto changes.
"""

from __future__ import annotations

from types import ModuleType


def load() -> tuple[ModuleType, ModuleType]:
    """(planner_pb2, planner_pb2_grpc)."""
    try:
        from ._gen.deft.v1 import planner_pb2, planner_pb2_grpc
    except ModuleNotFoundError as e:
        if e.name is None or not e.name.startswith(__package__ + "._gen"):
            raise
        raise ImportError(
            "deft_client has no generated deft.v1 stubs: it is imported from a source tree, not an installed "
            "package. Install it with `pip install ./clients/python` (from the repository root); the build "
            "generates the stubs from proto/deft/v1/planner.proto."
        ) from e
    return planner_pb2, planner_pb2_grpc
