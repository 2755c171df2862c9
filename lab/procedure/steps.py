"""The steps of `lab run` (friction → plan → place_block → time_scaling → execute → report) and
the pieces they are made of: the rig opened on first use, one MCAP per step and repetition,
the motions between the plan's runs (minimum-jerk paths, IK to the block's face), the plan
tracked on the rig and a repetition's outcome.

:class:`Steps` holds them for :class:`lab.procedure.runner.Runner`, which sets the state they
use (protocol, robot model, rig, plan, run folder, summary) and carries out the protocol's
steps in order, each ``step_<name>(config)``.
"""
from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import Callable

import numpy as np

from drivers.faults import DriveFault, EmergencyStop
from lab.control.controller import DriveCommand
from lab.control.tracking import track
from lab.logs.recorder import Recorder, run_file_name
from lab.planning import plan_cache, plan_check, preflight
from lab.procedure.motion import min_jerk, min_jerk_duration, placement_target, solve_ik
from lab.procedure.summary import Repetition, RunAborted, outcome
from lab.rig.holding import while_holding
from lab.protocol.steps import Placement
from lab.report import metrics
from lab.sim.objects import object_spec
from lab.sim.replay3d import Scene
from lab.system import stop_signals
from planners import plan as plan_file
from planners.objects.block import push_normal
from planners.plan import Plan
from planners.planning import PlanningProblem
from planners.schema import ConfigError


def _bar(total: int, desc: str, quiet: bool):
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, file=sys.stderr, disable=quiet, leave=True)


