"""`lab` command line: plan, sim, mpc, run, report, friction-id (README: Using it)."""
from __future__ import annotations

import argparse
import time
import warnings

from lab.cli import check_rig, friction_id, live, mpc, plan, recover, report, run, sim, sweep
from lab.cli.args import (EXIT_BAD_INPUT, EXIT_FAILED, _eprint, _milliseconds, _predict_rows,
                          _seed, max_workers, whole_number)
from lab.logs.live import DEFAULT_PORT
from lab.planning.plan_check import PlanNotReproduced
from lab.protocol.config import RIG_KINDS
from lab.system import stop_signals
from planners.constants import REPO
from planners.plan import PlanError
from planners.schema import MAX_MESSAGE_BYTES, ConfigError


class _Parser(argparse.ArgumentParser):
    """argparse, with its error messages as short as every other input error's (≤ 1 kB: a
    flag's value is echoed, and a value can be long)."""

    def error(self, message: str):
        usage = self.format_usage()                 # ≤ 300 bytes for every command of lab
        room = MAX_MESSAGE_BYTES - len(usage.encode()) - len(f"{self.prog}: error: \n")
        text = message.encode()
        if len(text) > room:
            message = text[:room - 3].decode(errors="ignore") + "…"
        self.exit(2, f"{usage}{self.prog}: error: {message}\n")


def _no_check(p: argparse.ArgumentParser) -> None:
    """The flag of every command that tracks a plan (issue 22)."""
    p.add_argument("--no-check", action="store_true", help="track a plan whose physics "
                   "check failed or was skipped (and plan without the check)")


