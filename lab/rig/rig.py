"""The rig: the one interface the lab procedure talks to (drives, F/T sensor, block, clock).

Like python-can's Bus in front of its backends, :class:`Rig` is one class with back-ends chosen
by the protocol's ``rig.kind`` (the third, ``emulated``, is :mod:`lab.rig.emulated`: the
hardware rig's host side against the world in another process):

* ``sim`` (default) — the pybullet :class:`lab.sim.world.World` behind emulated MIT-mode drives on
  one in-process python-can link per CAN channel (:mod:`drivers.loopback_bus`) and an emulated
  ATI Net F/T on UDP loopback, all in lock-step with a simulated clock: every byte of a hardware run is packed,
  sent and decoded, deterministically and faster than real time;
* ``hardware`` — the same :class:`drivers.drive_group.DriveGroup` (one DriveBus per CAN
  channel of ``rig.buses``) on SocketCAN, the same
  :class:`drivers.ati_netft.NetFT` client on the sensor's address, a fixed-rate real-time clock,
  and the operator for what only a person can do (placing and measuring the block).

Everything the runner needs is a method here — start, arm, confirm, perturb (a repetition's
seeded variation), rest_check (the block at rest), place/remove the block, its pose, e-stop,
close — so the runner never asks which kind it has; :func:`lab.rig.kinds.open_rig` builds
the protocol's.
"""
from __future__ import annotations

import sys
from typing import Callable

import numpy as np

from drivers.ati_netft import FTCalibration, NetFT, check_sample_age
from drivers.drive_bus import BusState
from drivers.drive_group import DriveGroup
from drivers.realtime import QuietCollector, ShareMeter, rt_share_limit
from lab.control.clock import RealTimeClock, SimClock
from lab.control.controller import DriveCommand
from lab.logs.recorder import stamp
from lab.protocol.config import RigConfig
from lab.rig.buses import bus_config
from planners.config import RobotConfig
from planners.robot import RobotModel


#: the interpreter's thread switch interval while a live rig is armed (the emulated rig: open)
#: [s]; Python's 5 ms let the F/T reader thread keep the lock that long from the control thread
SWITCH_INTERVAL_S = 1e-4


def ft_client(rig: RigConfig, host: str, port: int | None = None, **kw) -> NetFT:
    """The Net F/T client with the rig's calibration."""
    cal = FTCalibration(rig.ft_counts_per_force, rig.ft_counts_per_torque)
    return NetFT(host, **({} if port is None else {"port": port}), calibration=cal, **kw)


def ft_noise(sim) -> np.ndarray:
    """σ of the simulated sensor's noise per axis: the protocol's force noise, 5 % of it on the
    torques."""
    sigma = sim.randomization.force_noise
    return np.r_[np.full(3, sigma), np.full(3, 0.05 * sigma)]


SAMPLE_EVERY = 10       # control cycles between block poses and 3D transforms (100 Hz at 1 kHz)


