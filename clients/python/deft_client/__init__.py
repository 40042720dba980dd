"""Python client of the DEFT planning service (deft.v1.Planner): see client.py and ../cell_controller.py."""

from .client import (  # noqa: F401
    NO_RETRY,
    PLANNER_SERVICE,
    DeftError,
    PlannerClient,
    RetryPolicy,
    error_details,
    pb,
    pb_grpc,
    problem,
    problem_from_file,
    to_dict,
    trajectory_from_json,
    trajectory_to_json,
)
