"""Process-level concerns of the lab's commands: stop signals (Ctrl-C, SIGTERM, SIGHUP) and the
main thread's critical sections (:mod:`~lab.system.stop_signals`), keeping stdout for the one
JSON object a command prints (:mod:`~lab.system.stdio`), and free space and full disks
(:mod:`~lab.system.disk`).

Used by the CLI, the runner, `lab mpc`, the recorder and the bench scripts.  Imports no other
package of lab/ (the bottom of its layers).
"""
