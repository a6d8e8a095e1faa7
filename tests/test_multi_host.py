"""Sims on one host, the learner on another: two network namespaces joined by a veth pair.

Each namespace has its own interfaces, routes and UDP ports, so to DDS it is another machine:
nothing reaches the other side but what crosses the veth. The nodes run UDP only
(FASTDDS_BUILTIN_TRANSPORTS=UDPv4: the namespaces share /dev/shm, and Fast DDS's default
shared-memory transport would otherwise carry the traffic past the network) and discover
each other through ROS_STATIC_PEERS with localhost range (no multicast), the set-up
docs/ros.md ("Sims on other machines") gives for real hosts. The run must train and give the
in-process run's metrics bit for bit. Everything the test creates is removed afterwards,
also when it fails; where namespaces cannot be made (not root, no `ip`, no permission) it
skips saying why.
"""

from __future__ import annotations

import csv
import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

pytestmark = [pytest.mark.ros, pytest.mark.slow]

# Private /16s tried in turn; one is used only if no address or route of this machine is in
# it (the namespaces have tables of their own, but a clash would confuse anyone reading).
PREFIXES = ("10.213", "10.231", "172.31.213")
EPOCHS, STEPS_PER_EPOCH, NUM_ENVS, SIMS = 2, 400, 4, 2
SETTINGS = {"epochs": EPOCHS, "steps_per_epoch": STEPS_PER_EPOCH, "num_envs": NUM_ENVS,
            "critic_iters": 2}


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20,
                          check=check)


def cannot_make_namespaces() -> str | None:
    """Why this machine cannot run the test, or None."""
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2) to make network namespaces"
    if os.geteuid() != 0:
        return "making network namespaces needs root"
    probe = f"espo-probe-{secrets.token_hex(4)}"
    made = ip("netns", "add", probe, check=False)
    if made.returncode != 0:
        return f"cannot make a network namespace: {made.stderr.strip()}"
    ip("netns", "del", probe, check=False)
    return None


def free_prefix() -> str | None:
    """A private /16 of PREFIXES that no address or route of this machine falls in."""
    seen = ip("-4", "-o", "addr", "show").stdout + ip("-4", "route", "show", "table",
                                                      "all").stdout
    return next((p for p in PREFIXES if f" {p}." not in seen and f"\n{p}." not in seen
                 and not seen.startswith(f"{p}.")), None)


@dataclass
class Hosts:
    """Two namespaces, "learner" and "sims", joined by a veth pair, each end addressed."""

    learner_ns: str
    sim_ns: str
    learner_dev: str
    sim_dev: str
    learner_addr: str
    sim_addr: str

    @classmethod
    def named(cls, prefix: str) -> Hosts:
        suffix = secrets.token_hex(3)  # parallel runs never share a name
        net = f"{prefix}.{secrets.randbelow(256)}"
        return cls(f"espo-l-{suffix}", f"espo-s-{suffix}", f"el{suffix}", f"es{suffix}",
                   f"{net}.1", f"{net}.2")

    def create(self) -> None:
        ip("netns", "add", self.learner_ns)
        ip("netns", "add", self.sim_ns)
        # Both ends are created inside the namespaces: this machine's own links are untouched.
        ip("link", "add", self.learner_dev, "netns", self.learner_ns, "type", "veth", "peer",
           "name", self.sim_dev, "netns", self.sim_ns)
        for ns, dev, addr in ((self.learner_ns, self.learner_dev, self.learner_addr),
                              (self.sim_ns, self.sim_dev, self.sim_addr)):
            ip("-n", ns, "link", "set", "lo", "up")
            ip("-n", ns, "addr", "add", f"{addr}/30", "dev", dev)
            ip("-n", ns, "link", "set", dev, "up")

    def remove(self) -> None:
        """Also after a half-made create: what does not exist is skipped."""
        for ns in (self.learner_ns, self.sim_ns):
            kill_namespace(ns)
            ip("netns", "del", ns, check=False)  # its end of the veth goes with it

    def exec(self, ns: str, peer: str, cmd: list[str]) -> list[str]:
        """``cmd`` in namespace ``ns`` with UDP-only DDS finding ``peer`` by static peering.

        SUBNET, not LOCALHOST: with LOCALHOST Jazzy's rmw_fastrtps replaces the built-in
        transports with its own shared memory + UDP pair, so FASTDDS_BUILTIN_TRANSPORTS
        would be ignored. `ip netns exec` and `env` both exec: the pid is the node's own."""
        return ["ip", "netns", "exec", ns, "env", "FASTDDS_BUILTIN_TRANSPORTS=UDPv4",
                "ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET", f"ROS_STATIC_PEERS={peer}", *cmd]

    def link_counters(self) -> dict[str, int]:
        """Packets through the learner's end of the veth (what crossed "the network")."""
        shown = json.loads(ip("-n", self.learner_ns, "-s", "-j", "link", "show", "dev",
                              self.learner_dev).stdout)[0]["stats64"]
        return {"rx": shown["rx"]["packets"], "tx": shown["tx"]["packets"]}

    def ephemeral_start(self, ns: str) -> int:
        """The first port the kernel hands out for an unbound send socket in ``ns``."""
        return int(ip("netns", "exec", ns, "cat", "/proc/sys/net/ipv4/ip_local_port_range")
                   .stdout.split()[0])