class Rig:
    """Drives + F/T sensor + clock, and the block as far as the rig can handle it."""

    kind = "abstract"
    sensor_thread = True      # the F/T client reads datagrams in its own thread (live rigs)
    #: the drives and the world move on in wall-clock time (lab.control.tracking reads the
    #: plan at the clock's time); the arm stays armed, holding, between repetitions
    realtime = False
    _write_deferred = None        # the attached recorder's, on a live rig (attach)
    # the collector and the switch interval as they were while the interpreter is quiet
    # (_quiet_interpreter; lab.rig.emulated quietens it before its world starts)
    _collector: QuietCollector | None = None
    cyclic_garbage: int | None = None   # what the collector found after the loop (0: none)
    _switch_before: float | None = None
    defer_recording = True        # a live rig encodes a cycle's messages after its send

    def __init__(self, bus: DriveGroup, ft: NetFT, clock, joint_names):
        self.bus, self.ft, self.clock = bus, ft, clock
        self.joint_names = tuple(joint_names)
        self.recorder = None
        self.scene = None                 # lab.sim.replay3d.Scene while a recording is attached
        self._ft_count = 0
        self._cycles = 0

    # -- recording -------------------------------------------------------------------------
    def attach(self, recorder, scene=None) -> None:
        """Route frames, states, references, F/T samples and events to ``recorder`` (or None),
        and the 3D scene's transforms to ``scene`` (a :class:`lab.sim.replay3d.Scene`)."""
        if self.recorder is not None:
            self.bus.log_stats()                 # each bus's statistics at the end of a motion
            self._log_ft_link()
        if self._write_deferred is not None:
            self.recorder.defer(False)
        self.recorder, self.scene = recorder, scene
        # a live cycle's messages are encoded after its send, while the commands and replies
        # are on the wire (Rig.cycle), not between a reply and the next tick
        self._write_deferred = getattr(recorder, "write_deferred", None) \
            if self.realtime and self.defer_recording else None
        if self._write_deferred is not None:
            recorder.defer(True)
        self.bus.recorder = recorder
        self.ft.on_sample = recorder.log_ft_sample if recorder is not None else None

    def bus_stats(self) -> dict[str, dict]:
        """Each CAN channel's statistics (cycles, missed replies, reply latency, frames)."""
        return self.bus.bus_stats()

    def event(self, kind: str, message: str, level: str = "info") -> None:
        if self.recorder is not None:
            self.recorder.log_event(kind, message, self.clock.now_ns(), level=level)

    # -- motion ----------------------------------------------------------------------------
    def start(self) -> None:
        """Configure the drives (read-only), start the F/T stream and tare it."""
        self.start_reading()
        self.ft.bias()
        self._sensor_biased()

    def start_reading(self) -> None:
        """Configure the drives (read-only) and start the F/T stream, untared (bring-up)."""
        self.bus.configure()
        self.ft.start(reader=self.sensor_thread)
        self._sensor_streaming()

    def idle_read(self):
        """One read of every drive, nothing armed (a CycleResult), and the period's wait."""
        r = self.bus.read_states()
        self._after_cycle()
        return r

    def _sensor_streaming(self) -> None:
        self._after_cycle()                      # let the first samples arrive

    def _sensor_biased(self) -> None:
        pass

    def arm(self) -> None:
        """Enter motor mode (once: the arm stays armed and held between motions)."""
        if self.bus.state is not BusState.ARMED:
            if self.realtime:
                self._quiet_interpreter()
            self.bus.arm()
            self.event("arm", "drives armed")

    def _quiet_interpreter(self) -> None:
        """For a live loop, once until close: everything alive now (the plan, the model, the
        solver's modules) out of the collector's way — a full collection of this process takes
        25 ms, far longer in a test session: periods without a command — and no automatic
        collection at all (:class:`drivers.realtime.QuietCollector`: a young-generation pass
        cost 0.25 ms, a middle one 2 ms; the loop's garbage is freed by reference count);
        and a 0.1 ms thread switch interval: the F/T reader thread shares the interpreter lock,
        and a control thread waking from a sleep or a select waited up to the default 5 ms for
        it while queued datagrams kept it busy (a 30 µs sleep took 150 µs on average)."""
        if self._collector is None:
            self._collector = QuietCollector()
            self._collector.quiet()
            self._switch_before = sys.getswitchinterval()
            sys.setswitchinterval(SWITCH_INTERVAL_S)

    def _loud_interpreter(self) -> None:
        """The collector and the switch interval as they were (see _quiet_interpreter)."""
        if self._switch_before is not None:
            sys.setswitchinterval(self._switch_before)
            self._switch_before = None
        if self._collector is not None:
            self.cyclic_garbage = self._collector.loud()
            self._collector = None

    @property
    def armed(self) -> bool:
        return self.bus.state is BusState.ARMED

    def read(self):
        """Latest joint positions and velocities (a read cycle unless the drives are armed)."""
        if self.bus.state is BusState.ARMED:
            st = self.bus.last_states
            return (np.array([s.position for s in st]), np.array([s.velocity for s in st]))
        r = self.bus.read_states()
        return r.q, r.v

    def cycle(self, cmd: DriveCommand):
        """One control period: send the commands, collect the replies (q, q̇, τ).  A live rig's
        cycle returns the replies to the previous cycle's commands (pipelined: they fly while
        the caller computes the next command; drivers.drive_lifecycle.DriveLifecycle.cycle)."""
        sample = self.recorder is not None and self._cycles % SAMPLE_EVERY == 0
        pose = self._sample_pose() if sample else None        # at t, with the q sent back
        # the bus checks the arrays (a NaN faults it to the safe state, nothing is sent); a
        # live rig's commands leave on the clock's tick, after last cycle's replies are booked
        r = self.bus.cycle_arrays(cmd.p_ref, cmd.v_ref, cmd.kp, cmd.kd, cmd.tau_ff,
                                  before_send=self.clock.wait_next if self.realtime else None)
        self._cycles += 1
        if self._write_deferred is not None:
            self._write_deferred()
        if sample:
            self._log_block(r.t_ns, pose)
            if self.scene is not None:
                self.scene.log_state(r.t_ns, r.q, pose)      # stamped as /joint_states
        if not self.realtime:
            self._after_cycle()
        return r.q, r.v, r.tau

    def _sample_pose(self):
        """The block pose logged with a cycle (a live rig: never holding up the loop)."""
        return self.block_pose()

    def _log_block(self, t_ns: int, pose) -> None:
        pass

    def _after_cycle(self) -> None:
        if not self.realtime:                 # (a live rig waited for its tick before sending)
            self.clock.wait_next()

    def _log_ft_link(self) -> None:
        """The F/T link at the end of a motion, as an event (live rigs; a lock-step sensor
        loses nothing)."""

    def ft_report(self) -> dict:
        """The F/T link since :meth:`mark_bus_stats` (live rigs: samples, lost, newest-sample
        age max); {} on a lock-step rig."""
        return {}

    def mark_bus_stats(self) -> None:
        """Start the window of :meth:`bus_report` (the execute step's): from here every
        cycle's period and latency is kept, however long the step."""
        self._stats_marks = {ch: (st.mark(), st.frames.early, st.frames.stale,
                                  sum(st.missed_replies.values()))
                             for ch, st in self.bus.stats.items()}

    def bus_report(self) -> dict[str, dict]:
        """Per bus, keyed by channel: the cycles' timing since :meth:`mark_bus_stats`
        (:meth:`drivers.bus_stats.CycleStats.timing`: period p50/p99/max, missed cycles,
        latency p50/p99), the replies missed, stale (queued before a cycle) and early (an
        earlier cycle's, :mod:`drivers.frame_io`) meanwhile, and ``load``: the control loop's
        share of the wire (:func:`drivers.can_timing.bus_load`, worst-case stuffing; a rig
        that measures its wire replaces it)."""
        from drivers.can_timing import bus_load
        marks = getattr(self, "_stats_marks", {})
        out = {}
        for m in self.bus.members:
            b, reply = m.config.bus, max(d.reply_length or 6 for d in m.drives)
            st = m.stats
            mark, early, stale, missed = marks.get(m.channel, (None, 0, 0, 0))
            out[m.channel] = {**st.timing(mark),
                              "missed_replies": sum(st.missed_replies.values()) - missed,
                              "stale_frames": st.frames.stale - stale,
                              "early_replies": st.frames.early - early,
                              "load": bus_load(len(m.drives), 1.0 / b.period_s,
                                               float(b.bitrate or 1e6), 8, reply, "worst"),
                              "load_source": "computed"}
            if not self.realtime:        # wall-clock periods of a lock-step run: no deadlines
                out[m.channel]["missed_cycles"] = None
        return out

    def wrench(self) -> np.ndarray:
        s = self.ft.latest()
        return np.zeros(6) if s is None else np.asarray(s.wrench, float)

    def disarm(self) -> None:
        if self.armed:
            self.bus.disarm()
            self.event("disarm", "drives disarmed")

    def estop(self, reason: str) -> None:
        self.bus.estop(reason)

    def close(self) -> None:
        for closer in (self.ft.stop, self.bus.close):
            try:
                closer()
            except Exception:            # closing must not mask the error that brought us here
                pass
        self._loud_interpreter()

    # -- the procedure's questions and the block ---------------------------------------------
    def confirm(self, question: str, ask: Callable[[str], str]) -> bool:
        """May the next motion go ahead?  (The operator's answer on the arm.)"""
        raise NotImplementedError

    def perturb(self, randomization, rng: np.random.Generator, mu_s: float, mass: float):
        """Apply a repetition's seeded variation (``lab.protocol.config.Randomization``) and
        return the :class:`lab.protocol.config.Perturbation` it ran with, or None where nothing
        can be varied."""
        return None

    def rest_check(self, rest_speed: float, rest_time: float) -> Callable[[], bool] | None:
        """A predicate true once the block is at rest (for :func:`lab.control.tracking.track`), or
        None where the rig cannot see the block (the plan's horizon is then the end)."""
        return None

    def place_block(self, centre, yaw, ask: Callable[[str], str]) -> None:
        raise NotImplementedError

    def remove_block(self, ask: Callable[[str], str]) -> None:
        raise NotImplementedError

    def block_pose(self) -> np.ndarray | None:
        """(x, y, θ) of the block as far as the rig knows it now, None if it is not placed."""
        raise NotImplementedError

    def block_final_pose(self, ask: Callable[[str], str]) -> np.ndarray:
        raise NotImplementedError


