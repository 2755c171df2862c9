"""`lab mpc`: Algorithm 5.1 (planners.mpc) in closed loop with the pybullet world of `lab sim`.

The world runs at the controller's rate (1 kHz physics under the protocol's defaults); every
sampling period of the NMPC (``mpc.rate_hz``, default 1/h) the measured robot joint states —
only those (§5.4) — go to :class:`planners.mpc.MpcController`.  Real-time semantics on a
simulated clock: the plant keeps running while a solve is in progress, the new solution's
torque starts to apply only after the solve's latency (its measured wall time rounded up to
control periods, or a fixed latency so that results do not depend on the machine's load), and
the solution in force meanwhile — the previous one, read at the current time, i.e. its next
stage — keeps being applied.  A solve that fails or misses its deadline is discarded (the
shifted previous solution stays in force) and counted.  On the rig the same loop would run on
the wall clock (``Latency`` is the pluggable piece).

Applied per control period: τ = τ_opt(t) + k_p (q_opt(t) − q) + k_d (q̇_opt(t) − q̇), τ_opt the
zero-order hold of the solution in force and q_opt, q̇_opt its linear interpolation (4.13)–(4.15),
saturated at the robot's limits.  Modes (Figs 5.16–5.18): ``nmpc`` (k_p = k_d = 0), ``nmpc_pd``
(mpc.kp, mpc.kd: 5, 0.1), ``open_loop_pd`` (the offline plan, no re-solves, open_loop_kp/kd:
20, 1).  Disturbances: an impulse on the tool before contact, the object displaced after
planning, μ_s off, a sensing delay of the joint states; seeded.

A sensing delay the controller knows (``mpc.sensing_delay_ms``; by default the one the loop
simulates) is compensated (:class:`DelayCompensation`): the NMPC starts from the delayed report
predicted forward with the torques applied since, and the PD terms act on that prediction
(``delay_pd: predicted``) or compare the report with the reference of its own time.

One MCAP per run (lab.logs.recorder): ``/mpc/step`` per solve (solve time, iterations, status,
predicted contact stage, accepted / miss / fallback, latency), ``/mpc/torque`` per period
(applied and PD torque), ``/joint_states`` per period, ``/object/pose`` every 10 periods,
``/mpc/outcome`` once.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from lab.protocol.config import MpcConfig, Perturbation
from lab.report import metrics
from planners.plan import Plan, within_target

MODES = ("nmpc", "nmpc_pd", "open_loop_pd")
DISTURBANCES = ("none", "impulse", "displaced", "friction", "delay")


# ------------------------------------------------------------------------------ latency
class Latency:
    """When a solve's answer is available, in control periods: ``measured`` (wall time,
    rounded up) or a fixed time (a simulated clock: the same result on any machine)."""

    def __init__(self, kind: str, dt: float, fixed_s: float = 0.0):
        self.kind, self.dt, self.fixed_s = kind, dt, fixed_s

    def __call__(self, wall_s: float) -> float:
        s = wall_s if self.kind == "measured" else self.fixed_s
        return math.ceil(s / self.dt - 1e-9) * self.dt


@dataclass
class MpcOutcome:
    mode: str
    disturbance: str
    seed: int
    final_object_position: np.ndarray
    planned_final_object_position: np.ndarray   # where the offline plan leaves the object
    target: np.ndarray
    window: float
    at_rest: bool
    upright: bool
    other_link_contacts: dict
    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    tau: np.ndarray
    tau_pd: np.ndarray
    q_ref: np.ndarray
    object_pose: np.ndarray
    normal_force: np.ndarray
    tool_path: np.ndarray         # tool centre every 10 periods, {I} [m]
    steps: list = field(default_factory=list)       # one dict per solve
    perturbation: Perturbation | None = None
    must_settle: bool = True
    torque_limit: np.ndarray | None = None
    skipped_samples: int = 0      # sampling instants passed while a solve was still running
    error_scale: float = 1.0      # m per unit of the final signals (ObjectSpec)

    @property
    def within_target(self) -> bool:
        return within_target(self.final_object_position, self.target, self.window)

    @property
    def error_m(self) -> float:
        """From where the plan leaves the object, as in `lab sim` (lab.report.metrics.final_error);
        the target is judged by ``within_target``."""
        return metrics.final_error(self.final_object_position, self.planned_final_object_position,
                                   self.error_scale)

    @property
    def success(self) -> bool:
        return (self.within_target and (self.at_rest or not self.must_settle) and self.upright
                and not self.other_link_contacts)

    @property
    def l2_torque(self) -> float:
        """L2 norm of the total input torque, sqrt(∫ ‖τ‖² dt) [N·m·s^½] (§5.4's comparison)."""
        dt = float(self.t[1] - self.t[0]) if len(self.t) > 1 else 0.0
        return float(math.sqrt(np.sum(self.tau ** 2) * dt))

    def solve_ms(self) -> dict:
        ms = np.array([s["solve_ms"] for s in self.steps if s["solved"]], float)
        if ms.size == 0:
            return {"median": None, "p99": None, "max": None}
        return {"median": float(np.median(ms)), "p99": float(np.percentile(ms, 99)),
                "max": float(ms.max())}

    def summary(self) -> dict:
        return {
            "success": self.success, "mode": self.mode, "disturbance": self.disturbance,
            "seed": self.seed, "final_object_position": self.final_object_position.tolist(),
            "planned_final_object_position": self.planned_final_object_position.tolist(),
            "target": self.target.tolist(), "window": self.window, "error_m": self.error_m,
            "within_target": self.within_target, "at_rest": self.at_rest,
            "upright": self.upright, "other_link_contacts": sorted(self.other_link_contacts),
            "steps": len(self.steps), "solve_ms": self.solve_ms(),
            "iterations": {"median": float(np.median([s["iterations"] for s in self.steps]))
                           if self.steps else None},
            "deadline_misses": sum(s["deadline_miss"] for s in self.steps),
            "fallbacks": sum(s["fallback"] for s in self.steps),
            "skipped_samples": self.skipped_samples,
            "l2_torque": self.l2_torque,
            "l2_pd_torque": float(math.sqrt(np.sum(self.tau_pd ** 2) * (
                self.t[1] - self.t[0]))) if len(self.t) > 1 else 0.0,
            "max_abs_torque_Nm": np.abs(self.tau).max(axis=0).tolist() if len(self.tau) else [],
            "torque_limit_Nm": None if self.torque_limit is None else self.torque_limit.tolist(),
            "perturbation": None if self.perturbation is None else {
                "mu_s": self.perturbation.mu_s, "mass": self.perturbation.mass,
                "offset": list(self.perturbation.offset)},
        }


# ------------------------------------------------------------------------------ sensing delay
class DelayCompensation:
    """A known sensing delay of d = ``periods`` control periods, compensated
    (``mpc.sensing_delay_ms``).

    The joint states reported at t were measured at t − d.  The NMPC's initial state S_1 z_1
    (Algorithm 5.1) must be the state *now*, so the report is predicted forward over d with the
    model: semi-implicit Euler (5.16), as the plan and pybullet integrate, on the control grid,
    driven by the torques actually applied over [t − d, t) — the ones this loop sent, so they
    are known exactly: feed-forward, PD and saturation included.  The robot's acceleration is
    the task's (5.9) with the contact force the solution in force predicted for that period
    (its λ, zero-order held as τ (4.14), and its object coordinates): there is no force
    feedback (§5.4), and without it the prediction over a contact misses the push's reaction
    (measured on the ball: up to 0.78 rad/s in q̇ and 4 mrad in q over the 10 ms after the
    strike; outside contact the prediction matches pybullet to 1e-15).

    Why this rather than x̂ = x_meas(t − d) + [x_pred(t) − x_pred(t − d)] on the solution in
    force: the difference assumes the arm moved over d as the prediction did, which is wrong
    precisely when feedback matters (after an impulse, while the PD pushes back, across a
    switch of solutions, at a torque limit); the integration uses what was applied.  Cost:
    d forward-dynamics evaluations per prediction (ABA off contact).

    The NLP's q̇_k is the velocity ``lag`` periods before t_k (semi-implicit staggering,
    lab.control.controller): a report when lag ≥ d, else a point of the predicted trajectory.

    The PD terms (4.13), ``mpc.delay_pd``: ``delayed`` compares the report with the reference
    the loop commanded at the time it was measured (:meth:`reference`) — comparing it with the
    current one reads the delay itself as a tracking error — but the feedback still acts d
    late; ``predicted`` compares the report predicted to now with the current reference (a
    Smith predictor: the delay leaves the feedback loop as far as the model is right).
    """

    def __init__(self, accel, dt: float, periods: int, lag: int):
        """``accel(q, v, tau, z)``: the robot's q̈ at (q, q̇) under τ, with the contact force
        and object coordinates of stage vector ``z`` (see :func:`robot_acceleration`)."""
        from collections import deque
        self.accel, self.dt, self.n, self.lag = accel, float(dt), int(periods), int(lag)
        self.applied: deque = deque(maxlen=max(self.n, 1))  # (τ, stage) of the last d periods
        self.refs: deque = deque(maxlen=self.n + 1)         # (q_ref, q̇_ref) of the last d + 1

    def record(self, tau: np.ndarray, stage: np.ndarray) -> None:
        """The torque applied over the period that starts now (after the saturation) and the
        stage of the solution in force it came from."""
        if self.n:
            self.applied.append((np.array(tau, float), stage))

    def reference(self, q_ref: np.ndarray, v_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Push the reference of now; return the one of d periods ago (the first one while the
        loop is younger than d: the robot was held at the start before)."""
        self.refs.append((q_ref, v_ref))
        return self.refs[0]

    def predict(self, q_meas, v_meas, v_report_earlier=None, lag: int | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
        """(q̂(t), q̂̇(t − lag)) from the report (q, q̇)(t − d); ``v_report_earlier``: the q̇
        reported lag − d periods ago (when lag ≥ d: that velocity was measured, not predicted).
        ``lag`` defaults to the NLP's; 0 gives the state now (the PD's, ``delay_pd:
        predicted``)."""
        lag = self.lag if lag is None else int(lag)
        q, v = np.array(q_meas, float), np.array(v_meas, float)
        applied = list(self.applied) if self.n else []
        steps = len(applied)       # < d while the loop is younger than d (at rest before)
        v_lag = (np.array(v_report_earlier, float) if v_report_earlier is not None
                 else v.copy() if lag >= steps else None)
        for k, (tau, z) in enumerate(applied):
            v = v + self.dt * self.accel(q, v, tau, z)
            q = q + self.dt * v
            if steps - (k + 1) == lag:               # now at t − lag
                v_lag = v.copy()
        return q, v_lag


def robot_acceleration(problem, robot_model, p: np.ndarray):
    """``accel(q, v, tau, z)`` for :class:`DelayCompensation`: the task's acceleration (the
    planner's (5.9) with J_Nᵀλ, planners.tasks) of the robot joints at stage vector z with the
    robot's q, q̇, τ replaced; off contact (λ = 0 in z) the robot model's ABA alone."""
    import casadi as ca
    task = problem.task
    L, nr = task.layout, task.nr
    zs, ps = ca.SX.sym("z", L.nz), task.params.symbols()
    fn = ca.Function("robot_acc", [zs, ps], [task.acceleration(L.split(zs), ps)[:nr]])
    qs, vs, ts, ls = (L.slice(n) for n in ("q", "v", "tau", "lam"))

    def accel(q, v, tau, z):
        if z is None or not np.any(z[ls]):
            return robot_model.aba(q, v, tau)
        z = np.array(z, float)
        z[qs.start:qs.start + nr], z[vs.start:vs.start + nr], z[ts] = q, v, tau
        return np.asarray(fn(z, p), float).ravel()
    return accel


# ------------------------------------------------------------------------------ disturbances
def disturbed(pert: Perturbation, cfg: MpcConfig, kind: str, rng: np.random.Generator
              ) -> Perturbation:
    """The world's perturbation under disturbance ``kind`` (drawn from ``rng`` always the same
    way, so a seed means the same direction and sign whatever the kind)."""
    angle, sign = rng.uniform(0.0, 2 * math.pi), (1.0 if rng.uniform() < 0.5 else -1.0)
    if kind == "displaced":
        d = cfg.displacement_m
        return replace(pert, offset=(pert.offset[0] + d * math.cos(angle),
                                     pert.offset[1] + d * math.sin(angle)))
    if kind == "friction":
        return replace(pert, mu_s=pert.mu_s * (1.0 + sign * cfg.mu_error))
    return pert


def impulse_force(cfg: MpcConfig, rng: np.random.Generator) -> np.ndarray:
    """The constant horizontal force [N] on the tool that makes the impulse (seeded direction)."""
    a = rng.uniform(0.0, 2 * math.pi)
    return cfg.impulse_Ns / cfg.impulse_duration_s * np.array([math.cos(a), math.sin(a), 0.0])


# ------------------------------------------------------------------------------ the loop
def run(proto, problem, plan: Plan, *, mode: str | None = None, disturbance: str | None = None,
        seed: int = 0, mcap: str | Path | None = None, robot_model=None,
        solve_fn=None, latency: Latency | None = None, cfg: MpcConfig | None = None,
        max_time_s: float | None = None) -> MpcOutcome:
    """One closed-loop run of ``plan`` (solved offline by ``problem``, a PlanningProblem of
    ``proto``) in a fresh pybullet world; see the module doc."""
    import pybullet as pb

    from lab.control.controller import TrackingController
    from lab.sim.objects import object_spec
    from lab.sim.world import World
    from planners.mpc import (MpcController, MpcSettings, Window, plan_parameters, sample,
                              stage_at)

    cfg = cfg or proto.mpc
    mode = mode or cfg.mode
    disturbance = disturbance or cfg.disturbance
    robot_model = robot_model if robot_model is not None else problem.robot
    tau_max = np.asarray(robot_model.tau_max, float)
    ctrl = proto.controller
    dt = ctrl.dt
    h = float(plan.h)
    rate = cfg.rate_hz or 1.0 / h
    period = 1.0 / rate
    budget = (cfg.budget_ms / 1e3) if cfg.budget_ms is not None else period
    latency = latency or Latency(cfg.latency, dt, cfg.fixed_latency_ms / 1e3)
    kp, kd = ((cfg.open_loop_kp, cfg.open_loop_kd) if mode == "open_loop_pd" else
              (cfg.kp, cfg.kd) if mode == "nmpc_pd" else (0.0, 0.0))
    delay = int(round((cfg.delay_ms / 1e3 if disturbance == "delay" else 0.0) / dt))
    known = int(round((delay * dt if cfg.sensing_delay_ms is None            # it knows it
                       else cfg.sensing_delay_ms / 1e3) / dt))     # what it assumes

    rng = np.random.default_rng(seed)
    spec_cls = object_spec(proto.task.type, str(proto.path))
    pert = disturbed(spec_cls.draw(proto.task, proto.sim, rng), cfg, disturbance, rng)
    push = impulse_force(cfg, rng)
    obj = spec_cls.from_task(proto.task, proto.sim, pert)
    from lab.sim import reality as R
    reality = R.of_protocol(proto)              # sim.reality: the world as it is (issue 25)
    world = R.drives_plant(World(proto.robot, obj, q0=plan.q[0], v0=plan.v[0],
                                 physics_dt=1.0 / proto.sim.physics_rate_hz, control_dt=dt,
                                 tool_friction=proto.sim.tool_friction,
                                 solver_iterations=proto.sim.solver_iterations,
                                 block_model=proto.sim.block_model, source=str(proto.path),
                                 tau_max=tau_max, reality=reality), reality)
    L, nr = problem.task.layout, problem.task.nr
    lead = TrackingController.reference_lead(plan, ctrl.timing)
    lag = int(round(lead / dt))
    settings = MpcSettings(horizon_stages=cfg.horizon_stages, shrinking=cfg.shrinking,
                           max_iter=cfg.max_iter, budget_s=budget, solver=cfg.solver,
                           branch_rounds=cfg.branch_rounds,
                           accept_constr_viol=cfg.accept_constr_viol)
    mpc = (MpcController(problem, plan, settings, solve_fn=solve_fn)
           if mode != "open_loop_pd" else None)
    if mpc is not None and cfg.object_feedback == "start":
        mpc.set_object_pose(world.object_pose())       # the object at rest, before the motion
    # the model the delay compensation integrates: the controller's parameters (re-aimed from
    # the measured start), or the plan's in open loop
    params = (mpc.parameters(h) if mpc is not None else
              problem.task.params.vector({**plan_parameters(problem.task, plan), "h": h}))
    comp = DelayCompensation(robot_acceleration(problem, robot_model, params), dt, known, lag)
    if mpc is not None:
        active = mpc.reference
    else:
        Z = problem.stages_from_plan(plan)
        active = Window(Z, np.zeros_like(Z), np.zeros(0), 0.0, h)
    pending: tuple[float, Window] | None = None
    rec, scene = (_recorder(mcap, world, plan, proto, robot_model, mode, disturbance, seed)
                  if mcap else (None, None))

    horizon = float(plan.horizon)
    from lab.control.tracking import settled
    rest = settled(world.object_speed, proto.sim.rest_speed, proto.sim.rest_time, ctrl.rate_hz)
    n_min = int(round(horizon / dt))
    cap = n_min + (int(round(proto.sim.max_settle_s / dt)) if obj.settles else 0)
    if max_time_s is not None:
        cap = n_min = int(round(max_time_s / dt))
    rows = {k: [] for k in ("t", "q", "v", "tau", "tau_pd", "q_ref", "pose", "tool", "fn")}
    buf: list[tuple[np.ndarray, np.ndarray]] = []
    steps: list[dict] = []
    k_sample, t_next, next_tick, busy_until, skipped = 0, 0.0, 0, 0.0, 0
    try:
        i = 0
        while True:
            t = i * dt
            q, v, _ = world.joint_state()
            buf.append((q, v))
            qm, vm = buf[max(0, len(buf) - 1 - delay)]        # what the sensors report
            if len(buf) > delay + lag + 1:
                buf.pop(0)
            if pending is not None and t >= pending[0] - 1e-9:
                active, pending = pending[1], None
            if mpc is not None and i == next_tick and t_next < horizon - 1e-9 and (
                    t_next < busy_until - 1e-9):
                skipped += 1                    # the processor is still on the last solve
                k_sample += 1
                t_next = k_sample / rate
                next_tick = int(round(t_next / dt))
            elif mpc is not None and i == next_tick and t_next < horizon - 1e-9:
                # sampling instant k on the exact grid k/rate (one stage apart at 1/h),
                # measured at the nearest control tick
                # the NLP's q̇_k is the velocity h_s/2 before t_k (semi-implicit Euler
                # staggering, lab.control.controller): the one the sensors reported that much
                # earlier; with a known delay, the report predicted forward to t (DelayCompensation)
                earlier = (buf[max(0, len(buf) - 1 - delay - (lag - known))][1]
                           if lag >= known else None)
                q_nlp, v_nlp = comp.predict(qm, vm, earlier) if known else (qm, earlier)
                r = mpc.step(t_next, q_nlp, v_nlp, latency=latency)
                busy_until = t_next + latency(r.solve_time_s)
                k_sample += 1
                t_next = k_sample / rate
                next_tick = int(round(t_next / dt))
                lat = latency(r.solve_time_s)
                if r.accepted:
                    pending = (t + lat, r.window)
                    if lat <= 0.0:
                        active, pending = r.window, None
                row = {"t": t, "solve_ms": r.solve_time_s * 1e3, "latency_ms": lat * 1e3,
                       "iterations": r.iterations, "status": r.status,
                       "accepted": r.accepted, "deadline_miss": r.deadline_miss,
                       "fallback": r.fallback, "last_iterate": r.last_iterate,
                       "contact_stage": r.contact_stage,
                       "task_done": r.task_done, "solved": r.status != "not_solved",
                       "target": r.target.tolist(),
                       "object_predicted": mpc.predicted_outcome(r.window, 0).tolist(),
                       "object_predicted_final": mpc.predicted_outcome(r.window, -1).tolist(),
                       "object_measured": world.object_pose().tolist()}
                steps.append(row)
                if rec:
                    rec.log("/mpc/step", row, int(t * 1e9), "lab.MpcStep")
            tau_ff, q_ref, v_ref = sample(active, t, L, nr, lead)
            if known and cfg.delay_pd == "predicted" and (kp or kd):
                q_now, v_now = comp.predict(qm, vm, lag=0)    # the report, predicted to t
                pd = kp * (q_ref - q_now) + kd * (v_ref - v_now)
            else:
                q_then, v_then = comp.reference(q_ref, v_ref)     # at the report's time
                pd = kp * (q_then - qm) + kd * (v_then - vm)
            tau = np.clip(tau_ff + pd, -tau_max, tau_max)
            comp.record(tau, active.Z[stage_at(active, t, lead)] if known else None)
            if disturbance == "impulse" and cfg.impulse_at_s <= t < (
                    cfg.impulse_at_s + cfg.impulse_duration_s - 1e-9):
                world.call(pb.applyExternalForce, world.robot, world.tool_link, push.tolist(),
                           world.tool_position().tolist(), pb.WORLD_FRAME)
            world.set_torques(tau)
            world.step()
            rows["t"].append(t), rows["q"].append(q), rows["v"].append(v)
            rows["tau"].append(tau), rows["tau_pd"].append(tau - np.clip(tau_ff, -tau_max,
                                                                          tau_max))
            rows["q_ref"].append(q_ref), rows["fn"].append(world.last_normal_force)
            if i % 10 == 0:
                rows["pose"].append(world.object_pose())
                rows["tool"].append(world.tool_position())
            if rec:
                tn = int(t * 1e9)
                rec.log_joint_states(world.joint_names, q, v, tau, tn)
                rec.log("/mpc/torque", {"t": t, "tau": tau.tolist(), "tau_pd": pd.tolist(),
                                        "q_ref": q_ref.tolist(),
                                        "normal_force": world.last_normal_force}, tn,
                        "lab.MpcTorque")
                if i % 10 == 0:
                    pose = world.object_pose()
                    rec.log("/object/pose", {"t": t, "pose": pose.tolist()}, tn,
                            "lab.ObjectPose")
                    scene.log_state(tn, q, pose)           # /tf for the 3D panel, 100 Hz
            i += 1
            if i >= n_min and (not obj.settles or rest() or i >= cap):
                break
        final = world.object_pose()
        tilt = world.object_tilt()
        others = dict(world.other_link_impulse)
    except BaseException as exc:        # Ctrl-C, a stop signal, a bug: the log says so, closed
        if rec:
            rec.log("/mpc/stopped", {"t": i * dt, "reason": f"{type(exc).__name__}: {exc}"},
                    int(i * dt * 1e9), "lab.MpcStopped")
            rec.close()
        raise
    finally:
        world.close()
    arr = {k: np.asarray(x, float) for k, x in rows.items()}
    out = MpcOutcome(
        mode=mode, disturbance=disturbance, seed=seed, final_object_position=final,
        planned_final_object_position=np.asarray(plan.final_object_position, float),
        target=np.asarray(plan.target, float), window=float(plan.window),
        at_rest=rest.done, upright=bool(tilt < proto.sim.upright_tilt),
        other_link_contacts=others, t=arr["t"], q=arr["q"], v=arr["v"], tau=arr["tau"],
        tau_pd=arr["tau_pd"], q_ref=arr["q_ref"], object_pose=arr["pose"],
        normal_force=arr["fn"], tool_path=arr["tool"], steps=steps, perturbation=pert, must_settle=obj.settles,
        torque_limit=tau_max, skipped_samples=skipped, error_scale=obj.error_scale)
    if rec:
        from planners.plan import plain
        rec.log("/mpc/outcome", plain(out.summary()), int(arr["t"][-1] * 1e9), "lab.MpcOutcome")
        rec.close()
    return out


def _recorder(path, world, plan, proto, robot_model, mode, disturbance, seed):
    """The run's MCAP, and its 3D scene (lab.sim.replay3d: URDF, /tf, /scene)."""
    import json

    from lab.logs.recorder import Recorder
    from lab.sim.replay3d import Scene
    from planners import plan as plan_file
    rec = Recorder(path, time_ns=lambda: int(world.t * 1e9), profile="cio-lab mpc")
    for name in ("lab.MpcStep", "lab.MpcTorque", "lab.ObjectPose", "lab.MpcOutcome",
                 "lab.MpcStopped"):
        rec.register_schema(name, {"title": name, "type": "object"})
    rec.add_metadata("mpc", {"protocol": proto.name, "mode": mode, "disturbance": disturbance,
                             "seed": str(seed), "reality": proto.sim.reality or "",
                             "config": json.dumps(
                                 {k: getattr(proto.mpc, k) for k in
                                  proto.mpc.__dataclass_fields__})})
    rec.add_attachment("plan.json", "application/json", plan_file.dumps(plan).encode())
    return rec, Scene(rec, proto.robot, robot_model, world.obj, plan)
