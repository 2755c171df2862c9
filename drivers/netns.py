"""A network namespace joined to the host by a veth pair, so an emulated sensor runs behind
a network stack of its own (its own addresses, routes and sockets), as the real Net F/T
does behind its Ethernet port.

``with open_netns() as ns:`` start the emulator with ``ns.exec_prefix() + [command]``,
bound on ``ns.rig_ip``; the client talks to ``ns.rig_ip`` from the root namespace, where
``ns.host_ip`` is its end of the link.  Names are unique per use and process
(``ftns-<pid>-<k>``, interfaces ``fth<pid>n<k>`` / ``ftr<pid>n<k>``, at most 15
characters); each pair gets a free /30 in 10.213.0.0/16, chosen under a file lock so
concurrent processes do not collide.  Teardown deletes the host end (which deletes its
peer at once) and the namespace; it runs on close, on garbage collection and at exit, and
each open first removes the leftovers of our processes that have died.

Without root, without ``ip`` (iproute2), or if the kernel refuses a step, the result is
loopback: every address 127.0.0.1, ``exec_prefix()`` empty, ``reason`` saying why, and one
RuntimeWarning saying so -- never a traceback.  ``LAB_NETNS=off`` (or ``loopback=True``)
forces that.
"""

from __future__ import annotations

import fcntl
import ipaddress
import itertools
import os
import re
import shutil
import subprocess
import threading
import time
import warnings
import weakref
from dataclasses import dataclass, field

ENV = "LAB_NETNS"              # "off": loopback
LOOPBACK = "127.0.0.1"
SUBNET = ipaddress.ip_network("10.213.0.0/16")
LOCK_PATH = "/run/lock/ftns.lock"
_TIMEOUT_S = 10.0              # bound on every `ip` call
_NS_RE = re.compile(r"^ftns-(\d+)-(\d+)$")
_IF_RE = re.compile(r"^ft[hr](\d+)n(\d+)$")
_counter = itertools.count()


class NetnsError(RuntimeError):
    pass


@dataclass
class RigNetns:
    """The link: ``name`` (None on loopback), ``host_ip`` (the root namespace's end),
    ``rig_ip`` (the namespace's end: bind the emulator there), ``reason`` (None, or why
    this is loopback)."""

    name: str | None
    host_ip: str
    rig_ip: str
    host_if: str | None = None
    rig_if: str | None = None
    reason: str | None = None
    ip: str = "ip"
    _finalizer: object = field(default=None, repr=False, compare=False)

    @property
    def isolated(self) -> bool:
        return self.name is not None

    def exec_prefix(self) -> list[str]:
        """The command prefix that runs a program inside the namespace ([] on loopback)."""
        return [self.ip, "netns", "exec", self.name] if self.name else []

    def close(self) -> None:
        """Delete the veth pair and the namespace (idempotent).  Stop the processes
        inside first: the namespace lives on until they exit."""
        if self._finalizer is not None:
            self._finalizer()

    def __enter__(self) -> "RigNetns":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def loopback(reason: str) -> RigNetns:
    """The fallback, with its one warning."""
    warnings.warn(f"F/T link: no network namespace ({reason}); using loopback {LOOPBACK}: "
                  "the emulator shares the host's network stack", RuntimeWarning, stacklevel=3)
    return RigNetns(None, LOOPBACK, LOOPBACK, reason=reason)


def open_netns(*, loopback_only: bool = False, ip: str = "ip") -> RigNetns:
    """A fresh namespace and veth pair, or loopback (see the module doc) with the reason."""
    if loopback_only:
        return loopback("loopback was asked for")
    if os.environ.get(ENV, "").strip().lower() in ("off", "0", "no", "loopback"):
        return loopback(f"{ENV}={os.environ[ENV]}")
    if os.geteuid() != 0:
        return loopback(f"not root (uid {os.geteuid()}): creating a network namespace "
                        "needs CAP_NET_ADMIN")
    exe = shutil.which(ip)
    if exe is None:
        return loopback(f"no '{ip}' command (iproute2 is not installed)")
    try:
        with _lock():
            cleanup_stale(ip=exe)
            ns = _create(exe)
    except (NetnsError, OSError) as e:
        return loopback(str(e))
    ns._finalizer = weakref.finalize(ns, _teardown, exe, ns.name, ns.host_if)
    return ns


def ours(pid: int | None = None, ip: str = "ip") -> list[str]:
    """Our namespaces and interfaces present now (of ``pid``; None: of any process)."""
    names = _netns_names(ip) + _link_names(ip)
    out = []
    for n in names:
        m = _NS_RE.match(n) or _IF_RE.match(n)
        if m and (pid is None or int(m.group(1)) == pid):
            out.append(n)
    return out