class WorldBlock:
    """The block handled by a simulated world (``self.world``: the :class:`lab.sim.world.World`
    here, or the emulated rig's world in its own process, over the control socket), shared by
    :class:`SimRig` and :class:`lab.rig.emulated.EmulatedRig`; ``self.sim`` is the protocol's
    ``sim`` section."""

    def _log_block(self, t_ns: int, pose) -> None:
        x, y, yaw = pose
        self.recorder.log("/block/pose", {"timestamp": stamp(t_ns), "x": float(x),
                                          "y": float(y), "yaw": float(yaw)}, t_ns)

    def confirm(self, question: str, ask=None) -> bool:
        return True                       # nobody to ask: the simulated procedure runs through

    def perturb(self, randomization, rng, mu_s, mass):
        p = randomization.sample(rng, self.sim.block_mu(mu_s), mass)
        self.world.set_block_properties(mu=p.mu_s, mass=p.mass)
        return p

    def place_block(self, centre, yaw, ask=None) -> None:
        self.world.place_block(centre, yaw)
        self.event("block_placed", f"block at ({centre[0]:.4f}, {centre[1]:.4f}) m, "
                                   f"yaw {yaw:.4f} rad")

    def remove_block(self, ask=None) -> None:
        self.world.remove_block()

    def block_pose(self) -> np.ndarray | None:
        return self.world.block_pose()          # ground truth (off the table when removed)

    def block_final_pose(self, ask=None) -> np.ndarray:
        """Ground truth (the runner has waited until the block is at rest)."""
        return self.world.block_pose()


