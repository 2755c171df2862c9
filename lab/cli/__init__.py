"""The `lab` command line (the console script ``lab = "lab.cli:main"``, also
``python -m lab.cli``): the parser and ``main`` (:mod:`~lab.cli.parser`: every command's flags,
the exit codes of errors and stop signals), what the commands share (:mod:`~lab.cli.args`:
exit codes, argparse types, output paths, the JSON of stdout, the progress bar) and one module
per command, its work apart from the parsing of its arguments: :mod:`~lab.cli.plan`,
:mod:`~lab.cli.sim`, :mod:`~lab.cli.mpc`, :mod:`~lab.cli.sweep`, :mod:`~lab.cli.run`,
:mod:`~lab.cli.report`, :mod:`~lab.cli.identify`, :mod:`~lab.cli.recover`,
:mod:`~lab.cli.friction_id`.

The top of lab/: may import every other package of lab/ (and calibration/, drivers/,
planners/); none imports it.  Re-exports ``main`` and the exit codes.
"""
from lab.cli.args import EXIT_BAD_INPUT, EXIT_CRASHED, EXIT_ESTOP, EXIT_FAILED  # noqa: F401
from lab.cli.parser import main  # noqa: F401
