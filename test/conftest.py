"""Session-wide test set-up: DDS traffic stays on loopback.

This runs when pytest loads the conftest, before any test module is imported,
so before anything can import rclpy. It points Fast DDS at the package's
loopback-only profile, keeps rmw_fastrtps from adding a UDP transport of its
own, and picks a random ROS_DOMAIN_ID for the session so that parallel runs on
one machine do not talk to each other. Subprocesses started by tests inherit
all of it through os.environ.

`assert_loopback_only(pids)` (a plain function here and a fixture of the same
name) fails if any UDP socket of the given processes, or of their children,
is bound outside 127.0.0.0/8. It reads /proc/<pid>/fd and /proc/<pid>/net/udp
(and udp6) itself, so it needs neither ss nor iproute2 and sees the network
namespace of each process.
"""
from __future__ import annotations

import ipaddress
import os
import random
from dataclasses import dataclass
from pathlib import Path

import pytest
from hypothesis import settings

REPO = Path(__file__).resolve().parents[1]

# Property tests draw the same examples on every run (STYLE: no unseeded
# randomness in tests), so a failure in CI is the one seen at home;
# HYPOTHESIS_PROFILE=explore draws fresh ones, to look for new failures.
settings.register_profile('derandomized', derandomize=True)
settings.register_profile('explore', derandomize=False)
settings.load_profile(os.environ.get('HYPOTHESIS_PROFILE', 'derandomized'))
LOOPBACK_PROFILE = REPO / 'blade_osc' / 'dds' / 'fastdds-loopback.xml'

# Variables that could add non-loopback peers or transports, or switch the
# discovery mode, behind the profile's back.
_UNSAFE_VARIABLES = (
    'ROS_LOCALHOST_ONLY',       # deprecated; 1 means the LOCALHOST range
    'ROS_STATIC_PEERS',
    'ROS_DISCOVERY_SERVER',
    'ROS_SUPER_CLIENT',
    'FASTDDS_ENVIRONMENT_FILE',
    'BLADE_OSC_DDS',            # 'network' would make the nodes skip the profile
)


def _set_loopback_environment(environ=os.environ) -> int:
    """Force the loopback DDS set-up into `environ`; returns the domain id."""
    if not LOOPBACK_PROFILE.is_file():
        raise RuntimeError(f'loopback DDS profile missing: {LOOPBACK_PROFILE}')
    # Forced, not setdefault: a profile of the user's own must not leak in.
    environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(LOOPBACK_PROFILE)
    environ['FASTDDS_DEFAULT_PROFILES_FILE'] = str(LOOPBACK_PROFILE)
    # Never LOCALHOST: with a profile it makes rmw_fastrtps open 0.0.0.0.
    environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SYSTEM_DEFAULT'
    environ['RMW_IMPLEMENTATION'] = 'rmw_fastrtps_cpp'
    for name in _UNSAFE_VARIABLES:
        environ.pop(name, None)
    # One id per session: kept if this module is ever imported a second time.
    chosen = environ.get('_BLADE_OSC_TEST_DOMAIN_ID')
    domain = int(chosen) if chosen else random.SystemRandom().randint(1, 100)
    environ['ROS_DOMAIN_ID'] = environ['_BLADE_OSC_TEST_DOMAIN_ID'] = str(domain)
    return domain


ROS_DOMAIN_ID = _set_loopback_environment()


def pytest_report_header(config):
    return (f'blade_osc: ROS_DOMAIN_ID={ROS_DOMAIN_ID}, '
            f'FASTRTPS_DEFAULT_PROFILES_FILE={LOOPBACK_PROFILE}, '
            'ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT')


# --------------------------------------------------------------------------
# Which UDP sockets a process has bound.

