"""Emulated hosts on one machine: Linux network namespaces joined by a bridge, for multi-host runs.

ROS-free. :class:`HostNetwork` creates one network namespace per host, each with its own loopback,
one interface ``eth0`` with its own address on a private /24, and a multicast route, all plugged
into a bridge that lives in a namespace of its own (the machine's own network is not touched). A
process is placed on a host by prefixing its command line with ``ip netns exec <namespace>``
(:meth:`HostNetwork.wrap`), which is how the launcher places nodes (``--place NODE=HOST``). DDS
discovery then works across the hosts as on a lab network: multicast (Fast DDS' default simple
discovery, ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET``) or unicast initial peers
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` plus ``ROS_STATIC_PEERS``: :meth:`HostNetwork.discovery_env`).

Needs root (``CAP_NET_ADMIN``) and ``ip`` (iproute2); :func:`unavailable` says why not, for a test to
skip with. Link delay cannot be emulated here (this kernel has no ``netem`` qdisc); between hosts the
links are as fast as veth pairs.

Example::

    with HostNetwork(["h0", "h1", "h2"]) as net:
        subprocess.run(net.wrap("h1", ["python", "-m", "consensus_agent.agent_node", ...]), env=...)
"""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass

from .errors import LaunchError

__all__ = ["Host", "HostNetwork", "unavailable", "DISCOVERY_MODES"]

#: how nodes find each other across hosts (see :meth:`HostNetwork.discovery_env`)
DISCOVERY_MODES = ("multicast", "static_peers")


@dataclass(frozen=True)
class Host:
    """One emulated host: its name, its network namespace and its address on the bridge."""

    name: str
    netns: str
    address: str


def _ip(*args: str, netns: str | None = None, check: bool = True) -> subprocess.CompletedProcess:
    cmd = ["ip", *(["-n", netns] if netns else []), *args]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=30)
    if check and out.returncode != 0:
        raise LaunchError(f"{' '.join(cmd)}: {out.stderr.strip() or f'exit {out.returncode}'}")
    return out


def unavailable() -> str | None:
    """Why network namespaces cannot be made here (None when they can): not root, no ``ip``, or the
    kernel refuses (e.g. in a container without CAP_NET_ADMIN)."""
    if shutil.which("ip") is None:
        return "the 'ip' command (iproute2) is not installed"
    if os.geteuid() != 0:
        return "creating network namespaces needs root (CAP_NET_ADMIN)"
    probe = f"cns-probe-{os.getpid()}"
    out = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True, timeout=30)
    if out.returncode != 0:
        return f"'ip netns add' failed: {out.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True, text=True, timeout=30)
    return None


