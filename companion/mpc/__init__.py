"""Landing MPC with variable sampling time (paper §4.3, eq. 6-15), solved with OSQP.

See :mod:`companion.mpc.planner` for the formulation and the interpretation of T_A.
"""

from companion.mpc.discretize import discretize, step_normalised_matrices, zoh_state
from companion.mpc.planner import (
    FixedStepPlanner,
    InterpolationMethod,
    LandingPlanner,
    MpcConfig,
    MpcConfigError,
    MpcError,
    Plan,
    PlannerMode,
    PlanResult,
    PlanStatus,
    PlanValidationError,
    PlatformPrediction,
    VehicleKinematics,
    eq12_time_to_go,
)
from companion.mpc.qp import LandingQp, OsqpSettings, QpStatus, map_osqp_status
from companion.mpc.time_optimal import TimeOptimalError, time_optimal_bound

__all__ = [
    "FixedStepPlanner", "InterpolationMethod", "LandingPlanner", "LandingQp", "MpcConfig", "MpcConfigError",
    "MpcError", "OsqpSettings", "Plan", "PlanResult", "PlanStatus", "PlanValidationError", "PlannerMode",
    "PlatformPrediction", "QpStatus", "TimeOptimalError", "VehicleKinematics", "discretize",
    "eq12_time_to_go", "map_osqp_status", "step_normalised_matrices", "time_optimal_bound", "zoh_state",
]
