"""A rig of Linux network namespaces for the network fault tests (test support, not a test module).

Topology (one rig per test; names unique per run: ``gw-<pid>-<n>-net``, ``gw-<pid>-<n>-uav<k>``)::

    uav1 ns: eth0 10.231.1.2/24 ──veth── to-uav1 10.231.1.1/24 ┐
    uav2 ns: eth0 10.231.2.2/24 ──veth── to-uav2 10.231.2.1/24 ├ hub ns ("net", routes between UAVs,
    ...                                                        ┘ nftables faults on its forward hook)

Each UAV namespace routes only ``10.231.0.0/16`` (via the hub); the addresses exist only inside the
rig's namespaces, the root namespace gets no interface, address or route. Traffic between UAVs crosses
the hub's forward hook, where :meth:`NetnsRig.set_loss` (``numgen random mod 100 < P drop``) and
:meth:`NetnsRig.partition` (drop between groups) act; nft always runs inside the hub namespace
(``ip netns exec``), never in the root one. ``tc netem`` is not used: this kernel has no sch_netem.

The test process reaches into a namespace without running in it: :func:`socket_in_netns` creates a
socket from a short-lived thread that entered the namespace (``setns(2)`` acts on the calling thread
only; a socket belongs for good to the namespace it was created in), so relays
(tests.integration.delay_relay) can join a loopback port of the root namespace to an address inside
a UAV namespace. Deleting the rig (:meth:`NetnsRig.close`, context exit) removes every namespace it
made, also after a failure half way through creating them.
"""

from __future__ import annotations

import ctypes
import itertools
import os
import shutil
import socket
import subprocess
import threading
from collections.abc import Sequence
from pathlib import Path

DEPLOYED_SYSCTLS = Path(__file__).resolve().parents[2] / "systemd" / "60-groundwatch-tcp.conf"
SUBNET = "10.231"  # 10.231.<k>.0/24 per UAV k; only inside the rig's namespaces
MAX_UAVS = 16
NFT_TABLE = "gwfaults"
NFT_MISSING = "nft (nftables) not found: the network fault tests need it (apt-get install nftables)"
_CLONE_NEWNET = 0x40000000
_RUN_NETNS = Path("/run/netns")
_serial = itertools.count(1)


class RigError(RuntimeError):
    """A command setting up or changing the rig failed (the message holds the command and its stderr)."""


def deployed_sysctls(path: Path = DEPLOYED_SYSCTLS) -> list[tuple[str, str, bool]]:
    """``(key, value, optional)`` of a sysctl.d(5) file: ``#`` and ``;`` comments, ``key = value``, a
    leading ``-`` marks a key whose failure to set is ignored (a kernel without it)."""
    out = []
    for ln in path.read_text().splitlines():
        ln = ln.strip()
        if not ln or ln[0] in "#;":
            continue
        key, sep, value = ln.partition("=")
        if not sep:
            raise RigError(f"{path}: {ln!r} is not 'key = value'")
        key = key.strip()
        out.append((key.lstrip("-"), value.strip(), key.startswith("-")))
    return out


def require_tools() -> None:
    """AssertionError naming the package to install when ``ip`` or ``nft`` is missing (the tests fail,
    they do not skip)."""
    if shutil.which("nft") is None:
        raise AssertionError(NFT_MISSING)
    if shutil.which("ip") is None:
        raise AssertionError("ip (iproute2) not found: apt-get install iproute2")


def run(args: Sequence[str], stdin: str | None = None) -> str:
    """Run a command, return its stdout; RigError with the command and stderr when it fails."""
    r = subprocess.run(list(args), input=stdin, capture_output=True, text=True, timeout=30)
    if r.returncode != 0:
        raise RigError(f"{' '.join(args)} -> {r.returncode}: {r.stderr.strip()}")
    return r.stdout


