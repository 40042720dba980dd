"""Python client of the DEFT planning service (deft.v1.Planner): see client.py and ../cell_controller.py."""

from .client import (  # noqa: F401
    NO_RETRY,
    PLANNER_SERVICE,
    DeftError,
    PlannerClient,
    RetryPolicy,
    attached,
    collision_object,
    error_details,
    failure,
    mesh,
    pb,
    pb_grpc,
    pose,
    pose_goal,
    problem,
    problem_from_file,
    scene,
    scene_from_json,
    segment,
    sequence_has_scenes,
    to_dict,
    trajectory_from_json,
    trajectory_to_json,
)
from .meshes import read_mesh  # noqa: F401
