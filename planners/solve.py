"""TEMPORARY re-exports while lab/ moves (issue 23); removed before the issue closes."""
from planners.backends.base import *  # noqa: F401,F403
from planners.backends.base import SolveResult, SolverSettings, SolveInterrupted, INTERRUPTED, INFEASIBLE  # noqa: F401
from planners.backends.nlp import Planner  # noqa: F401
from planners.config import DEFAULT_SCHEDULE, METHODS  # noqa: F401
from planners.problem import TOLERANCE, residuals, residuals_ok, check_declarations, CORE_RESIDUALS  # noqa: F401
from planners.strategy.branch import branch_solve  # noqa: F401
from planners.strategy.homotopy import homotopy  # noqa: F401
