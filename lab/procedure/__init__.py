"""The lab procedure of `lab run` (§6.1–6.2): a protocol's steps carried out on a rig — the
run's life cycle (:mod:`~lab.procedure.runner`: the run folder, the steps in order, stop
signals as an e-stop, ``summary.json`` whatever the outcome), the step bodies and the pieces
they are made of (:mod:`~lab.procedure.steps`), what the run says of itself
(:mod:`~lab.procedure.summary`: also its reserve for a full disk), how much each step writes
(:mod:`~lab.procedure.budget`: the free-space check before it) and the motions between the
plan's runs (:mod:`~lab.procedure.motion`: IK and minimum-jerk joint paths).

Imports lab.system, lab.protocol, lab.control, lab.logs, lab.report, lab.sim, lab.planning,
lab.rig and lab.sweep (the predicted band of ``--predict``); only the CLI and the bench
scripts use it.
"""
