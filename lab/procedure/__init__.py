"""The lab procedure of `lab run` (§6.1–6.2): a protocol's steps carried out on a rig
(:mod:`~lab.procedure.runner`: the run's life cycle, its steps, its folder and
``summary.json``) and the motions it makes between them (:mod:`~lab.procedure.motion`: IK and
minimum-jerk joint paths).

Imports lab.system, lab.protocol, lab.control, lab.logs, lab.report, lab.sim, lab.planning,
lab.rig and lab.sweep (the predicted band of ``--predict``); only the CLI and the bench
scripts use it.
"""