def _live(p: argparse.ArgumentParser) -> None:
    """The flags of every command that moves an arm (issue 26): a live view for Foxglove."""
    p.add_argument("--live", nargs="?", const=DEFAULT_PORT, type=live.port, metavar="PORT",
                   help=f"serve the run's recorded topics to Foxglove while it runs: a WebSocket "
                   f"server listening on localhost only (127.0.0.1, or ${live.LIVE_HOST_ENV}), "
                   f"port PORT (default {DEFAULT_PORT}; 0: a free one); give it after the "
                   "protocol or as --live=PORT")
    p.add_argument("--live-wait-s", type=live.wait_seconds, metavar="S",
                   help="with --live: wait up to S seconds for a client to subscribe before "
                   "going on")


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="lab", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True)
    p = sub.add_parser("plan", help="solve the contact-implicit plan of a protocol")
    p.add_argument("protocol", help="protocol YAML, e.g. protocols/exp2.yaml")
    p.add_argument("--out", help="plan file to write (default data/plans/<name>-<UTC>.plan.json)")
    p.add_argument("--seed", type=_seed, default=0, help="seed of the random initial guesses")
    p.add_argument("--warm", metavar="PLAN", help="warm-start from a stored plan")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--mcap", metavar="PATH", help="also write the plan as an MCAP for "
                                                  "Foxglove's 3D panel (README)")
    p.add_argument("--no-check", action="store_true", help="skip the physics check inside "
                   "planning (the plan says so; tracking it then needs --no-check too)")
    p.set_defaults(func=plan.cmd_plan)

    f = sub.add_parser("friction-id", help="identify μ_s block–table by pull tests (§6.1)")
    f.add_argument("--mass", type=float, help="block mass [kg] (asked if not given)")
    f.add_argument("--reading", type=float, action="append",
                   help="a breakaway reading (repeat the flag for each pull; non-interactive)")
    f.add_argument("--unit", choices=("kg", "N"), default="kg", help="unit of the scale readings")
    f.add_argument("--note", help="operator note (asked if not given interactively)")
    f.add_argument("--out", default=str(REPO / "data" / "calibration" / "friction.yaml"))
    f.add_argument("--min-pulls", type=int, default=3)
    f.add_argument("--max-spread", type=float, default=0.10,
                   help="largest std of μ_s relative to the mean before asking for more pulls")
    f.add_argument("--rig", choices=("operator", "sim"), default="operator",
                   help="sim: pull the simulated block instead of asking for readings")
    f.add_argument("--sim-mu", type=float, default=0.13, help="true μ_s of the simulated table")
    f.add_argument("--pulls", type=int, default=5, help="pulls of the simulated test")
    f.add_argument("--seed", type=_seed, default=0)
    f.set_defaults(func=friction_id.cmd_friction_id)

    s = sub.add_parser("sim", help="track a plan in pybullet, or run a planar task's own "
                                   "forward simulation (plans first if no --plan)",
                       description="Exit 0: the object came to rest (upright) inside the "
                                   "target window; 1: it did not (or the plan is not solved); "
                                   "2: bad input.")
    s.add_argument("protocol", help="protocol YAML, e.g. protocols/exp2.yaml")
    s.add_argument("--plan", metavar="PATH", help="plan file to track (default: plan now)")
    s.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    s.add_argument("--gui", action="store_true", help="pybullet GUI, paced to real time")
    s.add_argument("--seed", type=_seed, default=0,
                   help="seed of the planner's initial guesses and of the sim's randomisation")
    s.add_argument("--no-restitution", action="store_true",
                   help="plan without Newton's restitution law (the ablation of §6.2)")
    s.add_argument("--out", metavar="DIR", help="write the plan, the time series, the figures "
                   "and report.html into DIR (lab report DIR rebuilds them)")
    s.add_argument("--mcap", metavar="PATH", help="also write the simulation as an MCAP "
                   "(joint states, references, the object, Foxglove's 3D scene)")
    _no_check(s)
    _live(s)
    s.set_defaults(func=sim.cmd_sim)
    r = sub.add_parser("report", help="figures, statistics and an HTML report from run folders",
                       description="Reads only the MCAP files of each run folder; prints the "
                                   "path of the HTML report. Exit 2: bad input, a run folder "
                                   "another process is writing (named; see --read-only), or "
                                   "no space left for the report.")
    r.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="data/runs/<UTC>-<protocol>/ "
                   "(or sweep folders data/sweeps/<UTC>-<protocol>-<mode>/, a `lab sim --out` "
                   "folder, or `lab mpc` recordings: *.mcap files or data/runs/mpc/)")
    r.add_argument("--out", metavar="DIR", help="output folder (default RUN_DIR/report/, or "
                                                "report-<UTC>/ next to the first of several)")
    r.add_argument("--read-only", action="store_true", help="change nothing in the run folders "
                   "(no recovery; the report goes to --out or a new temporary folder); also "
                   "while `lab run` is writing one")
    r.set_defaults(func=report.cmd_report)
    c = sub.add_parser("recover", help="make the MCAP files of a crashed run readable by any "
                                       "MCAP tool (`lab report` does this by itself)",
                       description="Rewrites each truncated *.mcap of RUN_DIR as a complete, "
                                   "indexed MCAP with every record up to the last complete "
                                   "chunk; the original is kept as *.mcap.orig. Complete files "
                                   "are left alone. Exit 2: bad input, a folder another "
                                   "process is writing (named; see --read-only), or not "
                                   "enough free space (nothing changed).")
    c.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="data/runs/<UTC>-<protocol>/")
    c.add_argument("--read-only", action="store_true", help="change nothing: say what would "
                   "be recovered (also while `lab run` is writing the folder)")
    c.set_defaults(func=recover.cmd_recover)

    m = sub.add_parser("mpc", help="NMPC (Algorithm 5.1) in closed loop with the pybullet "
                                   "world: re-solve on measured joint states, real-time "
                                   "semantics on a simulated clock",
                       description="Prints success, final_object_position, target, error_m, "
                                   "steps, solve_ms, deadline_misses, fallbacks, l2_torque, "
                                   "mode. Exit 0: task achieved; 1: not; 2: bad input.")
    m.add_argument("protocol", help="protocol YAML with an optional mpc: section")
    m.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    m.add_argument("--seed", type=_seed, default=0, help="seed of the plan and the disturbance")
    m.add_argument("--mode", choices=("nmpc", "nmpc_pd", "open_loop_pd"),
                   help="override mpc.mode")
    m.add_argument("--disturb", choices=("none", "impulse", "displaced", "friction", "delay"),
                   help="override mpc.disturbance")
    m.add_argument("--latency-ms", type=_milliseconds, help="fixed solve latency (simulated clock) "
                                                    "instead of the measured wall time")
    m.add_argument("--plan", metavar="PATH", help="offline plan (default: plan or plan cache)")
    m.add_argument("--mcap", metavar="PATH", help="the run's log (default data/runs/mpc/...)")
    _no_check(m)
    _live(m)
    m.set_defaults(func=mpc.cmd_mpc)

    w = sub.add_parser("sweep", help="many plan + simulate runs on Dask: predicted error "
                                     "distribution, parameter grid, multi-start",
                       description="Rows stream into data/sweeps/<UTC>-<name>-<mode>/"
                                   "results.parquet; the same sweep again resumes it. Exit 1: "
                                   "some rows failed; 2: bad input.")
    w.add_argument("protocol", help="protocol YAML, e.g. protocols/exp2.yaml")
    w.add_argument("--mode", choices=("predict", "grid", "multistart"), required=True)
    w.add_argument("--samples", type=whole_number(1), help="rows per point (predict 100, grid "
                   "1) or cold seeds (multistart 8); at most 100 000 rows (multistart 1000)")
    w.add_argument("--vary", action="append", default=[], metavar="FIELD=LO:HI[:STEPS]",
                   help="predict: mu_s, mass, offset_x, offset_y, yaw_offset, force_noise "
                        "(uniform in LO..HI, or STEPS values); grid: displacement, mu_s, mass, "
                        "length, width, height (STEPS values each)")
    w.add_argument("--plan", metavar="PATH", help="predict with this plan file (default: the "
                                                  "protocol's plan from the plan cache)")
    w.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler, e.g. "
                                                          "tcp://host:8786 (default: LocalCluster)")
    w.add_argument("--workers", type=whole_number(1, max_workers, "4 per core"),
                   help="LocalCluster worker processes (default: cores; at most 4 per core)")
    w.add_argument("--resume", metavar="DIR", help="continue this sweep folder")
    w.add_argument("--sweeps-dir", metavar="DIR", help="where sweep folders go (data/sweeps)")
    w.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    w.add_argument("--quiet", action="store_true", help="no progress bar")
    _no_check(w)
    w.set_defaults(func=sweep.cmd_sweep)

    u = sub.add_parser("run", help="carry out a protocol's procedure on a rig (§6.1–6.2)")
    u.add_argument("protocol", help="protocol YAML, e.g. protocols/exp2.yaml")
    u.add_argument("--rig", choices=RIG_KINDS, help="override the protocol's rig.kind")
    u.add_argument("--gui", action="store_true", help="show the simulated rig (needs a display)")
    u.add_argument("--quiet", action="store_true", help="no progress bars")
    u.add_argument("--json", action="store_true", help="print one JSON object on stdout at the "
                   "end (summary.json's document); progress and prompts go to stderr")
    u.add_argument("--predict", type=_predict_rows, default=0, metavar="N",
                   help="before the repetitions, predict their final error from N simulated "
                        "rows (`lab sweep --mode predict`); 0: use such a sweep if one exists")
    _no_check(u)
    _live(u)
    u.add_argument("--runs-dir", metavar="DIR", help="where the run folder goes (default "
                   "$LAB_RUNS_DIR, else data/runs)")
    u.set_defaults(func=run.cmd_run)

    c = sub.add_parser("check-rig", help="bring-up check before a day's experiments: every "
                       "drive read with zero gains (nothing moves), bus loads, the F/T stream, "
                       "limits; exit 0 ready, 1 not ready")
    c.add_argument("protocol", help="protocol YAML, e.g. protocols/exp2.yaml")
    c.add_argument("--rig", choices=RIG_KINDS, help="override the protocol's rig.kind")
    c.add_argument("--reads", type=whole_number(2, 100000), default=50, metavar="N",
                   help="reads of every drive (latency statistics; default 50)")
    c.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    c.set_defaults(func=check_rig.cmd_check_rig)
    return ap


def _warning(message, category, filename, lineno, file=None, line=None) -> None:
    _eprint(f"warning: {message}")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    warnings.showwarning = _warning
    t0 = time.perf_counter()
    try:
        # every command stops on Ctrl-C, SIGTERM (a job scheduler's time limit) or SIGHUP with
        # its `finally`s run — files closed, a Dask cluster shut down; `lab run` and `lab mpc`
        # put their own e-stop handling inside
        with stop_signals.raising() as stopped:
            code = args.func(args)
    except PlanNotReproduced as exc:      # a well-formed plan that is not one to track
        _eprint(f"error: {exc}")
        return EXIT_FAILED
    except (ConfigError, PlanError) as exc:
        _eprint(f"error: {exc}")
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        name, code = stop_signals.stopped_by(stopped)
        _eprint(f"stopped by {name}")
        return code
    _eprint(f"done in {time.perf_counter() - t0:.1f} s")
    return code
