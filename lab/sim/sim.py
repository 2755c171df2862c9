"""A plan tracked in pybullet, and what became of the object (the simulations of §5.2 and §6.2).

:func:`simulate` runs one plan in a fresh :class:`lab.sim.world.World` under the tracking
controller (4.13)–(4.15) — the rigs' control loop :func:`lab.control.tracking.track`, on the
world wrapped as a :class:`DirectPlant` — past the horizon until the object has come to rest, and
returns a :class:`SimOutcome`: time series, the object's final pose against the plan's, the
contact impulse ∫F_n dt against the plan's ∫λ dt, tracking errors and timings.  Thesis §6.2's
comparison (Figs 6.4/6.5), the same experiment planned with and without Newton's restitution
law (4.19) and both simulated, plans too: it is :func:`lab.planning.experiment.ablation`.
:class:`Randomization` perturbs a repetition (friction, mass, placement, yaw, force-sensor
noise), seeded.

pybullet is imported only when a world is built, so loading protocols stays light.
"""
from __future__ import annotations

from collections import deque

import functools
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lab.control.controller import ControllerConfig
from lab.control.tracking import settled, track
from lab.protocol.config import Perturbation, Randomization, SimConfig  # noqa: F401  (re-exported)
from lab.report import metrics
from planners.plan import Plan, PlanError


# ------------------------------------------------------------------------------ outcome
@dataclass
class SimOutcome:
    """One simulated run.  Time series are sampled at the control ticks t_j: q, q̇ and the object
    pose measured at t_j, τ commanded at t_j (held over the period), F_n the mean tool–object
    normal force over that period."""

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    tau: np.ndarray
    q_ref: np.ndarray
    normal_force: np.ndarray
    normal_force_measured: np.ndarray     # with the sensor noise of the randomisation
    object_pose: np.ndarray               # the object's pose per tick (block: x, y, θ)
    object_tilt: np.ndarray
    tool_position: np.ndarray
    final_object_pose: np.ndarray
    planned_final_object_position: np.ndarray
    target: np.ndarray
    window: float
    impulse_plan_Ns: float
    impulse_sim_Ns: float
    max_tracking_error_rad: np.ndarray
    max_abs_torque: np.ndarray
    torque_limit: np.ndarray              # per joint [N·m]
    saturated_steps: int
    at_rest: bool
    upright: bool
    sim_wall_time_s: float
    simulated_time_s: float
    horizon_s: float
    seed: int
    perturbation: Perturbation
    settings: dict = field(default_factory=dict)
    other_link_contacts: dict = field(default_factory=dict)   # link -> impulse [N·s]
    first_contact_s: float = 0.0          # the plan's first contact [s]
    must_settle: bool = True              # False: measured at the horizon (an object rolling on)
    error_scale: float = 1.0              # m per unit of the final signals (ObjectSpec)

    @property
    def error_m(self) -> float:
        """Distance of the object's final position from where the plan left it [m]."""
        return metrics.final_error(self.final_object_pose, self.planned_final_object_position,
                                   self.error_scale)

    @property
    def within_target(self) -> bool:
        """Final centre inside target ± window on both axes (the plan's own criterion)."""
        return metrics.within_target(self.final_object_pose, self.target, self.window)

    @functools.cached_property
    def measured_contact(self) -> dict[str, float]:
        """Peak force and impulse of the noisy normal force, as the runner measures them."""
        return metrics.contact(self.t, self.normal_force_measured, self.first_contact_s)

    @property
    def success(self) -> bool:
        """Inside the window, at rest (objects that settle), upright, and touched by the
        tool only."""
        return (self.within_target and (self.at_rest or not self.must_settle) and self.upright
                and not self.other_link_contacts)

    @property
    def impulse_ratio(self) -> float:
        return self.impulse_sim_Ns / self.impulse_plan_Ns if self.impulse_plan_Ns > 0 else math.nan

    @property
    def max_tilt_rad(self) -> float:
        return float(np.max(self.object_tilt)) if len(self.object_tilt) else 0.0

    def summary(self) -> dict[str, Any]:
        """The fields `lab sim --json` prints (plain data)."""
        return {
            "final_object_pose": self.final_object_pose.tolist(),
            "planned_final_object_position": self.planned_final_object_position.tolist(),
            "target": self.target.tolist(), "window": self.window,
            "error_m": self.error_m, "within_target": self.within_target,
            "at_rest": self.at_rest, "upright": self.upright, "success": self.success,
            "max_tilt_rad": self.max_tilt_rad,
            "impulse_plan_Ns": self.impulse_plan_Ns, "impulse_sim_Ns": self.impulse_sim_Ns,
            "impulse_ratio": self.impulse_ratio,
            **self.measured_contact,
            "max_normal_force_N": float(np.max(self.normal_force, initial=0.0)),
            "max_tracking_error_rad": self.max_tracking_error_rad.tolist(),
            "max_abs_torque_Nm": self.max_abs_torque.tolist(),
            "torque_limit_Nm": self.torque_limit.tolist(),
            "other_link_contacts": [{"link": k, "impulse_Ns": v}
                                    for k, v in sorted(self.other_link_contacts.items())],
            "saturated_steps": self.saturated_steps,
            "sim_wall_time_s": self.sim_wall_time_s, "simulated_time_s": self.simulated_time_s,
            "horizon_s": self.horizon_s, "seed": self.seed,
            "perturbation": {"mu_s": self.perturbation.mu_s, "mass": self.perturbation.mass,
                             "offset": list(self.perturbation.offset),
                             "yaw_offset": self.perturbation.yaw_offset,
                             "force_noise": self.perturbation.force_noise},
            "settings": self.settings,
        }