def cleanup_stale(ip: str = "ip") -> list[str]:
    """Delete the namespaces and interfaces of ours whose process is gone; -> their names."""
    removed = []
    for name in sorted(_link_names(ip)):      # host ends (fth) first: each takes its peer
        m = _IF_RE.match(name)
        if m and not _alive(int(m.group(1))) and _run(ip, "link", "del", name, check=False):
            removed.append(name)
    for name in _netns_names(ip):
        m = _NS_RE.match(name)
        if m and not _alive(int(m.group(1))) and _run(ip, "netns", "del", name, check=False):
            removed.append(name)
    return removed


# ---------------------------------------------------------------- internals
def _create(ip: str) -> RigNetns:
    pid, k = os.getpid(), next(_counter)
    name, host_if, rig_if = f"ftns-{pid}-{k}", f"fth{pid}n{k}", f"ftr{pid}n{k}"
    if len(host_if) > 15:
        raise NetnsError(f"interface name {host_if!r} is longer than 15 characters")
    net = _free_subnet(ip)
    host_ip, rig_ip = (str(a) for a in itertools.islice(net.hosts(), 2))
    plen = net.prefixlen
    steps = [("netns", "add", name),
             ("link", "add", host_if, "type", "veth", "peer", "name", rig_if),
             ("link", "set", rig_if, "netns", name),
             ("addr", "add", f"{host_ip}/{plen}", "dev", host_if),
             ("link", "set", host_if, "up"),
             ("-n", name, "addr", "add", f"{rig_ip}/{plen}", "dev", rig_if),
             ("-n", name, "link", "set", rig_if, "up"),
             ("-n", name, "link", "set", "lo", "up")]
    try:
        for step in steps:
            _run(ip, *step)
    except NetnsError:
        _teardown(ip, name, host_if)
        raise
    return RigNetns(name, host_ip, rig_ip, host_if, rig_if, ip=ip)


def _teardown(ip: str, name: str, host_if: str) -> None:
    _run(ip, "link", "del", host_if, check=False)      # its peer goes with it, at once
    _run(ip, "netns", "del", name, check=False)


def _free_subnet(ip: str) -> ipaddress.IPv4Network:
    used = set()
    out = subprocess.run([ip, "-o", "-4", "addr", "show"], capture_output=True, text=True,
                         timeout=_TIMEOUT_S).stdout
    for m in re.finditer(r"inet (\d+\.\d+\.\d+\.\d+)/", out):
        a = ipaddress.ip_address(m.group(1))
        if a in SUBNET:
            used.add(ipaddress.ip_network(f"{a}/30", strict=False))
    for net in SUBNET.subnets(new_prefix=30):
        if net not in used:
            return net
    raise NetnsError(f"no free /30 left in {SUBNET}")


def _run(ip: str, *args: str, check: bool = True) -> bool:
    try:
        r = subprocess.run([ip, *args], capture_output=True, text=True, timeout=_TIMEOUT_S)
    except (OSError, subprocess.TimeoutExpired) as e:
        if check:
            raise NetnsError(f"'{ip} {' '.join(args)}' failed: {e}") from None
        return False
    if r.returncode and check:
        raise NetnsError(f"'{ip} {' '.join(args)}' failed: {r.stderr.strip() or r.returncode}")
    return r.returncode == 0


def _netns_names(ip: str) -> list[str]:
    try:
        out = subprocess.run([ip, "netns", "list"], capture_output=True, text=True,
                             timeout=_TIMEOUT_S).stdout
    except (OSError, subprocess.TimeoutExpired):
        return []
    return [line.split()[0] for line in out.splitlines() if line.strip()]


def _link_names(ip: str) -> list[str]:
    try:
        out = subprocess.run([ip, "-o", "link", "show"], capture_output=True, text=True,
                             timeout=_TIMEOUT_S).stdout
    except (OSError, subprocess.TimeoutExpired):
        return []
    return [m.group(1) for m in re.finditer(r"^\d+: ([^:@\s]+)", out, re.M)]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class _lock:
    """An exclusive lock across processes while a subnet is chosen and taken."""

    def __enter__(self):
        os.makedirs(os.path.dirname(LOCK_PATH), exist_ok=True)
        self._f = open(LOCK_PATH, "a")
        deadline = time.monotonic() + _TIMEOUT_S
        while True:
            try:
                fcntl.flock(self._f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                return self
            except BlockingIOError:
                if time.monotonic() > deadline:
                    self._f.close()
                    raise NetnsError(f"{LOCK_PATH} stayed locked for {_TIMEOUT_S:g} s")
                threading.Event().wait(0.01)   # another process is creating its pair

    def __exit__(self, *exc):
        fcntl.flock(self._f, fcntl.LOCK_UN)
        self._f.close()
