# The planner's own world: every section as planned (lab.sim.reality).  A run with this file
# gives the same outcomes, bit for bit, as a run without any reality (tests/test_reality.py).
description: no change — the simulated world is the planner's model
floor: {}
tool: {}
object: {}
drives: {}
ft: {}
table: {}