# ------------------------------------------------------------------------------ running
def check_task_type(plan: Plan, task, source: str = "<plan>", required: bool = False) -> None:
    """Refuse a plan made for another task type; one that names none (a cio-plan/1 file of the
    block push) is taken as the protocol's unless ``required``."""
    kind = plan.task.get("type")
    if (kind is not None or required) and kind != task.type:
        raise PlanError(source, "task.type", f"plan is for task {kind!r}, the protocol's is "
                        f"{task.type!r}")


def check_plan_shape(plan: Plan, robot_cfg, task, source: str = "<plan>") -> None:
    """Refuse a plan of another task type, other joints or another number of torques than the
    protocol's robot (what a tracked plan and a warm start must share)."""
    check_task_type(plan, task, source)
    if tuple(plan.joint_names) != tuple(robot_cfg.actuated_joints):
        raise PlanError(source, "joint_names", f"plan is for joints {list(plan.joint_names)}, the "
                        f"protocol's robot has {list(robot_cfg.actuated_joints)}")
    if plan.tau.shape[1] != len(robot_cfg.actuated_joints):
        raise PlanError(source, "arrays.tau", f"{plan.tau.shape[1]} torque columns, the "
                        f"protocol's robot has {len(robot_cfg.actuated_joints)} actuated joints")


def check_plan(plan: Plan, robot_cfg, task, source: str = "<plan>", model=None) -> None:
    """Refuse a plan that must not move the arm, or that belongs to another set-up: not solved,
    other joints, start or horizon, torques, velocities or positions beyond the robot model's
    limits (the protocol's, capped by the URDF's), another object start, or what the task's
    object refuses (the block: other links too near it).
    ``robot_cfg`` is the protocol's RobotConfig; ``model`` its RobotModel when already built."""
    from lab.sim.objects import object_spec
    if not plan.converged:   # a plan that did not reproduce: lab.planning.plan_check decides
        raise PlanError(source, "status", f"plan is {plan.status!r}, not 'solved': it must not "
                        "be run")
    check_plan_shape(plan, robot_cfg, task, source)
    if not np.allclose(plan.q[0], robot_cfg.q_start, atol=1e-6):
        raise PlanError(source, "arrays.q", f"plan starts at q = {plan.q[0].round(4).tolist()}, "
                        f"the protocol's robot.q_start is {list(robot_cfg.q_start)}")
    spec = object_spec(task.type, source).from_task(task)
    names = list(plan.final_signals)
    missing = [n for n in names if n not in plan.signals]
    if missing:
        raise PlanError(source, "signals", f"the plan has no signal {missing[0]!r}")
    start = np.array([plan.signals[n][0] for n in names])
    if not np.allclose(start, spec.start_pose(), atol=1e-6):
        raise PlanError(source, "signals." + "/".join(names), f"plan's object starts at "
                        f"{start.round(4).tolist()}, the protocol's {spec.start_field} places it "
                        f"at {np.round(spec.start_pose(), 4).tolist()}")
    horizon = task.horizon * plan.time_scale
    if abs(plan.horizon - horizon) > 1e-6 * max(1.0, horizon):
        raise PlanError(source, "arrays.t", f"plan lasts {plan.horizon:g} s, the protocol's "
                        f"task.horizon is {task.horizon:g} s (× time scale {plan.time_scale:g})")
    from planners.problem import build_robot
    model = model if model is not None else build_robot(robot_cfg, source)
    bounds = [("tau", plan.tau, -model.tau_max, model.tau_max, "robot.torque_limit", "N·m"),
              ("v", plan.v, -model.v_max, model.v_max, "robot.velocity_limit", "rad/s"),
              ("q", plan.q, model.q_lower, model.q_upper,
               "the joint limits (robot.q_min/q_max within the URDF joint limits)", "rad")]
    for name, x, lo, hi, what, unit in bounds:
        slack = 1e-6 * (1.0 + np.abs(hi))
        bad = np.flatnonzero(np.any((x < lo - slack) | (x > hi + slack), axis=0))
        if bad.size:
            j = int(bad[0])
            raise PlanError(source, f"arrays.{name}", f"joint {plan.joint_names[j]} spans "
                            f"{x[:, j].min():.4g} … {x[:, j].max():.4g} {unit}, beyond {what} "
                            f"({lo[j]:.4g} … {hi[j]:.4g} {unit}): the plan is not for this robot")
    refused = spec.check_plan(plan, model)
    if refused:
        raise PlanError(source, "arrays.q", refused)


