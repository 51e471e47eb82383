"""Landing MPC with variable sampling time (paper §4.3, eq. 6-15), solved with OSQP.

Formulation, the T_A choice, the fixed-h baseline and the parameters: docs/planner.md.
"""

from companion.mpc.config import MpcConfig, MpcConfigError, MpcError
from companion.mpc.discretize import discretize, step_normalised_matrices, zoh_state
from companion.mpc.fixed_h import FixedStepPlanner
from companion.mpc.planner import LandingPlanner
from companion.mpc.qp import LandingQp, OsqpSettings, QpStatus, map_osqp_status
from companion.mpc.search import eq12_time_to_go
from companion.mpc.time_optimal import TimeOptimalError, time_optimal_bound
from companion.mpc.types import (
    InterpolationMethod,
    Plan,
    PlannerMode,
    PlanResult,
    PlanStatus,
    PlanValidationError,
    PlatformPrediction,
    VehicleKinematics,
)

__all__ = [
    "FixedStepPlanner", "InterpolationMethod", "LandingPlanner", "LandingQp", "MpcConfig", "MpcConfigError",
    "MpcError", "OsqpSettings", "Plan", "PlanResult", "PlanStatus", "PlanValidationError", "PlannerMode",
    "PlatformPrediction", "QpStatus", "TimeOptimalError", "VehicleKinematics", "discretize",
    "eq12_time_to_go", "map_osqp_status", "step_normalised_matrices", "time_optimal_bound", "zoh_state",
]