def socket_in_netns(netns: str | None, kind: int = socket.SOCK_STREAM) -> socket.socket:
    """A new IPv4 socket (``kind`` SOCK_STREAM or SOCK_DGRAM) in network namespace ``netns`` (a name
    under /run/netns; None: this process's namespace). Bind and connect it from any thread."""
    if netns is None:
        return socket.socket(socket.AF_INET, kind)
    out: list[socket.socket | BaseException] = []

    def make() -> None:
        try:
            fd = os.open(_RUN_NETNS / netns, os.O_RDONLY)
            try:
                if ctypes.CDLL(None, use_errno=True).setns(fd, _CLONE_NEWNET) != 0:
                    err = ctypes.get_errno()
                    raise OSError(err, f"setns({netns}): {os.strerror(err)}")
            finally:
                os.close(fd)
            out.append(socket.socket(socket.AF_INET, kind))
        except BaseException as exc:  # handed to the caller's thread
            out.append(exc)

    t = threading.Thread(target=make, name=f"setns-{netns}")
    t.start()  # the thread ends here, its namespace with it; the socket stays where it was made
    t.join()
    if isinstance(out[0], BaseException):
        raise out[0]
    return out[0]


class NetnsRig:
    """``n_uavs`` UAV namespaces joined through a hub namespace (module doc); a context manager."""

    def __init__(self, n_uavs: int):
        if isinstance(n_uavs, bool) or not isinstance(n_uavs, int) or not 1 <= n_uavs <= MAX_UAVS:
            raise ValueError(f"n_uavs={n_uavs!r}: must be an integer in 1..{MAX_UAVS}")
        self.n_uavs = n_uavs
        self.prefix = f"gw-{os.getpid()}-{next(_serial)}"
        self.hub = f"{self.prefix}-net"
        self.uavs = [f"{self.prefix}-uav{k}" for k in range(1, n_uavs + 1)]
        self._made: list[str] = []
        self.loss_percent = 0
        self.cut: list[tuple[int, int]] = []

    # ------------------------------------------------------------------ names and addresses

    def netns(self, k: int) -> str:
        """The namespace of UAV ``k`` (1-based)."""
        self._check_uav(k)
        return self.uavs[k - 1]

    def uav_address(self, k: int) -> str:
        """UAV ``k``'s address, on its veth (``10.231.k.2``)."""
        self._check_uav(k)
        return f"{SUBNET}.{k}.2"

    def hub_address(self, k: int) -> str:
        """The hub's address on UAV ``k``'s link (``10.231.k.1``), reachable from UAV ``k``."""
        self._check_uav(k)
        return f"{SUBNET}.{k}.1"

    def exec_args(self, k: int, args: Sequence[str]) -> list[str]:
        """``args`` run inside UAV ``k``'s namespace (``ip netns exec`` execs: the PID is the command's)."""
        return ["ip", "netns", "exec", self.netns(k), *args]

    # ------------------------------------------------------------------ life

    def __enter__(self) -> NetnsRig:
        try:
            self.create()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def create(self) -> None:
        require_tools()
        self._add_netns(self.hub)
        run(["ip", "netns", "exec", self.hub, "sysctl", "-qw", "net.ipv4.ip_forward=1"])  # the hub's own
        for k in range(1, self.n_uavs + 1):
            ns, hub_if = self.netns(k), f"to-uav{k}"
            self._add_netns(ns)
            run(["ip", "-n", self.hub, "link", "add", hub_if, "type", "veth", "peer", "name", "eth0",
                 "netns", ns])
            run(["ip", "-n", self.hub, "addr", "add", f"{self.hub_address(k)}/24", "dev", hub_if])
            run(["ip", "-n", ns, "addr", "add", f"{self.uav_address(k)}/24", "dev", "eth0"])
            run(["ip", "-n", self.hub, "link", "set", hub_if, "up"])
            run(["ip", "-n", ns, "link", "set", "eth0", "up"])
            run(["ip", "-n", ns, "route", "add", f"{SUBNET}.0.0/16", "via", self.hub_address(k)])
            self._apply_sysctls(ns)
        self._nft(
            f"table inet {NFT_TABLE} {{\n"
            "  chain loss {\n  }\n  chain partition {\n  }\n"
            "  chain forward {\n    type filter hook forward priority 0; policy accept;\n"
            "    jump partition\n    jump loss\n  }\n}\n"
        )

    def close(self) -> None:
        """Delete every namespace made (processes still in one keep it alive until they exit: stop them
        first). Errors are collected and raised after trying them all."""
        errors = []
        for ns in reversed(self._made):
            try:
                run(["ip", "netns", "del", ns])
            except RigError as exc:
                errors.append(str(exc))
        self._made.clear()
        if errors:
            raise RigError("; ".join(errors))

    # ------------------------------------------------------------------ faults

    def set_loss(self, percent: int) -> None:
        """Drop ``percent`` % of the packets between UAVs at random, each direction (0: none)."""
        if isinstance(percent, bool) or not isinstance(percent, int) or not 0 <= percent <= 100:
            raise ValueError(f"percent={percent!r}: must be an integer in 0..100")
        script = f"flush chain inet {NFT_TABLE} loss\n"
        if percent:
            script += f"add rule inet {NFT_TABLE} loss numgen random mod 100 < {percent} counter drop\n"
        self._nft(script)
        self.loss_percent = percent

    def partition(self, groups: Sequence[Sequence[int]]) -> None:
        """Cut every UAV off from the UAVs of the other groups (packets dropped both ways, as a radio
        link gone); UAVs of one group still reach each other. Replaces an earlier partition."""
        flat = [k for g in groups for k in g]
        for k in flat:
            self._check_uav(k)
        if len(set(flat)) != len(flat):
            raise ValueError(f"groups={groups!r}: a UAV is in two groups")
        pairs = [(a, b) for i, ga in enumerate(groups) for j, gb in enumerate(groups) if i != j
                 for a in ga for b in gb]
        script = f"flush chain inet {NFT_TABLE} partition\n" + "".join(
            f"add rule inet {NFT_TABLE} partition "
            f"ip saddr {SUBNET}.{a}.0/24 ip daddr {SUBNET}.{b}.0/24 counter drop\n"
            for a, b in pairs
        )
        self._nft(script)
        self.cut = pairs

    def heal(self) -> None:
        """Remove the partition (the loss, if any, stays)."""
        self._nft(f"flush chain inet {NFT_TABLE} partition\n")
        self.cut = []

    def ruleset(self) -> str:
        """The hub's fault table with its counters (packets dropped), for figures and failure messages."""
        return run(["ip", "netns", "exec", self.hub, "nft", "list", "table", "inet", NFT_TABLE])

    # ------------------------------------------------------------------ internals

    def _check_uav(self, k: int) -> None:
        if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= self.n_uavs:
            raise ValueError(f"uav={k!r}: must be an integer in 1..{self.n_uavs}")

    def _apply_sysctls(self, ns: str) -> None:
        """The companion computer's deployed settings (systemd/60-groundwatch-tcp.conf) in UAV namespace
        ``ns``; an optional key this kernel lacks is skipped, as systemd-sysctl skips it."""
        for key, value, optional in deployed_sysctls():
            if optional and not Path("/proc/sys", *key.split(".")).exists():
                continue
            run(["ip", "netns", "exec", ns, "sysctl", "-qw", f"{key}={value}"])

    def sysctl(self, k: int, key: str) -> str:
        """The value of ``key`` inside UAV ``k``'s namespace."""
        self._check_uav(k)
        return run(["ip", "netns", "exec", self.netns(k), "sysctl", "-n", key]).strip()

    def _add_netns(self, ns: str) -> None:
        run(["ip", "netns", "add", ns])
        self._made.append(ns)
        run(["ip", "-n", ns, "link", "set", "lo", "up"])

    def _nft(self, script: str) -> None:
        if self.hub not in self._made:
            raise RigError("the rig has no namespaces (nft is never run in the root namespace)")
        run(["ip", "netns", "exec", self.hub, "nft", "-f", "-"], stdin=script)
