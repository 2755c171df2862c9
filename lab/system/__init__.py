"""Process-level concerns of the lab's commands: stop signals (Ctrl-C, SIGTERM, SIGHUP) and the
main thread's critical sections (:mod:`~lab.system.stop_signals`), and keeping stdout for the one
JSON object a command prints (:mod:`~lab.system.stdio`).

Used by the CLI, the runner, `lab mpc`, the recorder and the bench scripts.  Imports no other
package of lab/ (the bottom of its layers).
"""
