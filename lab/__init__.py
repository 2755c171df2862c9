"""The lab around the planner: protocols, simulation, the arm over CAN, MCAP logs, reports and
the `lab` command line, in packages by capability.  Each package's ``__init__`` says what it
holds and which packages of lab/ it imports; no package imports one that uses it.  From the
bottom up:

* ``system`` — stop signals, stdout kept for JSON (imports no package of lab/);
* ``protocol`` — the protocol file and its sections as configuration (none);
* ``logs`` — MCAP recorder, reader, recovery (system);
* ``report`` — run files, force estimation, the outcome metrics, tables, figures, HTML
  (logs, protocol);
* ``control`` — the tracking controller, the control loop, clocks (protocol);
* ``sim`` — the pybullet world, a plan simulated, each task's objects, the planar forward
  simulation, the 3D replay, `lab sim`'s report (protocol, control, report, logs);
* ``planning`` — planning with the task's physics check, the plan cache, preflight
  validation (protocol, sim, system);
* ``rig`` — the simulated and hardware rigs (protocol, control, sim, logs);
* ``mpc`` — `lab mpc`'s closed loop and its report (protocol, control, sim, report, logs);
* ``sweep`` — `lab sweep` on Dask (protocol, planning, sim, report, logs);
* ``procedure`` — `lab run`'s runner, steps and motions (all of the above but mpc);
* ``cli`` — the `lab` command, one module per command (any).
"""