class SimRig(WorldBlock, Rig):
    """pybullet world behind emulated devices, stepped in lock-step with a simulated clock."""

    kind = "sim"
    sensor_thread = False     # lock-step: each sample is received in the loop's thread

    def __init__(self, robot_cfg: RobotConfig, robot_model: RobotModel, block, rig: RigConfig,
                 sim, rate_hz: float, seed: int = 0, gui: bool = False, reality=None):
        from drivers.ati_emulator import AtiEmulator
        from drivers.emulators import EmulatedRig
        from drivers.loopback_bus import loopback_pair
        from lab.sim.world import World

        from lab.sim import reality as R
        self.sim = sim
        # the world as it is (lab.sim.reality; NOMINAL: the planner's model)
        self.reality = R.NOMINAL if reality is None else reality
        self.world = World(robot_cfg, block, physics_dt=1.0 / sim.physics_rate_hz,
                           control_dt=1.0 / rate_hz, tool_friction=sim.tool_friction,
                           solver_iterations=sim.solver_iterations, block_model=sim.block_model,
                           gui=gui, tau_max=robot_model.tau_max, reality=self.reality)
        # the drives between the emulators and the world (drivers.real_drives)
        self.plant = R.drives_plant(self.world, self.reality)
        clock = self._sim_clock = SimClock(rate_hz)
        cfgs = bus_config(robot_model, rig, rate_hz, "loopback")
        # one in-process link per channel, no copies; one world steps once per cycle for all
        self._links = [loopback_pair(c.bus.channel) for c in cfgs]
        self.emulated = EmulatedRig.from_configs(self.plant, cfgs, [d for _, d in self._links],
                                                 robot_model.joint_names, clock=clock)
        bus = DriveGroup(cfgs, [h for h, _ in self._links], joint_names=robot_model.joint_names,
                         on_sent=self.emulated.on_sent, time_ns=clock.now_ns)
        for emu in self.emulated.emulators:
            emu.set_latency(R.command_latency(self.reality))
        self.ati = AtiEmulator(self._tool_wrench, noise_std=ft_noise(sim), seed=seed)
        ft = NetFT(self.ati.address[0], self.ati.address[1], time_ns=clock.now_ns)
        super().__init__(bus, ft, clock, robot_model.joint_names)

    def _tool_wrench(self) -> np.ndarray:
        """What the sensor on the tool feels: the contact force (normal) on the tool, as the
        reality's sensor reads it (bias, scale, drift since the rig's clock started)."""
        from lab.sim.reality import measured_wrench
        wrench = np.zeros(6)
        wrench[:3] = self.world.contact_force_on_tool()
        return measured_wrench(wrench, self.reality, self._sim_clock.now_ns() * 1e-9)

    def _sensor_streaming(self) -> None:
        self.ati.wait_streaming()

    def _sensor_biased(self) -> None:
        from drivers.ati_netft import CMD_SET_BIAS
        self.ati.wait_for_command(CMD_SET_BIAS, 1)

    def _after_cycle(self) -> None:
        # lock-step F/T: one sample per period, waited for by count (no clock, no sleep)
        self._ft_count += self.ati.emit(1)
        if not self.ft.wait_for_samples(self._ft_count, timeout=2.0):
            raise RuntimeError("the emulated F/T sensor stopped answering")

    def rest_check(self, rest_speed, rest_time):
        from lab.control.tracking import settled
        return settled(self.world.block_speed, rest_speed, rest_time, 1e9 / self.clock.period_ns)

    def close(self) -> None:
        super().close()
        ends = [end for link in self._links for end in link]
        for closer in (self.ati.close, self.emulated.close, *(end.shutdown for end in ends),
                       self.world.close):
            try:
                closer()
            except Exception:
                pass