@dataclass(frozen=True)
class UdpSocket:
    pid: int
    fd: int
    address: ipaddress.IPv4Address | ipaddress.IPv6Address
    port: int

    @property
    def is_loopback(self) -> bool:
        address = self.address
        if isinstance(address, ipaddress.IPv6Address):
            address = address.ipv4_mapped
            if address is None:
                return False  # even ::1: the profile allows IPv4 127.0.0.1 only
        return address in ipaddress.IPv4Network('127.0.0.0/8')

    def __str__(self) -> str:
        host = f'[{self.address}]' if self.address.version == 6 else str(self.address)
        return f'pid {self.pid} fd {self.fd}: {host}:{self.port}'


def _decode_address(text: str):
    """'0100007F:1B58' or the 32-digit IPv6 form of /proc/net/udp6 -> (ip, port)."""
    host, port = text.split(':')
    raw = bytes.fromhex(host)
    # The kernel prints each 32-bit word in host byte order (little endian).
    raw = b''.join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
    address = ipaddress.IPv4Address(raw) if len(raw) == 4 else ipaddress.IPv6Address(raw)
    return address, int(port, 16)


def _bound_udp(proc: Path, pid: int) -> dict[int, tuple]:
    """inode -> (address, port) of every UDP socket in the netns of `pid`."""
    table = {}
    for name in ('udp', 'udp6'):
        try:
            lines = (proc / str(pid) / 'net' / name).read_text().splitlines()[1:]
        except (FileNotFoundError, ProcessLookupError):
            continue
        for line in lines:
            fields = line.split()
            if len(fields) > 9:
                table[int(fields[9])] = _decode_address(fields[1])
    return table


def _descendants(proc: Path, pids) -> list[int]:
    children: dict[int, list[int]] = {}
    for entry in proc.iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / 'stat').read_text()
        except (FileNotFoundError, ProcessLookupError, PermissionError):
            continue
        ppid = int(stat.rpartition(')')[2].split()[1])
        children.setdefault(ppid, []).append(int(entry.name))
    seen, todo = [], list(pids)
    while todo:
        pid = todo.pop()
        if pid not in seen:
            seen.append(pid)
            todo.extend(children.get(pid, ()))
    return seen


def udp_sockets(pids, *, include_children: bool = True, proc: Path = Path('/proc')):
    """The UDP sockets of processes `pids` (and their descendants)."""
    pids = [int(pid) for pid in pids]
    missing = [pid for pid in pids if not (proc / str(pid)).is_dir()]
    if missing:
        raise AssertionError(f'process(es) {missing} not running: cannot check their sockets')
    if include_children:
        pids = _descendants(proc, pids)
    found = []
    for pid in pids:
        table = _bound_udp(proc, pid)
        try:
            fds = list((proc / str(pid) / 'fd').iterdir())
        except (FileNotFoundError, ProcessLookupError):
            continue  # exited meanwhile
        for fd in fds:
            try:
                target = os.readlink(fd)
            except (FileNotFoundError, ProcessLookupError):
                continue
            if target.startswith('socket:['):
                inode = int(target[len('socket:['):-1])
                if inode in table:
                    found.append(UdpSocket(pid, int(fd.name), *table[inode]))
    return sorted(found, key=lambda s: (s.pid, s.fd))


def assert_loopback_only(pids, *, include_children: bool = True, proc: Path = Path('/proc')):
    """Fail unless every UDP socket of `pids` is bound inside 127.0.0.0/8.

    Returns the sockets found, so a caller can also check that there are some
    (a node that has not started DDS yet passes vacuously).
    """
    sockets = udp_sockets(pids, include_children=include_children, proc=proc)
    outside = [s for s in sockets if not s.is_loopback]
    if outside:
        raise AssertionError(
            'UDP socket(s) bound outside 127.0.0.0/8 (DDS must stay on loopback; is '
            'FASTRTPS_DEFAULT_PROFILES_FILE the loopback profile and '
            'ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT?):\n  '
            + '\n  '.join(map(str, outside)))
    return sockets


@pytest.fixture(name='assert_loopback_only', scope='session')
def assert_loopback_only_fixture():
    return assert_loopback_only


@pytest.fixture(scope='session')
def ros_domain_id() -> int:
    return ROS_DOMAIN_ID
