"""The pybullet world as the plant of the emulated rig's own process (:mod:`drivers.slcan_adapter`
loads it by name: ``plant="lab.rig.emulated_world:make_world"``).

:func:`make_world` builds :class:`lab.sim.world.World` from the protocol as
:class:`lab.rig.rig.SimRig` does (robot, the task's block, the ``sim`` settings), with one
control period per physics step (``control_dt = physics_dt = 1/sim.physics_rate_hz``: the
adapter steps the plant at that step on the monotonic clock).  :class:`EmulatedWorld` adds what
the process is asked over its control socket (``plant`` requests, :meth:`EmulatedWorld.control`):
the block's placement, properties, pose and speed, the contact force on the tool, and the
at-rest watch, evaluated here at every physics step so that the host need not poll every cycle
(the same rule as :class:`lab.control.tracking.settled`, counted in physics steps).
:meth:`EmulatedWorld.tool_wrench` is what the process' F/T sensor measures.
"""
from __future__ import annotations

import math

import numpy as np

from lab.sim.world import World


class EmulatedWorld(World):
    """A :class:`World` that answers the emulated rig's requests (see module doc)."""

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self._rest: dict | None = None

    def step(self) -> None:
        super().step()
        w = self._rest
        if w is not None and not w["done"]:
            w["still"] = w["still"] + 1 if self.block_speed() < w["speed"] else 0
            w["done"] = w["still"] >= w["needed"]

    def tool_wrench(self) -> np.ndarray:
        """Force on the tool over the last step, no torque: the tool contact is a point at the
        sensor's axis line (as SimRig's sensor)."""
        w = np.zeros(6)                      # (np.r_ costs this 1 kHz loop 20 µs a sample)
        w[:3] = self.last_contact_force
        return w

    # -- the control socket's `plant` requests --------------------------------------------
    def control(self, method: str, args: dict):
        fn = _REQUESTS.get(method)
        if fn is None:
            raise ValueError(f"unknown world request {method!r} (known: {sorted(_REQUESTS)})")
        return fn(self, **args)

    def _place(self, centre, yaw):
        self.place_block(centre, float(yaw))
        return self.block_pose()

    def _watch_rest(self, rest_speed: float, rest_time: float):
        """Start counting physics steps with the block slower than ``rest_speed`` [m/s]; done
        after ``rest_time`` [s] of them in a row."""
        needed = max(1, int(math.ceil(float(rest_time) / self.dt - 1e-9)))
        self._rest = {"speed": float(rest_speed), "needed": needed, "still": 0, "done": False}
        return needed

    def _rest_state(self):
        w = self._rest
        if w is None:
            raise ValueError("no rest watch: send watch_rest first")
        return {"done": w["done"], "still_s": w["still"] * self.dt, "speed": self.block_speed()}

    def _state(self):
        q, v, tau = self.joint_state()
        return {"t": self.t, "steps": self.steps, "q": q, "v": v, "tau": tau,
                "block_pose": self.block_pose(), "block_speed": self.block_speed(),
                "contact_force": self.last_contact_force, "impulse": self.impulse,
                "other_link_impulse": dict(self.other_link_impulse)}


_REQUESTS = {
    "place_block": EmulatedWorld._place,
    "remove_block": lambda w: w.remove_block(),
    "set_block_properties": lambda w, mu=None, mass=None: w.set_block_properties(mu, mass),
    "block_pose": lambda w: w.block_pose(),
    "block_speed": lambda w: w.block_speed(),
    "contact_force": lambda w: w.last_contact_force,
    "watch_rest": EmulatedWorld._watch_rest,
    "rest": EmulatedWorld._rest_state,
    "state": EmulatedWorld._state,
}


def make_world(n_joints: int, dt: float, protocol, block: dict | None = None, q0=None,
               tau_max=None, source: str = "<protocol>") -> EmulatedWorld:
    """The protocol's world with one control period of ``dt`` = its physics step.

    ``protocol``: a protocol file's path, or its mapping (``Protocol.to_dict()``: the protocol as
    the host runs it, ``--rig`` applied).  ``block``: the
    :class:`lab.sim.objects.block.BlockSpec` fields to use (the calibrated task's block, as the
    host has it); default the protocol's task.  ``tau_max``: the robot model's torque limits
    (default: built from the URDF here)."""
    from lab.protocol.protocol import from_mapping, load
    from lab.sim.objects.block import BlockSpec

    proto = load(protocol) if isinstance(protocol, str) else from_mapping(protocol, source)
    sim = proto.sim
    physics_dt = 1.0 / sim.physics_rate_hz
    if abs(dt - physics_dt) > 1e-12:
        raise ValueError(f"the adapter's physics step {dt} s is not the protocol's "
                         f"1/sim.physics_rate_hz = {physics_dt} s")
    spec = (BlockSpec(**{**block, "size": tuple(block["size"]),
                         "centre": tuple(block["centre"])})
            if block is not None else BlockSpec.from_task(proto.task))
    world = EmulatedWorld(proto.robot, spec, q0=q0, physics_dt=physics_dt, control_dt=physics_dt,
                          tool_friction=sim.tool_friction, solver_iterations=sim.solver_iterations,
                          block_model=sim.block_model, source=source,
                          tau_max=None if tau_max is None else np.asarray(tau_max, float))
    if world.n_joints != n_joints:
        world.close()
        raise ValueError(f"the adapter drives {n_joints} joints, the protocol's robot has "
                         f"{world.n_joints} actuated joints")
    return world