class HostNetwork:
    """Network namespaces ("hosts") on one bridged /24; a context manager that removes them all.

    Parameters
    ----------
    names
        Host names (letters, digits, ``_``; unique). Host k gets address ``<subnet>.<k + 1>``.
    subnet
        The first three octets of the private /24 (default ``10.231.<pid % 250>``, so concurrent
        networks of different processes do not share a subnet).
    tag
        Prefix of the namespace and interface names (default ``c<pid>``): unique per process.
    multicast
        False: the hosts' interfaces carry no multicast (no route, ``multicast off``), like a network
        that drops it; discovery then needs unicast peers (``discovery_env("static_peers")``).
    """

    def __init__(self, names: Sequence[str], *, subnet: str | None = None, tag: str | None = None,
                 multicast: bool = True) -> None:
        names = list(names)
        if not names or len(set(names)) != len(names) or not all(n.replace("_", "").isalnum() for n in names):
            raise LaunchError(f"expected unique host names of letters, digits and '_', found {names}")
        if len(names) > 200:
            raise LaunchError(f"expected at most 200 hosts on one /24, found {len(names)}")
        self.tag = tag or f"c{os.getpid() % 100000}"
        self.subnet = subnet or f"10.231.{os.getpid() % 250}"
        self.switch = f"{self.tag}-sw"
        self.hosts = {n: Host(n, f"{self.tag}-{n}", f"{self.subnet}.{k + 1}") for k, n in enumerate(names)}
        self.multicast = bool(multicast)
        self._made: list[str] = []

    # ------------------------------------------------------------------ lifecycle
    def create(self) -> HostNetwork:
        """Make the namespaces, the bridge and the links (undone on failure)."""
        try:
            self._netns_add(self.switch)
            _ip("link", "add", "br0", "type", "bridge", netns=self.switch)
            _ip("link", "set", "br0", "up", netns=self.switch)
            _ip("link", "set", "lo", "up", netns=self.switch)
            for k, host in enumerate(self.hosts.values()):
                self._netns_add(host.netns)
                port = f"p{k}"
                # a veth pair: eth0 in the host, its peer in the switch namespace, plugged into br0
                _ip("link", "add", "eth0", "netns", host.netns, "type", "veth", "peer", "name", port,
                    "netns", self.switch)
                _ip("link", "set", port, "master", "br0", netns=self.switch)
                _ip("link", "set", port, "up", netns=self.switch)
                _ip("link", "set", "lo", "up", netns=host.netns)
                _ip("addr", "add", f"{host.address}/24", "dev", "eth0", netns=host.netns)
                _ip("link", "set", "eth0", "up", "multicast", "on" if self.multicast else "off", netns=host.netns)
                if self.multicast:
                    _ip("route", "add", "224.0.0.0/4", "dev", "eth0", netns=host.netns)
        except BaseException:
            self.destroy()
            raise
        return self

    def _netns_add(self, name: str) -> None:
        out = subprocess.run(["ip", "netns", "add", name], capture_output=True, text=True, timeout=30)
        if out.returncode != 0:
            raise LaunchError(f"ip netns add {name}: {out.stderr.strip()}")
        self._made.append(name)

    def destroy(self) -> None:
        """Remove every namespace this object made (their interfaces go with them). Idempotent."""
        for name in reversed(self._made):
            subprocess.run(["ip", "netns", "del", name], capture_output=True, text=True, timeout=30)
        self._made = []

    def __enter__(self) -> HostNetwork:
        return self.create()

    def __exit__(self, *exc: object) -> None:
        self.destroy()

    # ------------------------------------------------------------------ use
    def host(self, name: str) -> Host:
        try:
            return self.hosts[name]
        except KeyError:
            raise LaunchError(f"no host named {name!r}; hosts are {list(self.hosts)}") from None

    def wrap(self, host: str, argv: Sequence[str]) -> list[str]:
        """``argv`` run on ``host``: ``ip netns exec <its namespace> argv...``."""
        return ["ip", "netns", "exec", self.host(host).netns, *argv]

    def discovery_env(self, mode: str = "multicast") -> dict[str, str]:
        """Environment for DDS discovery across the hosts.

        ``multicast``: Fast DDS' default simple discovery on the subnet (``ROS_AUTOMATIC_DISCOVERY_RANGE=
        SUBNET``); ``static_peers``: multicast discovery confined to each host, every host's address a
        unicast initial peer (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, ``ROS_STATIC_PEERS=a;b;...``:
        Jazzy's way; measured here, ``OFF`` with static peers discovers nothing), for networks that
        drop multicast. Both with ``FASTDDS_BUILTIN_TRANSPORTS=UDPv4`` (no shared memory: the hosts
        would otherwise find each other through /dev/shm, which they share here but not on real hosts).
        """
        if mode not in DISCOVERY_MODES:
            raise LaunchError(f"expected a discovery mode in {list(DISCOVERY_MODES)}, found {mode!r}")
        env = {"FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}
        if mode == "multicast":
            env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
        else:
            env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
            env["ROS_STATIC_PEERS"] = ";".join(h.address for h in self.hosts.values())
        return env