class Steps:
    """The step bodies and their pieces; :class:`lab.procedure.runner.Runner` is the one
    class that has them."""

    # ------------------------------------------------------------------ steps
    def step_friction(self, cfg) -> None:
        path = self.proto.calibration_path()
        try:
            cal, self.task_cfg = preflight.calibrated_task(self.proto)
        except ConfigError as exc:            # checked at construction: changed since then
            raise RunAborted(f"{exc}. Run `lab friction-id` first (or `lab friction-id --rig "
                             "sim`), then start the protocol again") from None
        self.calibration = cal
        (self.run_dir / "calibration.yaml").write_text(cal.to_yaml())
        self.summary.calibration = {"path": str(path), **dataclasses.asdict(cal)}
        self.log(f"friction: μ_s = {cal.mu_s:g} for a {cal.block_mass:g} kg block ({path})")

    def step_plan(self, cfg) -> None:
        key = self._plan_key(cfg.seed)

        def new_plan():
            self.log("plan: building the NLP …")
            problem = PlanningProblem(self.proto.robot, self.task_cfg, self.proto.solver,
                                      source=str(self.proto.path))
            bar = _bar(len(self.proto.solver.schedule) * self.proto.solver.restarts, "planning",
                       self.quiet)
            try:
                return plan_check.plan(problem, self.proto, seed=cfg.seed,
                                       task_cfg=self.task_cfg, check=not self.no_check,
                                       robot_model=self.robot_model,
                                       on_step=lambda h: bar.update(1))
            finally:
                bar.close()

        plan, from_cache = plan_cache.solved(
            self.proto.name, key, new_plan, use_cache=cfg.cache,
            check=plan_check.gate(self.proto, self.task_cfg, model=self.robot_model))
        if from_cache:
            self.log(f"plan: cached {plan_cache.path(self.proto.name, key).name}")
        plan_file.save(plan, self.run_dir / "plan.plan.json")
        self.summary.plan = {**plan.summary(), "cache_key": key}
        if not plan.usable:
            raise RunAborted(f"the plan is {plan.status!r} (residuals {plan.residuals}; "
                             f"{plan_check.describe(plan)}); nothing will be run")
        try:
            plan_check.require_reproduced(plan, "the run's plan", self.no_check)
        except plan_check.PlanNotReproduced as exc:
            raise RunAborted(str(exc)) from None
        self.plan = plan
        self.log(f"plan: {plan.status}, block to {np.round(plan.final_object_position, 3)} m, "
                 f"contact at stages {plan.contact_stages}")

    def step_place_block(self, cfg) -> None:
        self._rig()
        with self._recording("place_block", 1):
            self._arm_at_start()
            self._place(cfg.placement)

    def step_time_scaling(self, cfg) -> None:
        rig = self._rig()
        limits = np.broadcast_to(np.asarray(cfg.max_tracking_error_rad, float),
                                 (self.robot_model.nq,))
        rig.remove_block(self._ask)
        bar = _bar(len(cfg.ladder), "time scaling", self.quiet)
        try:
            for k in cfg.ladder:
                self._confirm(f"Run the plan without the block at time scale k = {k:g}?")
                scaled = self._holding(lambda: plan_file.time_scaled(   # (0.1 s: held)
                    self.plan, k, self.robot_model.gravity))
                with self._recording("time_scaling", None, k=k, plan=scaled) as rec:
                    self._arm_at_start()
                    err = self._track(scaled, rec, "time_scaling").max_tracking_error
                    ok = bool(np.all(err <= limits))
                    tracked = metrics.tracking(err)
                    rec.log("/outcome", {**tracked, "ok": ok}, self.rig.clock.now_ns())
                self.summary.time_scaling.append({"k": k, **tracked,
                                                  "limit_rad": limits.tolist(), "ok": ok})
                bar.set_postfix_str(f"k={k:g} max err {err.max():.3f} rad")
                bar.update(1)
                if not ok:
                    bad = [f"{n}: {e:.4f} > {lim:.4f}" for n, e, lim in
                           zip(self.robot_model.joint_names, err, limits) if e > lim]
                    raise RunAborted(f"time scaling stopped at k = {k:g}: tracking error above "
                                     f"the protocol's limit ({'; '.join(bad)})")
        finally:
            bar.close()

    def step_execute(self, cfg) -> None:
        self.summary.predicted = self._prediction() or {}
        if self.summary.predicted:
            lo, hi = self.summary.predicted["band_m"]
            self.log(f"predicted: final error within {lo * 100:.1f}–{hi * 100:.1f} cm (90 %), "
                     f"{self.summary.predicted['sweep_dir']}")
        self._rig().mark_bus_stats()
        self._contacts = {}          # repetition -> its force samples (a live rig's, see there)
        bar = _bar(cfg.repetitions, "repetitions", self.quiet)
        try:
            for rep in range(1, cfg.repetitions + 1):
                self._confirm(f"Repetition {rep}/{cfg.repetitions}: place the block and run?")
                result = self._repetition(rep, cfg)
                self.summary.add_repetition(result)
                self.summary.write(self.run_dir / "summary.json")   # earlier ones survive a stop
                bar.set_postfix_str(f"error {result.error_m * 100:.1f} cm")
                bar.update(1)
        finally:
            bar.close()
            if self.rig is not None and self.rig.realtime:
                try:
                    self.rig.disarm()
                except Exception:  # noqa: BLE001 - a fault already put the drives in safe state
                    pass
            try:
                self.summary.ft = self.rig.ft_report()
                self.summary.buses = self.rig.bus_report()
            except Exception as exc:  # noqa: BLE001 - the statistics must not mask the outcome
                self.summary.buses = {"error": repr(exc)}
            self._estimate_contacts()
        self._print_table()

    def _prediction(self) -> dict | None:
        """The execute step's predicted distribution (lab.sweep).  A live arm time scaling left
        armed is held meanwhile (looking one up in data/sweeps took 0.3 s, the arm uncommanded);
        before a predict sweep (minutes of simulation) it is disarmed, and re-armed by the
        first repetition on the operator's word."""
        rig = self.rig
        if self.predict and rig is not None and rig.realtime and rig.armed:
            self.log(f"drives disarmed while {self.predict} predict rows are simulated")
            rig.disarm()

        def look_up():
            from lab.sweep import sweep      # (its first import, Dask's, took 0.25 s)
            return sweep.prediction_for_run(self.proto, self.task_cfg, self.plan,
                                            self.summary.plan["cache_key"], self.predict,
                                            quiet=self.quiet)
        return self._holding(look_up)

    def _estimate_contacts(self) -> None:
        """The force estimates a live rig's repetitions left for after disarming."""
        for rep in self.summary.repetitions:
            contact = self._contacts.pop(rep["repetition"], None)
            if contact is not None:
                rep.update(metrics.contact(*contact))
        if self.summary.repetitions:
            self.summary.write(self.run_dir / "summary.json")

    def step_report(self, cfg) -> None:
        from lab import report
        from lab.sweep import sweep_figures
        html = report.build_report([self.run_dir],
                                   extra=[sweep_figures.predicted_section(self.run_dir)])
        self.summary.report = str(html)

    # ------------------------------------------------------------------ pieces
    def _plan_key(self, seed: int) -> str:
        return plan_cache.key(self.proto.robot, self.task_cfg, self.proto.solver, seed)

    def _rig(self):
        if self.rig is None:
            from lab.rig.kinds import open_rig
            self.rig = open_rig(self.proto, self.robot_model, self.task_cfg, gui=self.gui,
                                reality=self.reality)
            self.rig.start()
        return self.rig

    def _confirm(self, question: str) -> None:
        if self.rig is not None and not self.rig.confirm(question, self._ask):
            raise RunAborted(f"the operator declined: {question}")

    class _Recording:
        def __init__(self, runner, path: Path, meta: dict, plan: Plan | None):
            self.runner, self.path, self.meta, self.plan = runner, path, meta, plan
            self.rec = None

        def __enter__(self):
            r = self.runner
            rig = r.rig
            try:
                with stop_signals.held():    # a stop signal waits until the file is consistent
                    # (a live arm left armed is held while the file is made: 20-40 ms at 1 kHz;
                    # the rig's recorder is switched in the loop's own thread)
                    scene = r._holding(self._open)
                    rig.attach(self.rec, scene)
            except BaseException as exc:     # the held signal's EmergencyStop, or a real error
                if self.rec is not None:
                    self.__exit__(type(exc), exc, exc.__traceback__)
                raise
            return self.rec

        def _open(self):
            """The file with its metadata and attachments, and its 3D scene."""
            r = self.runner
            clock = r.rig.clock
            self.rec = Recorder(self.path, time_ns=clock.now_ns)
            self.rec.add_metadata("run", {k: str(v) for k, v in self.meta.items()})
            self.rec.add_attachment("protocol.yaml", "application/yaml",
                                    (r.run_dir / "protocol.yaml").read_bytes())
            cal = r.run_dir / "calibration.yaml"
            if cal.is_file():
                self.rec.add_attachment("calibration.yaml", "application/yaml",
                                        cal.read_bytes())
            if self.plan is not None:
                self.rec.add_attachment("plan.json", "application/json",
                                        plan_file.dumps(self.plan).encode())
            obj = object_spec(r.task_cfg.type).from_task(r.task_cfg)
            return Scene(self.rec, r.proto.robot, r.robot_model, obj, self.plan,
                         clock.now_ns())

        def __exit__(self, exc_type, exc, tb):
            rig = self.runner.rig
            with stop_signals.held(deliver=exc is None):
                try:
                    if exc is not None and not isinstance(exc, (DriveFault, RunAborted)):
                        try:         # a crash: the safe sequence now, while this file records it
                            rig.estop(f"{type(exc).__name__}: {exc}")
                        except Exception:  # noqa: BLE001 - the original exception matters
                            pass
                    if exc is not None:
                        kind = ("estop" if isinstance(exc, (EmergencyStop, KeyboardInterrupt))
                                else "fault")
                        self.rec.log_event(kind, f"{type(exc).__name__}: {exc}",
                                           rig.clock.now_ns(), level="error")
                finally:                     # (a full disk: the recorder drops what follows)
                    rig.attach(None)
                    try:                     # (a live arm still armed held while it closes)
                        if exc is None:
                            self.runner._holding(self.rec.close)
                        else:
                            self.rec.close()
                    except OSError:
                        if exc is None:      # else the error that ended the recording counts
                            raise
            return False

    def _recording(self, step: str, repetition: int | None, k: float = 1.0,
                   plan: Plan | None = None):
        name = run_file_name(step, repetition, k)
        meta = {"protocol": self.proto.name, "step": step, "repetition": repetition or "",
                "k": k, "rig": self.proto.rig.kind,
                # the world the simulated rig played (lab.sim.reality): file and hash
                "reality": self.reality.path or "", "reality_sha256": self.reality.sha256 or ""}
        return self._Recording(self, self.run_dir / name, meta, plan or self.plan)

    # motion primitives --------------------------------------------------------------------
    def _command(self, q_ref, v_ref, tau_ff) -> DriveCommand:
        c = self.proto.controller
        return DriveCommand(np.asarray(q_ref, float), np.asarray(v_ref, float),
                            np.asarray(c.kp, float), np.asarray(c.kd, float),
                            np.clip(tau_ff, -self.robot_model.tau_max, self.robot_model.tau_max))

    def _cycle(self, cmd: DriveCommand, step: str, i: int):
        self._each_cycle(step, i)
        return self.rig.cycle(cmd)

    def _each_cycle(self, step: str, i: int) -> None:
        """Before each control cycle: stop if the recording failed (a full disk, met in the
        F/T reader's thread or swallowed on the way), then the test hook."""
        rec = self.rig.recorder
        if rec is not None and rec.error is not None:
            rec.check()
        if self.on_cycle is not None:
            self.on_cycle(self, step, i)

    def _ask(self, question: str) -> str:
        """The operator's answer, the arm held meanwhile if a live rig has it armed."""
        return self._holding(lambda: self.ask(question))

    def _holding(self, work):
        """``work()`` while a live, armed arm holds where it is (lab.rig.holding)."""
        rig = self.rig
        if rig is None or not (rig.realtime and rig.armed):
            return work()
        q = rig.read()[0]
        hold = self._command(q, np.zeros_like(q), self.robot_model.gravity(q))
        return while_holding(rig, work, hold, lambda i: self._each_cycle("hold", i))

    def _hold(self, q, seconds: float, step: str = "hold"):
        n = int(round(seconds * self.rate_hz))
        g = self.robot_model.gravity(q)
        out = None
        for i in range(n):
            out = self._cycle(self._command(q, np.zeros_like(q), g), step, i)
        return out

    def _move(self, q_from, q_to, fraction: float, step: str = "move") -> None:
        """Minimum-jerk joint path with gravity feed-forward, then a short hold."""
        T = min_jerk_duration(q_from, q_to, self.robot_model.v_max, fraction)
        n = int(round(T * self.rate_hz))
        for i in range(1, n + 1):
            q, v = min_jerk(q_from, q_to, T, i / self.rate_hz)
            self._cycle(self._command(q, v, self.robot_model.gravity(q)), step, i)
        self._hold(q_to, 0.3, step)

    def _arm_at_start(self) -> None:
        """Arm the drives where the arm is and bring it to the plan's start at rest."""
        rig = self.rig
        q_now, _ = rig.read()
        if not rig.armed:
            self._confirm(f"Arm the drives and move the arm to its start configuration "
                          f"{np.round(self.proto.robot.q_start, 3).tolist()} rad?")
        rig.arm()
        self._hold(q_now, 0.05)
        self._move(q_now, np.asarray(self.proto.robot.q_start), 0.1)

    def _place(self, placement: Placement, perturbation=None) -> None:
        """IK to the block's start face, place the block against the tool, return to start."""
        b = self.task_cfg.block
        tool = placement_target(self.proto.robot, self.task_cfg, placement)
        q_start = np.asarray(self.proto.robot.q_start)
        ik = solve_ik(self.robot_model, tool, q_start)
        self._confirm(f"Move the tool to the block's start face {np.round(tool, 3).tolist()} m?")
        self.rig.remove_block(self._ask)
        self._move(q_start, ik.q, placement.speed_fraction, "place")
        centre, yaw = np.asarray(b.start, float), float(b.yaw)
        if perturbation is not None:                     # the rig's seeded placement error
            centre = centre + np.asarray(perturbation.offset)
            yaw = yaw + perturbation.yaw_offset
        self.rig.place_block(centre, yaw, self._ask)
        self._hold(ik.q, 0.2, "place")
        self._move(ik.q, q_start, placement.speed_fraction, "place")

    def _track(self, plan: Plan, rec, step: str, until: Callable[[], bool] | None = None,
               timeout_s: float = 0.0):
        rec.log_event("trajectory_start", f"k = {plan.time_scale:g}", self.rig.clock.now_ns())
        out = track(self.rig, plan, self.proto.controller, self.robot_model.tau_max,
                    push_normal(self.task_cfg.block.yaw), extra_s=0.5, until=until,
                    timeout_s=timeout_s, on_cycle=lambda i: self._each_cycle(step, i))
        missed = f", {out.missed_cycles} missed cycles" if self.rig.realtime else ""
        rec.log_event("trajectory_end", f"{plan.horizon:g} s plan{missed}",
                      self.rig.clock.now_ns())
        return out

    def _repetition(self, rep: int, cfg) -> Repetition:
        rig = self.rig
        sim = self.proto.sim
        mu, mass = self.task_cfg.block.mu_s, self.task_cfg.block.mass
        if self.reality is not None and self.reality.changes("floor"):
            # a reality's floor is the real table: relative to the protocol's own μ_s, never to
            # a calibration (identification must not move the table it measures)
            mu = self.proto.task.block.mu_s
        perturbation = rig.perturb(cfg.randomization, self.rng, mu, mass)
        if perturbation is not None:
            mu, mass = perturbation.mu_s, perturbation.mass
        with self._recording("execute", rep) as rec:
            self._arm_at_start()
            self._place(cfg.placement, perturbation)
            run = self._track(self.plan, rec, "execute",
                              until=rig.rest_check(sim.rest_speed, sim.rest_time),
                              timeout_s=sim.max_settle_s)
            err, force = run.max_tracking_error, run.force
            final = rig.block_final_pose(self._ask)
            plan = self.plan
            planned = plan.final_object_position
            target = np.asarray(plan.target)
            t_force = (run.t + 1.0 / self.rate_hz if rig.realtime     # at each cycle's end
                       else np.arange(1, len(force) + 1) / self.rate_hz)
            contact = (t_force, force, metrics.first_contact_s(plan))
            if rig.realtime:
                # the force estimate (a Kalman smoother in Python: seconds on a 2-core machine)
                # waits until the arm is disarmed: a live arm must not go uncommanded that long
                self._contacts[rep] = contact
                estimate = {"peak_force_N": None, "impulse_measured_Ns": None}   # (until then)
            else:
                estimate = metrics.contact(*contact)
            result = Repetition(
                repetition=rep, final_position=final[:2].tolist(),
                planned_final_position=planned.tolist(), target=target.tolist(),
                error_m=metrics.final_error(final, planned),
                within_target=metrics.within_target(final, target, plan.window),
                **estimate, impulse_plan_Ns=plan.impulse(),
                **metrics.tracking(err), mcap=run_file_name("execute", rep), mu_s=mu, mass=mass)
            rec.log("/outcome", {"final_position": result.final_position,
                                 "planned_final_position": result.planned_final_position,
                                 "target": result.target, "window": plan.window,
                                 **{k: getattr(result, k) for k in metrics.OUTCOME_FIELDS}},
                    rig.clock.now_ns())
            self._move(rig.read()[0], np.asarray(self.proto.robot.q_start), 0.1)
            if not rig.realtime:
                rig.disarm()         # (a live arm stays armed, holding: unbraked, it would fall)
        return result

    def _print_table(self) -> None:
        reps = self.summary.repetitions
        if not reps:
            return
        lines = [f"{'rep':>3}  {'final x':>8} {'final y':>8}  {'error':>8}  {'in window':>9}  "
                 f"{'peak F':>7}  {'∫F dt':>7}  {'∫λ dt':>7}"]
        for r in reps:
            lines.append(f"{r['repetition']:>3}  {r['final_position'][0]:>8.3f} "
                         f"{r['final_position'][1]:>8.3f}  {r['error_m'] * 100:>6.1f} cm  "
                         f"{'yes' if r['within_target'] else 'NO':>9}  {r['peak_force_N']:>5.1f} N"
                         f"  {r['impulse_measured_Ns']:>5.2f}Ns  {r['impulse_plan_Ns']:>5.2f}Ns")
        out = outcome(reps)
        lines.append(f"error: mean {out['error_m']['mean'] * 100:.1f} cm, std "
                     f"{out['error_m']['std'] * 100:.1f} cm, "
                     f"{out['inside']}/{out['count']} inside the window")
        self.log("\n".join(lines))
