"""Two hosts on one machine, as far as DDS can tell: two Linux network namespaces joined by a veth pair.

    with TwoHosts(scratch) as hosts:
        hosts.robot.netns, hosts.robot.env      # where the robot's nodes run, and their environment
        hosts.trainer.netns, hosts.trainer.env  # the second host: the trainer
        hosts.link_bytes()                      # bytes the link carried each way so far

Each namespace has only its loopback and its end of the veth pair, with an address of a private /30
that this class chooses (10.237.x.0/30, x from the process id) and a multicast route over the veth,
so that DDS's default multicast discovery crosses the link as it crosses a LAN. Each host gets the Fast
DDS profile that a two-machine setup needs (params/fastdds_two_hosts.xml, filled in): UDP only on
the host's link address (no loopback, no shared memory: the namespaces share /dev/shm, and a
participant with an SHM transport would pass data through it instead of the link) plus the other
host as an initial peer, for networks that drop multicast. The robot side keeps its shared-memory
transport for the nodes on the robot.

Everything is created with `ip` (iproute2, needs root or CAP_NET_ADMIN), addresses are assigned only
inside the namespaces made here, and `close()` (the context exit, also on an exception) deletes both
namespaces, which removes the veth pair with them.
"""
from __future__ import annotations

import os
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

from clseg_core.common.paths import ROOT

TEMPLATE = ROOT / "params" / "fastdds_two_hosts.xml"


class TwoHostsError(RuntimeError):
    """The namespaces could not be made (no root, no iproute2); the message says what to do."""


@dataclass
class Host:
    name: str
    netns: str
    veth: str
    address: str
    peer: str
    profile: Path
    env: dict[str, str] = field(default_factory=dict)


def _ip(*args: str, netns: str | None = None) -> None:
    cmd = ["ip", *(["-n", netns] if netns else []), *args]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise TwoHostsError(f"`{' '.join(cmd)}` failed: {res.stderr.strip() or res.returncode}")


def write_profile(path: Path, address: str, peer: str, shared_memory: bool) -> Path:
    """The two-host Fast DDS profile for one host: params/fastdds_two_hosts.xml with this host's link
    address and its peer's filled in (the shared-memory transport dropped where it must not be used)."""
    text = TEMPLATE.read_text().replace("LOCAL_ADDRESS", address).replace("PEER_ADDRESS", peer)
    if not shared_memory:
        text = text.replace("<transport_id>clseg_shm</transport_id>\n", "")
    path.write_text(text)
    return path


class TwoHosts:
    """A robot host and a trainer host, each a network namespace, joined by a veth pair."""

    def __init__(self, scratch: Path, tag: str | None = None) -> None:
        if shutil.which("ip") is None:
            raise TwoHostsError("`ip` (iproute2) not found; install it with apt-get install iproute2")
        tag = tag or str(os.getpid() % 100000)
        sub = 16 + (int(tag) % 200 if tag.isdigit() else 0)
        base = f"10.237.{sub}"
        scratch.mkdir(parents=True, exist_ok=True)
        self.robot = Host("robot", f"clseg-{tag}-robot", f"clr{tag}", f"{base}.1", f"{base}.2",
                          scratch / "fastdds_robot.xml")
        self.trainer = Host("trainer", f"clseg-{tag}-trainer", f"clt{tag}", f"{base}.2", f"{base}.1",
                            scratch / "fastdds_trainer.xml")
        self._made: list[str] = []

    @property
    def hosts(self) -> tuple[Host, Host]:
        return self.robot, self.trainer

    def open(self) -> "TwoHosts":
        try:
            for h in self.hosts:
                _ip("netns", "add", h.netns)
                self._made.append(h.netns)
            _ip("link", "add", self.robot.veth, "type", "veth", "peer", "name", self.trainer.veth,
                netns=self.robot.netns)
            _ip("link", "set", self.trainer.veth, "netns", self.trainer.netns, netns=self.robot.netns)
            for h in self.hosts:
                _ip("link", "set", "lo", "up", netns=h.netns)
                _ip("addr", "add", f"{h.address}/30", "dev", h.veth, netns=h.netns)
                _ip("link", "set", h.veth, "up", netns=h.netns)
                _ip("route", "add", "224.0.0.0/4", "dev", h.veth, netns=h.netns)
                write_profile(h.profile, h.address, h.peer, shared_memory=h is self.robot)
                h.env = {"FASTRTPS_DEFAULT_PROFILES_FILE": str(h.profile),
                         "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}
        except TwoHostsError as exc:
            self.close()
            if "Operation not permitted" in str(exc):
                raise TwoHostsError(f"{exc}; network namespaces need root (or CAP_NET_ADMIN)") from exc
            raise
        return self

    def link_bytes(self) -> dict[str, int]:
        """Bytes sent each way over the veth pair so far (the kernel's interface counters)."""
        out = {}
        for h in self.hosts:
            res = subprocess.run(["ip", "netns", "exec", h.netns, "cat", f"/sys/class/net/{h.veth}/statistics/tx_bytes"],
                                 capture_output=True, text=True)
            out[f"{h.name}_to_{self.trainer.name if h is self.robot else self.robot.name}"] = int(res.stdout.strip() or 0)
        return out

    def close(self) -> None:
        for ns in reversed(self._made):
            subprocess.run(["ip", "netns", "delete", ns], capture_output=True)
        self._made.clear()

    def __enter__(self) -> "TwoHosts":
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()
