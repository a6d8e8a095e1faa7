"""A ROS domain for one run that no other DDS participant on this machine uses.

The probe reads the kernel's table of bound UDP ports instead of starting a ROS context:
every DDS participant binds ports in its domain's RTPS range (7400 + 250 * domain, 250 ports:
discovery and user traffic, multicast and unicast, RTPS spec 9.6.1.1), so a domain whose
range has no bound port has no participant on this machine. That takes microseconds and
sees participants that have no ROS node (``ros2 daemon``, a bare DDS app) as well; a graph
probe with rclpy would cost a context start and a discovery wait of about a second per
candidate. With ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (what ``espo train`` sets) only
this machine's participants can ever be peers, so the probe is complete; with a wider range
participants on other hosts are not seen (the warning says so).

Two launchers probing at once must not both take the same free domain: the one that wins
binds the lease port (offset 8 of the range, a port RTPS assigns to nobody) for the whole
run, so the other sees the domain as busy.
"""

from __future__ import annotations

import random
import socket
from dataclasses import dataclass
from pathlib import Path

PORT_BASE, DOMAIN_GAIN, PORTS_PER_DOMAIN = 7400, 250, 250
LEASE_OFFSET = 8
MAX_DOMAIN = 232  # 7400 + 250 * 232 + 250 is the last range below 65536 (Fast DDS's limit too)
# Domains 1..100 stay below Linux's ephemeral ports (32768 and up); 0 is everyone's default.
AUTO_DOMAINS = range(1, 101)
UDP_TABLES = ("/proc/net/udp", "/proc/net/udp6")


def domain_ports(domain: int) -> range:
    start = PORT_BASE + DOMAIN_GAIN * domain
    return range(start, start + PORTS_PER_DOMAIN)


def bound_udp_ports() -> set[int] | None:
    """Local ports of every UDP socket in this network namespace; None if unreadable."""
    ports: set[int] = set()
    found = False
    for table in UDP_TABLES:
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        found = True
        for line in lines:
            local = line.split()[1]  # "0100007F:5494" (hex address:port)
            ports.add(int(local.rsplit(":", 1)[1], 16))
    return ports if found else None


def busy_ports(domain: int, ports: set[int], ignore: int | None = None) -> list[int]:
    return sorted(p for p in ports if p in domain_ports(domain) and p != ignore)


def bind_lease(domain: int) -> socket.socket | None:
    """The lease of ``domain`` for this process, or None if another launcher holds it."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind(("127.0.0.1", domain_ports(domain).start + LEASE_OFFSET))
    except OSError:
        sock.close()
        return None
    return sock


@dataclass
class DomainChoice:
    domain: int
    lease: socket.socket | None
    """Held until :meth:`release` (the end of the run)."""
    warning: str | None = None

    def release(self) -> None:
        if self.lease is not None:
            self.lease.close()
            self.lease = None


def parse_domain(text: str) -> int:
    try:
        domain = int(text)
    except ValueError:
        domain = -1
    if not 0 <= domain <= MAX_DOMAIN:
        raise ValueError(f"ROS_DOMAIN_ID={text!r} is not a ROS domain id: expected an "
                         f"integer 0..{MAX_DOMAIN} (or leave it unset: espo picks a free one)")
    return domain


def choose_domain(given: str | None, discovery_range: str | None = None,
                  rng: random.Random | None = None) -> DomainChoice:
    """The user's domain (checked, warned about when busy) or a free one picked at random.

    A domain the user set is kept even when busy: sharing a graph on purpose (a dashboard,
    ``ros2 bag record``, a second machine) is a reason to set it. Raises LookupError when
    no free domain is left.
    """
    wide = discovery_range not in (None, "", "LOCALHOST")
    remote = (f" (ROS_AUTOMATIC_DISCOVERY_RANGE={discovery_range}: participants on other "
              "hosts are not seen by this check)" if wide else "")
    ports = bound_udp_ports()
    if given:
        domain = parse_domain(given)
        lease = bind_lease(domain)
        if ports is None:
            return DomainChoice(domain, lease, f"espo: warning: cannot read {UDP_TABLES[0]}; "
                                f"ROS_DOMAIN_ID={domain} was not checked for other "
                                "participants")
        ours = domain_ports(domain).start + LEASE_OFFSET if lease is not None else None
        busy = busy_ports(domain, ports, ignore=ours)
        warning = None
        if busy or lease is None:
            warning = (f"espo: warning: ROS_DOMAIN_ID={domain} (set by you) is already used "
                       f"on this machine (UDP ports {', '.join(map(str, busy[:6]))} of its "
                       f"range {domain_ports(domain).start}-{domain_ports(domain).stop - 1} "
                       "are bound); every participant there sees this run's topics and can "
                       "publish to them. Unset ROS_DOMAIN_ID to get a free domain")
        return DomainChoice(domain, lease, warning and warning + remote)
    candidates = list(AUTO_DOMAINS)
    (rng or random.SystemRandom()).shuffle(candidates)
    if ports is None:
        return DomainChoice(candidates[0], bind_lease(candidates[0]),
                            f"espo: warning: cannot read {UDP_TABLES[0]}; ROS_DOMAIN_ID="
                            f"{candidates[0]} was picked at random, unchecked")
    for domain in candidates:
        if busy_ports(domain, ports):
            continue
        lease = bind_lease(domain)
        if lease is None:
            continue
        # Bound first, checked again: a participant that started since the first read.
        fresh = bound_udp_ports() or set()
        if busy_ports(domain, fresh, ignore=domain_ports(domain).start + LEASE_OFFSET):
            lease.close()
            continue
        return DomainChoice(domain, lease, f"espo: note: {remote.strip(' ()')}"
                            if wide else None)
    raise LookupError(f"no free ROS domain: every domain of {min(candidates)}.."
                      f"{max(candidates)} has participants on this machine; set "
                      "ROS_DOMAIN_ID to share one on purpose")