OBJECT_POSE = "lab.ObjectPose"            # the schema of a recording's /object/pose


class DirectPlant:
    """A pybullet world as a :class:`lab.control.tracking.Plant`: the drives' law
    τ = τ_ff + k_p (q_ref − q) + k_d (q̇_ref − q̇) evaluated on the host from the world's own
    state and applied as joint torques, saturated at ±τ_max (no bus, no sensor noise)."""

    def __init__(self, world, tau_max, pace: bool = False, recorder=None, scene=None,
                 scene_every: int = 10, latency_steps: int = 0):
        self.world = world
        # commands in flight (a reality's command latency): applied latency_steps periods late
        self._delayed = deque([None] * latency_steps, maxlen=latency_steps + 1)
        self.tau_max = np.broadcast_to(np.asarray(tau_max, float), (world.n_joints,))
        self.pace, self.t_wall = pace, time.perf_counter()
        self.normal_force: list[float] = []       # mean tool–object F_n per period [N]
        self.saturated_steps = 0
        # a recording (lab.logs.recorder): references, joint states, and every scene_every
        # periods the object and the 3D scene's transforms (lab.sim.replay3d), sim time
        self.recorder, self.scene, self.scene_every, self.cycles = recorder, scene, scene_every, 0

    def read(self):
        return self.world.joint_state()[:2]

    def cycle(self, cmd):
        w = self.world
        q, v, _ = w.joint_state()
        self._delayed.append(cmd)
        late = self._delayed[0]
        tau = (np.zeros(w.n_joints) if late is None else
               late.tau_ff + late.kp * (late.p_ref - q) + late.kd * (late.v_ref - v))
        out = np.clip(tau, -self.tau_max, self.tau_max)
        self.saturated_steps += bool(np.any(out != tau))
        t_cmd = w.t
        w.set_torques(out)
        w.step()
        self.normal_force.append(w.last_normal_force)
        if self.pace:                                 # watchable: pace to real time
            time.sleep(max(0.0, w.t - (time.perf_counter() - self.t_wall)))
        state = w.joint_state()
        if self.recorder is not None:
            self._record(cmd, t_cmd, state[0], state[1], out)
        return state

    def _record(self, cmd, t_cmd: float, q, v, tau) -> None:
        rec, w = self.recorder, self.world
        t_ns = int(round(w.t * 1e9))
        rec.log_reference(w.joint_names, cmd.p_ref, cmd.v_ref, cmd.kp, cmd.kd, cmd.tau_ff,
                          int(round(t_cmd * 1e9)))
        rec.log_joint_states(w.joint_names, q, v, tau, t_ns)
        if self.cycles % self.scene_every == 0:
            pose = w.object_pose()
            rec.log("/object/pose", {"t": w.t, "pose": pose.tolist()}, t_ns, OBJECT_POSE)
            if self.scene is not None:
                self.scene.log_state(t_ns, q, pose)          # stamped as /joint_states
        self.cycles += 1

    def wrench(self) -> np.ndarray:
        return np.r_[self.world.contact_force_on_tool(), 0.0, 0.0, 0.0]