def kill_namespace(ns: str) -> None:
    """SIGKILL whatever still runs in our namespace (only our children can be there)."""
    listed = ip("netns", "pids", ns, check=False).stdout.split()
    for pid in listed:
        try:
            os.kill(int(pid), signal.SIGKILL)
        except ProcessLookupError:
            pass


@pytest.fixture
def hosts(request) -> Hosts:
    reason = cannot_make_namespaces()
    if reason:
        pytest.skip(reason)
    prefix = free_prefix()
    if prefix is None:
        pytest.skip(f"every private range of {PREFIXES} is in use on this machine")
    made = Hosts.named(prefix)
    request.addfinalizer(made.remove)  # before anything exists: a half-made set-up goes too
    made.create()
    return made


def read_progress(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return [{k: v for k, v in row.items() if not k.startswith("Time/")}
                for row in csv.DictReader(f)]


def bound_udp_ports(pid: int) -> set[int]:
    """UDP ports bound in the network namespace of a live process (only our nodes there);
    none while it is still `ip` in this machine's namespace, before it has switched."""
    try:
        if os.readlink(f"/proc/{pid}/ns/net") == os.readlink("/proc/self/ns/net"):
            return set()
        table = Path(f"/proc/{pid}/net/udp").read_text().splitlines()[1:]
    except OSError:
        return set()
    return {int(line.split()[1].rsplit(":", 1)[1], 16) for line in table}


def shm_mappings(pid: int) -> set[str]:
    """Fast DDS shared memory a live process has mapped: the SHM transport's segments
    (/dev/shm/fastrtps_*) or data sharing's (/dev/shm/fast_datasharing_*)."""
    try:
        maps = Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return set()
    return {name for name in (line.split()[-1] for line in maps.splitlines())
            if name.startswith(("/dev/shm/fastrtps", "/dev/shm/fast_datasharing"))}


def node_commands(tmp_path: Path, settings: dict = SETTINGS,
                  sims: int = SIMS) -> tuple[list[list[str]], list[str]]:
    """The sims' commands, as `espo train` builds them (run/node_commands.py), and the learner
    side's: `espo train --remote-sims` (docs/ros.md), its run folder tmp_path/ros."""
    # Here, not at the top: the launcher's module pulls in torch, which collection needs not.
    from espo_ros.config import build_config
    from espo_ros.protocol import write_key_file
    from espo_ros.run.node_commands import sim_command, sim_namespaces, split_envs

    cfg = build_config(None, None, settings)
    # The run key: messages that cross a network are signed (copy it to the sims' host).
    key = write_key_file(tmp_path / "run.key")
    namespaces = sim_namespaces(sims)
    layout = split_envs(cfg.num_envs, sims)
    sim_cmds = [sim_command(cfg, ns, n, offset, k == 0, key)
                for k, ((n, offset), ns) in enumerate(zip(layout, namespaces))]
    learner = [sys.executable, "-m", "espo_ros.cli", "train", "--remote-sims",
               ",".join(namespaces), "--key-file", str(key), "--no-record",
               *(arg for k, v in settings.items() for arg in ("--set", f"{k}={v}")),
               "--out", str(tmp_path / "ros")]
    return sim_cmds, learner


def family(pid: int) -> list[int]:
    """A process and its descendants (`espo train`'s learner is its child)."""
    try:
        children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:
        return [pid]
    return [pid, *(p for child in children for p in family(int(child)))]


def test_sims_in_another_network_namespace_train_like_inprocess(hosts, procs,
                                                                tmp_path) -> None:
    local = subprocess.Popen(
        [sys.executable, "-m", "espo_ros.cli", "train", "--inprocess", "--no-record",
         "--epochs", str(EPOCHS), "--steps-per-epoch", str(STEPS_PER_EPOCH), "--num-envs",
         str(NUM_ENVS), "--set", "critic_iters=2", "--out", str(tmp_path / "local")],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        sim_cmds, learner_cmd = node_commands(tmp_path)
        started = time.monotonic()
        sims = [procs(hosts.exec(hosts.sim_ns, hosts.learner_addr, cmd)) for cmd in sim_cmds]
        # 90 s to find the sims, not 30: on a loaded CI machine the learner once gave up on
        # the second sim 30 s after its start, the sims being ready only late in that window.
        learner = procs(hosts.exec(hosts.learner_ns, hosts.sim_addr,
                                   [*learner_cmd, "--connect-timeout", "90"]))
        shm: set[str] = set()
        ports = {"learner": set(), "sims": set()}
        deadline = time.monotonic() + 180
        while learner.popen.poll() is None and time.monotonic() < deadline:
            for proc in (learner, *sims):
                for pid in family(proc.popen.pid):
                    shm |= shm_mappings(pid)
            ports["learner"] |= bound_udp_ports(learner.popen.pid)
            ports["sims"] |= bound_udp_ports(sims[0].popen.pid)
            time.sleep(0.2)
        code = learner.wait(timeout=max(1.0, deadline - time.monotonic()))
        wall = time.monotonic() - started
        assert code == 0, learner.output + "\n".join(sim.output for sim in sims)
        counters = hosts.link_counters()
        local_out, _ = local.communicate(timeout=120)
    finally:
        local.kill()
    assert local.returncode == 0, local_out
    assert not shm, f"a node used Fast DDS shared memory: {sorted(shm)}"
    # Every vector step is one command to each sim and one answer from each, all over the
    # veth (UDP): no other path joins the two namespaces.
    steps = EPOCHS * STEPS_PER_EPOCH // NUM_ENVS
    assert counters["rx"] >= steps * SIMS and counters["tx"] >= steps * SIMS, counters
    check_ports(hosts, ports)
    ros = read_progress(tmp_path / "ros" / "progress.csv")
    assert len(ros) == EPOCHS
    assert ros == read_progress(tmp_path / "local" / "progress.csv")
    print(f"across namespaces: {EPOCHS * STEPS_PER_EPOCH} env steps, {SIMS} sims, "
          f"{wall:.1f} s from start to the learner's exit; veth packets {counters}; UDP ports "
          f"bound: {sorted(ports['learner'])} (learner), {sorted(ports['sims'])} (sims)")


def check_ports(hosts: Hosts, ports: dict[str, set[int]]) -> None:
    """What docs/ros.md tells a firewall to let in is what the nodes listen on: the domain's
    RTPS ports, the graph reader's port from 7000 up, and the kernel's send sockets."""
    from espo_ros.run.domain import domain_ports  # with the others above: only when run

    domain = domain_ports(int(os.environ["ROS_DOMAIN_ID"]))
    for side, ns in (("learner", hosts.learner_ns), ("sims", hosts.sim_ns)):
        ephemeral = hosts.ephemeral_start(ns)
        other = sorted(p for p in ports[side]
                       if p not in domain and not 7000 <= p < 7400 and p < ephemeral)
        assert not other, (side, other, int(os.environ["ROS_DOMAIN_ID"]), sorted(ports[side]))
        # Discovery: the multicast port and participant 0's unicast ports (d0, d1, d3).
        assert {domain.start, domain.start + 10, domain.start + 11} <= ports[side], \
            (side, sorted(ports[side]))


def test_without_the_link_the_learner_finds_no_sim(hosts, procs, tmp_path) -> None:
    """The control: with the veth down nothing else (shared memory, loopback) joins the
    namespaces, so the learner times out naming the namespaces it did not hear from."""
    ip("-n", hosts.learner_ns, "link", "set", hosts.learner_dev, "down")
    sim_cmds, learner_cmd = node_commands(tmp_path)
    for cmd in sim_cmds:
        procs(hosts.exec(hosts.sim_ns, hosts.learner_addr, cmd))
    learner = procs(hosts.exec(hosts.learner_ns, hosts.sim_addr,
                               [*learner_cmd, "--connect-timeout", "5"]))
    assert learner.wait(timeout=60) == 3, learner.output
    assert "espo: error: no EnvSpec" in learner.output and "/espo/sim0" in learner.output
