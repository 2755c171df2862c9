"""The emulated rig (``rig.kind: emulated``): the hardware rig's host side, unchanged, against
the pybullet world in another process over real transports, in wall-clock time.

The other process is :mod:`drivers.slcan_adapter` with the protocol's world as its plant
(:mod:`lab.rig.emulated_world`) and a Net F/T emulator fed by the world's contact force on the
tool, one sample per physics step (:mod:`drivers.ft_side`).  Each CAN channel of ``rig.buses``
(:func:`lab.protocol.config.bus_groups`) is one pty of the process, its wire at the channel's
bitrate, its drives on it; the host opens each pty with python-can's ``slcan`` interface
(:class:`drivers.slcan_rig.ChunkedSlcanBus`) and runs the same
:class:`drivers.drive_group.DriveGroup`, :class:`drivers.ati_netft.NetFT` client and
:class:`lab.control.clock.RealTimeClock` as :class:`lab.rig.rig.HardwareRig` (its code: the
stale-F/T check, the cycle), and nothing waits for the controller: the world moves on at the
physics rate whether or not a command came.

The process runs in a network namespace of its own (:func:`drivers.netns.open_netns`, as root),
its Net F/T bound on the namespace's end of a veth pair, the client in the root namespace
sending to it, as the real sensor sits behind its Ethernet port; without root (or with
``LAB_NETNS=off``) it is loopback, said once.  The namespace is deleted when the rig closes
(also after a failed start); one left by a killed host goes at the next open
(:func:`drivers.netns.cleanup_stale`).

The block questions (place, perturb, rest, pose) are answered by the other process over its
control socket (:class:`RemoteWorld`); the at-rest watch runs there at every physics step.
:meth:`EmulatedRig.close` stops the process (SIGTERM, its exit statistics); the process also
ends when this one dies (the control socket closes; PR_SET_PDEATHSIG).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from drivers.drive_bus import BusState
from drivers.drive_config import DriveBusConfig
from drivers.drive_group import DriveGroup
from drivers.faults import WatchdogFault
from drivers.netns import RigNetns, open_netns
from drivers.realtime import timer_slack
from drivers.slcan_drives import AdapterConfig, AdapterDrive
from drivers.slcan_rig import (AdapterProcess, open_host_bus,
                               start_adapter_process)
from lab.control.clock import RealTimeClock
from lab.rig.buses import bus_config
from lab.rig.rig import SAMPLE_EVERY, HardwareRig, WorldBlock, ft_client, ft_noise

WORLD_FACTORY = "lab.rig.emulated_world:make_world"
REST_POLL_EVERY = 10      # control cycles between two questions "at rest yet?" to the process
ARM_TRIES = 10          # enter-motor-mode transactions before arming gives up (a loaded machine)


class RemoteWorld:
    """The world in the emulator process, as far as the block procedure asks it."""

    def __init__(self, adapter: AdapterProcess):
        self.adapter = adapter

    def place_block(self, centre, yaw) -> None:
        self.adapter.plant("place_block", centre=[float(c) for c in centre], yaw=float(yaw))

    def remove_block(self) -> None:
        self.adapter.plant("remove_block")

    def set_block_properties(self, mu=None, mass=None) -> None:
        self.adapter.plant("set_block_properties", mu=mu, mass=mass)

    def block_pose(self) -> np.ndarray:
        return np.asarray(self.adapter.plant("block_pose"), float)

    def block_speed(self) -> float:
        return float(self.adapter.plant("block_speed"))

    def contact_force_on_tool(self) -> np.ndarray:
        return np.asarray(self.adapter.plant("contact_force"), float)

    def state(self) -> dict:
        return self.adapter.plant("state")


class RemoteRest:
    """:func:`lab.control.tracking.track`'s ``until``: the first call starts the process' rest
    watch (as :class:`lab.control.tracking.settled` starts counting then), later calls ask it
    every ``every`` calls; ``done`` once it said so."""

    def __init__(self, adapter: AdapterProcess, rest_speed: float, rest_time: float,
                 every: int = REST_POLL_EVERY):
        self.adapter, self.every = adapter, max(1, int(every))
        self.rest_speed, self.rest_time = float(rest_speed), float(rest_time)
        self.calls, self.done = 0, False
        self._asked: int | None = None       # the posted question's id, not answered yet

    def __call__(self) -> bool:
        if self.calls == 0:
            self.adapter.plant("watch_rest", rest_speed=self.rest_speed, rest_time=self.rest_time)
        elif not self.done and self.calls % self.every == 0:
            # posted, its answer taken a poll later: the loop never waits on the process (a
            # stopped one is the drive bus' watchdog's to catch)
            if self._asked is not None:
                a = self.adapter.answer(self._asked, "plant")
                if a is not None:
                    self.done, self._asked = bool(a["result"]["done"]), None
            if self._asked is None and not self.done:
                self._asked = self.adapter.post("plant", method="rest", args={})
        self.calls += 1
        return self.done


def adapter_config(proto, robot_model, task, cfgs: tuple[DriveBusConfig, ...], *,
                   ft_host: str = "127.0.0.1", ft_port: int = 0,
                   realtime_priority: int | None = None,
                   ft_options: dict | None = None, cpu: int | None = None) -> AdapterConfig:
    """What the emulator process emulates for ``proto``: the rig's drives, bus ``i`` of the
    process being ``cfgs[i]`` (:func:`lab.rig.buses.bus_config`: its drives, their reply
    length, its bitrate), each drive acting on its joint of the world; the world at the physics
    rate; the sensor with the protocol's noise and the rig's calibration (``ft_options``:
    further :class:`drivers.ati_emulator.AtiEmulator` arguments, e.g. a lossy link)."""
    from lab.sim.objects.block import BlockSpec
    rig, sim = proto.rig, proto.sim
    joint = {n: j for j, n in enumerate(robot_model.joint_names)}
    drives = tuple(AdapterDrive(d.can_id, d.model, d.reply_length or 6, joint_index=joint[d.name],
                                bus=b)
                   for b, cfg in enumerate(cfgs) for d in cfg.drives)
    world = {"protocol": proto.to_dict(), "block": dataclasses.asdict(BlockSpec.from_task(task)),
             "tau_max": np.asarray(robot_model.tau_max, float).tolist(),
             "source": str(proto.path or proto.name)}
    ft = {"host": ft_host, "port": int(ft_port), "noise_std": ft_noise(sim).tolist(),
          "seed": int(proto.seed), "counts_per_force": rig.ft_counts_per_force,
          "counts_per_torque": rig.ft_counts_per_torque, "options": dict(ft_options or {})}
    return AdapterConfig(drives=drives, bitrate=float(cfgs[0].bus.bitrate or 1e6),
                         bus_bitrates=tuple(float(c.bus.bitrate or 1e6) for c in cfgs),
                         host_id=cfgs[0].bus.host_id or 0,
                         physics_dt_s=1.0 / sim.physics_rate_hz, plant=WORLD_FACTORY,
                         plant_kwargs=world, ft=ft, realtime_priority=realtime_priority,
                         cpu=cpu)


def _with_reply_length(cfgs, reply_length: int | None):
    if reply_length is None:
        return cfgs
    return tuple(dataclasses.replace(c, drives=tuple(
        dataclasses.replace(d, reply_length=reply_length) for d in c.drives)) for c in cfgs)


def _emulator_cpu(priority) -> int | None:
    """Under SCHED_FIFO on a machine with two or more CPUs, the emulator's own (the last): alone
    there it stays below the kernel's real-time share of a CPU (95 %: above it every real-time
    task is throttled for the rest of the second — "sched: RT throttling activated" in dmesg
    here, tens of ms of silent drives).  The host is not pinned: its F/T reader thread must be
    able to run beside a busy control loop (pinned with it, the sensor went 100 ms stale).
    None: anywhere."""
    import os
    if not priority or not hasattr(os, "sched_getaffinity"):
        return None
    cpus = sorted(os.sched_getaffinity(0))
    return cpus[-1] if len(cpus) >= 2 else None


class _Scheduling:
    """SCHED_FIFO for this thread while the rig is open (threads started meanwhile inherit it:
    the F/T reader), the policy before restored at close."""

    def __init__(self, priority: int):
        import os
        self.before = None
        if priority and hasattr(os, "sched_getscheduler"):
            before = (os.sched_getscheduler(0), os.sched_getparam(0))
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
                self.before = before
            except OSError:
                pass
        # 1 ns timer slack while real-time: the short sleeps (the clock's, the slcan bus'
        # hand-off after a write) end when asked, not up to 50 µs later
        self.slack_before = timer_slack(1) if self.before is not None else None

    def restore(self) -> None:
        import os
        if self.before is not None:
            os.sched_setscheduler(0, self.before[0], self.before[1])
            self.before = None
        if self.slack_before is not None:
            timer_slack(self.slack_before)
            self.slack_before = None


class EmulatedRig(WorldBlock, HardwareRig):
    """:class:`HardwareRig`'s host side on the emulator process (see module doc).

    :param reply_length: the emulated drives' replies, 6 or 8 bytes (8: temperature and error
        code, which the bus checks); None: each channel's ``reply_bytes``.
    :param netns: the link to the F/T (a :class:`drivers.netns.RigNetns`, closed with the
        rig); None: :func:`drivers.netns.open_netns` (loopback without root).
    :param prefix: command before the emulator's interpreter, after the namespace's.
    :param realtime_priority: SCHED_FIFO priority of the emulator process and of this
        thread while the rig is open (default ``rig.realtime_priority``; 0: normal).
    :param ft_options: further arguments of the emulated sensor (e.g. ``loss``, ``delay_s``).
    """

    kind = "emulated"

    def __init__(self, proto, robot_model, task, *, netns: RigNetns | None = None,
                 prefix: tuple[str, ...] = (), realtime_priority: int | None = None,
                 start_timeout_s: float = 60.0, reply_length: int | None = None,
                 ft_options: dict | None = None):
        rate_hz = proto.controller.rate_hz
        self.sim = proto.sim
        self._hosts: list = []
        self.adapter = None
        self.netns = open_netns() if netns is None else netns
        try:
            # the heap frozen before the world starts: unarmed, the arm falls from its start
            # pose until the drives hold it, and arming's full collection of a big process (a
            # test session's) let it reach 17-21 rad/s first (an out-of-range fault)
            self._quiet_interpreter()
            prio = proto.rig.realtime_priority if realtime_priority is None else realtime_priority
            cfgs = _with_reply_length(bus_config(robot_model, proto.rig, rate_hz, "slcan"),
                                      reply_length)
            acfg = adapter_config(proto, robot_model, task, cfgs, ft_host=self.netns.rig_ip,
                                  realtime_priority=prio or None, ft_options=ft_options,
                                  cpu=_emulator_cpu(prio))
            self.adapter = start_adapter_process(
                acfg, prefix=(*self.netns.exec_prefix(), *prefix), timeout=start_timeout_s)
            # channel i of the protocol is the process' pty i, at that channel's bitrate
            for cfg, path in zip(cfgs, self.adapter.slave_paths):
                self._hosts.append(open_host_bus(path, int(cfg.bus.bitrate or 1e6),
                                                 chunked=True))
            clock = RealTimeClock(rate_hz)
            bus = DriveGroup(cfgs, self._hosts, joint_names=robot_model.joint_names,
                             time_ns=clock.now_ns)
            host, port = self.adapter.ft_address
            ft = ft_client(proto.rig, host, port, time_ns=clock.now_ns)
            self._live(bus, ft, clock, robot_model, proto.rig)
            self.world = RemoteWorld(self.adapter)
            #: channel -> the process' pty carrying it
            self.ptys = dict(zip(bus.channels, self.adapter.slave_paths))
            self._scheduling = _Scheduling(prio)
            self._period_s = 1.0 / rate_hz
            self._pose = np.full(3, np.nan)
            self._pose_asked: int | None = None
        except BaseException:
            self._stop_process()
            self._loud_interpreter()
            raise

    def set_ft_link(self, loss: float | None = None, delay_s: float | None = None,
                    jitter_s: float | None = None) -> dict:
        """Impair the emulated sensor's link while the rig runs (None keeps a value)."""
        out = self.adapter.ft("set_link", loss=loss, delay_s=delay_s, jitter_s=jitter_s)
        self.event("ft_link", f"F/T link: loss {out['loss']:g}, delay {out['delay_s']:g} s, "
                              f"jitter {out['jitter_s']:g} s", level="warning")
        return out

    def ft_link_stats(self) -> dict:
        """The sensor's counters (sent, dropped, delayed, pending) and the client's (lost)."""
        out = dict(self.adapter.ft("stats"))
        out["client_lost"] = self.ft.lost
        out["client_samples"] = self.ft.stats.samples
        return out

    def start_reading(self) -> None:
        super().start_reading()
        # the first transactions on a fresh pty can miss their deadline: the arm starts from
        # where the drives say it is (and a bring-up reads them), so ask until all answered
        # (each drive once: at 1 kHz on a loaded machine one read rarely has all five)
        silent = set(self.joint_names)
        for _ in range(50):
            silent &= set(self.bus.read_states().missing)
            if not silent:
                return
        raise RuntimeError(f"the emulated drives {sorted(silent)} did not answer 50 reads")

    def arm(self) -> None:
        """Enter motor mode; on a shared machine a reply to enter-motor-mode can miss its
        deadline: that arming (no motion commanded yet; the bus has put every drive back in
        the safe state) is tried again, ARM_TRIES times in all, each retry an event."""
        for attempt in range(ARM_TRIES):
            try:
                return super().arm()
            except WatchdogFault as exc:
                if attempt == ARM_TRIES - 1 or self.bus.state is not BusState.FAULTED:
                    raise
                self.event("arm_retry", f"arming again after: {exc}", level="warning")
                self.bus.reset_fault()

    def rest_check(self, rest_speed, rest_time):
        return RemoteRest(self.adapter, rest_speed, rest_time)

    def cycle(self, cmd):
        # the block's pose for the next cycle's sample is asked now and answered meanwhile:
        # the loop never waits on the control socket (a stopped emulator is the drive bus'
        # watchdog's to catch)
        if (self.recorder is not None and self._pose_asked is None
                and (self._cycles + 1) % SAMPLE_EVERY == 0):
            self._pose_asked = self.adapter.post("plant", method="block_pose", args={})
        return super().cycle(cmd)

    def _sample_pose(self):
        """The pose asked a cycle ago, if answered (else the last one)."""
        if self._pose_asked is not None:
            a = self.adapter.answer(self._pose_asked, "plant")
            if a is not None:
                self._pose, self._pose_asked = np.asarray(a["result"], float), None
        return self._pose

    # -- the buses' timing ---------------------------------------------------------------
    def mark_bus_stats(self) -> None:
        super().mark_bus_stats()
        self.adapter.reset_stats()

    def bus_report(self) -> dict:
        """Per bus (keyed by channel): period [ms] p50/p99/max, missed cycles, latency [ms]
        p50/p99, the wire's load (busy fraction) and the emulator loop's largest share of its
        CPU in a second (as the host loop's, ``host_cpu_share_max``) since :meth:`mark_bus_stats`."""
        out = super().bus_report()
        try:
            stats = self.adapter.stats()
        except Exception:  # noqa: BLE001 - the process is gone (a fault): timing only
            return out
        for channel, bus in zip(self.bus.channels, stats["buses"]):
            wire = bus["wire"]
            out.setdefault(channel, {}).update(load=wire["busy_fraction"], load_source="wire",
                                              frames=wire["frames"], bitrate=wire["bitrate"],
                                              emulator_cpu_share_max=stats["cpu_share_max"])
        return out

    # -- lifetime ------------------------------------------------------------------------
    def close(self) -> None:
        try:
            super().close()
        finally:
            self._stop_process()
            sched = getattr(self, "_scheduling", None)
            if sched is not None:
                sched.restore()

    def _stop_process(self) -> None:
        """The host ports, the process (its exit statistics), then the namespace (it lives on
        while a process is inside)."""
        closers = [h.shutdown for h in self._hosts]
        if self.adapter is not None:
            closers.append(self.adapter.close)
        closers.append(self.netns.close)
        for closer in closers:
            try:
                closer()
            except Exception:  # noqa: BLE001 - closing must not mask what brought us here
                pass
        self._hosts = []