class HardwareRig(Rig):
    """SocketCAN drives, the Net F/T on the network, the operator for the block."""

    kind = "hardware"
    realtime = True

    def __init__(self, robot_model: RobotModel, rig: RigConfig, rate_hz: float):
        cfgs = bus_config(robot_model, rig, rate_hz, rig.can_interface)
        clock = RealTimeClock(rate_hz)
        bus = DriveGroup(cfgs, joint_names=robot_model.joint_names, time_ns=clock.now_ns)
        self._live(bus, ft_client(rig, rig.ft_address, time_ns=clock.now_ns), clock,
                   robot_model, rig)

    def _live(self, bus: DriveGroup, ft: NetFT, clock, robot_model: RobotModel,
              rig: RigConfig) -> None:
        """The host side of a live rig on these devices (also the emulated rig's)."""
        Rig.__init__(self, bus, ft, clock, robot_model.joint_names)
        self.ft_max_age_s = rig.ft_max_age_s
        self._placed: np.ndarray | None = None
        self._ft_mark = (0, 0)
        self.ft_age_max_s = 0.0          # the newest sample's age, its largest since the mark
        self.cpu_share = ShareMeter()    # the loop's CPU per second, its largest since the mark

    def cycle(self, cmd: DriveCommand):
        out = super().cycle(cmd)
        self.cpu_share.tick()
        age = check_sample_age(self.ft, self.ft_max_age_s, self._ft_stale)
        if age is not None and age > self.ft_age_max_s:
            self.ft_age_max_s = age
        return out

    def _ft_stale(self, fault) -> None:
        self.ft_age_max_s = max(self.ft_age_max_s, self.ft.age_s() or 0.0)
        self.bus.trip(fault)

    def mark_bus_stats(self) -> None:
        super().mark_bus_stats()
        self._ft_mark = (self.ft.stats.samples, self.ft.lost)
        self.ft_age_max_s = 0.0
        self.cpu_share.reset()

    def bus_report(self) -> dict:
        """With the loop's largest share of its CPU in a second since the mark and the kernel's
        limit for real-time threads (drivers.realtime), on each bus: one loop serves them all."""
        out = super().bus_report()
        share, limit = self.cpu_share.peak(), rt_share_limit()
        for b in out.values():
            b.update(host_cpu_share_max=share, rt_share_limit=limit)
        return out

    def ft_report(self) -> dict:
        samples, lost = self.ft.stats.samples - self._ft_mark[0], self.ft.lost - self._ft_mark[1]
        return {"samples": samples, "lost": lost,
                "lost_fraction": lost / (samples + lost) if samples + lost else 0.0,
                "age_max_s": self.ft_age_max_s, "max_age_s": self.ft_max_age_s}

    def _log_ft_link(self) -> None:
        r = self.ft_report()
        self.event("ft_link", f"F/T: {r['samples']} samples, {r['lost']} lost "
                              f"({r['lost_fraction']:.1%}), newest-sample age up to "
                              f"{r['age_max_s'] * 1e3:.1f} ms")

    def confirm(self, question: str, ask) -> bool:
        return ask(question + " [y/N] ").strip().lower() in ("y", "yes")

    def place_block(self, centre, yaw, ask) -> None:
        ask(f"Place the block against the tool: centre ({centre[0]:.3f}, {centre[1]:.3f}) m, "
            f"yaw {yaw:.3f} rad. Press Enter when it is in place")
        self._placed = np.array([centre[0], centre[1], yaw], float)

    def remove_block(self, ask) -> None:
        ask("Remove the block from the table (time-scaling runs are without it). Press Enter")
        self._placed = None

    def block_pose(self) -> np.ndarray | None:
        """Where the block was placed (no sensor sees it move)."""
        return self._placed

    def block_final_pose(self, ask) -> np.ndarray:
        while True:
            text = ask("Measured final block centre 'x y' in {I} [m]: ")
            try:
                x, y = (float(v) for v in text.replace(",", " ").split())
                return np.array([x, y, np.nan])
            except ValueError:
                print(f"  '{text}': type two numbers, e.g. 0.01 -1.22", file=sys.stderr)
