"""The `lab` command line (the console script ``lab = "lab.cli:main"``, also
``python -m lab.cli``): the parser, ``main`` and every command (:mod:`~lab.cli.parser`).

The top of lab/: may import every other package of lab/ (and calibration/, drivers/,
planners/); none imports it.  Re-exports ``main`` and the exit codes.
"""
from lab.cli.parser import EXIT_BAD_INPUT, EXIT_CRASHED, EXIT_ESTOP, EXIT_FAILED  # noqa: F401
from lab.cli.parser import main  # noqa: F401
