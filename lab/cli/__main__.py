"""``python -m lab.cli``: the `lab` command."""
import sys

from lab.cli.parser import main

sys.exit(main())
