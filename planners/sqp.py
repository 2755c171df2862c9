"""TEMPORARY re-exports while lab/ moves (issue 23); removed before the issue closes."""
from planners.backends.sqp import *  # noqa: F401,F403
from planners.backends.sqp import SQP, SQPOptions, QP_SOLVERS, HESSIANS, Buffered as _Buffered, hpipm_structure  # noqa: F401