def simulate(plan: Plan, robot_cfg, task, controller: ControllerConfig = ControllerConfig(),
             sim: SimConfig = SimConfig(), *, seed: int = 0, gui: bool = False,
             source: str = "<plan>", perturbation: Perturbation | None = None,
             robot_model=None, recorder=None, reality=None) -> SimOutcome:
    """Track ``plan`` in pybullet until the object is at rest (or the cap); see module doc.
    ``perturbation`` gives the world's values instead of a draw from ``sim.randomization``
    (the seed then only drives the force-sensor noise); ``robot_model``: the protocol's
    RobotModel when the caller has built it (built here otherwise); ``recorder``: a
    lab.logs.recorder.Recorder to log the run into (the caller closes it): the 3D scene, then
    per control period the references and joint states, at 100 Hz the object and /tf;
    ``reality``: the lab.sim.reality.Reality the world plays (None: the planner's model — the
    physics check inside planning never passes one)."""
    from lab.sim.objects import object_spec
    from lab.sim.world import World
    from planners.problem import build_robot

    robot_model = robot_model if robot_model is not None else build_robot(robot_cfg, source)
    check_plan(plan, robot_cfg, task, source, robot_model)
    tau_max = robot_model.tau_max
    rng = np.random.default_rng(seed)
    spec_cls = object_spec(task.type, source)
    pert = spec_cls.draw(task, sim, rng)            # drawn always: the same noise stream
    pert = pert if perturbation is None else perturbation
    obj = spec_cls.from_task(task, sim, pert)
    t_wall = time.perf_counter()
    world = World(robot_cfg, obj, q0=plan.q[0], v0=plan.v[0], physics_dt=1.0 / sim.physics_rate_hz,
                  control_dt=controller.dt, tool_friction=sim.tool_friction,
                  solver_iterations=sim.solver_iterations, block_model=sim.block_model, gui=gui,
                  source=source, tau_max=tau_max, reality=reality)
    rows: dict[str, list] = {"pose": [], "tilt": [], "tool": []}

    def observe(i: int) -> None:                     # the object and the tool at t_i
        rows["pose"].append(world.object_pose()), rows["tilt"].append(world.object_tilt())
        rows["tool"].append(world.tool_position())
    try:
        from lab.sim.reality import NOMINAL, command_latency, drives_plant
        scene = None
        if recorder is not None:
            from lab.sim.replay3d import Scene
            recorder.register_schema(OBJECT_POSE, {"title": OBJECT_POSE, "type": "object"})
            scene = Scene(recorder, robot_cfg, robot_model, obj, plan, 0)
        plant = DirectPlant(drives_plant(world, reality or NOMINAL), tau_max, pace=gui,
                            recorder=recorder, scene=scene,
                            scene_every=max(1, int(round(controller.rate_hz / 100.0))),
                            latency_steps=command_latency(reality))
        rest = settled(world.object_speed, sim.rest_speed, sim.rest_time, controller.rate_hz)
        # an object that rolls on (the ball) is measured at the horizon, as its plan is
        run = track(plant, plan, controller, tau_max, np.asarray(obj.push_direction),
                    until=rest if obj.settles else None,
                    timeout_s=sim.max_settle_s if obj.settles else 0.0, on_cycle=observe)
        final = world.object_pose()
        tilt = world.object_tilt()
        impulse = world.impulse
        others = dict(world.other_link_impulse)
        simulated = world.t
    finally:
        world.close()
    wall = time.perf_counter() - t_wall
    arr = {k: np.asarray(v, float) for k, v in rows.items()}
    force = np.asarray(plant.normal_force, float)
    noise = rng.standard_normal(len(force)) * pert.force_noise
    return SimOutcome(
        t=run.t, q=run.q, v=run.v, tau=run.tau, q_ref=run.q_ref,
        normal_force=force, normal_force_measured=force + noise, object_pose=arr["pose"],
        object_tilt=arr["tilt"], tool_position=arr["tool"], final_object_pose=final,
        planned_final_object_position=plan.final_object_position.copy(),
        target=np.asarray(plan.target, float), window=plan.window,
        impulse_plan_Ns=plan.impulse(), impulse_sim_Ns=float(impulse),
        max_tracking_error_rad=run.max_tracking_error,
        max_abs_torque=np.abs(run.tau).max(axis=0),
        torque_limit=tau_max, saturated_steps=plant.saturated_steps,
        at_rest=rest.done, must_settle=obj.settles, error_scale=obj.error_scale, upright=bool(tilt < sim.upright_tilt), sim_wall_time_s=wall,
        simulated_time_s=simulated, horizon_s=plan.horizon, seed=seed, perturbation=pert,
        first_contact_s=metrics.first_contact_s(plan),
        settings={"block_model": sim.block_model, "physics_rate_hz": sim.physics_rate_hz,
                  "control_rate_hz": controller.rate_hz, "mu_s": pert.mu_s, "mass": pert.mass,
                  "tool_friction": sim.tool_friction,
                  **({"reality": reality.record()} if reality is not None else {})},
        other_link_contacts=others)
