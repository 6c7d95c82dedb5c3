"""Keep DDS traffic on loopback unless the user asks otherwise.

rclpy reads FASTRTPS_DEFAULT_PROFILES_FILE when the first context is
initialised, so `use_loopback_profile()` must run before `rclpy.init()`.
Every executable of this package calls it; a user who wants the rig on the
network sets BLADE_OSC_DDS=network (or points FASTRTPS_DEFAULT_PROFILES_FILE at
a profile of their own), see the README section "Networking".
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

PROFILE = Path(__file__).with_name('fastdds-loopback.xml')
# Variables that make rmw or Fast DDS open transports or peers of their own
# beside the profile's: ROS_LOCALHOST_ONLY=1 (in many a .bashrc) made the sim
# bind 0.0.0.0 and the machine's address; the others point discovery elsewhere.
OVERRIDING = ('ROS_LOCALHOST_ONLY', 'ROS_STATIC_PEERS', 'ROS_DISCOVERY_SERVER',
              'ROS_SUPER_CLIENT', 'FASTDDS_ENVIRONMENT_FILE')


def use_loopback_profile(environ=os.environ) -> bool:
    """Point Fast DDS at the loopback-only profile; True if it did."""
    if environ.get('BLADE_OSC_DDS', 'loopback') == 'network':
        return False
    for name in ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE'):
        own = environ.get(name)  # (FASTDDS_ is the name newer Fast DDS reads)
        if own and os.path.realpath(own) != os.path.realpath(PROFILE):
            return False  # the user's own profile wins (an empty value is none)
    # What the user had set that this changes: said once on stderr, so that a
    # shell on another RMW or discovery set-up knows why it sees nothing.
    changed = overrides(environ)
    environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(PROFILE)
    environ['FASTDDS_DEFAULT_PROFILES_FILE'] = str(PROFILE)  # the name newer Fast DDS reads
    # LOCALHOST would make rmw_fastrtps add its own UDP transport on 0.0.0.0
    # next to the profile's, which puts traffic back on the network.
    environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SYSTEM_DEFAULT'
    for name in OVERRIDING:
        environ.pop(name, None)
    # The profile is Fast DDS's: another rmw would ignore it and use the network.
    environ['RMW_IMPLEMENTATION'] = 'rmw_fastrtps_cpp'
    if changed and environ is os.environ and not _told:
        _told.append(True)
        print('blade_osc: DDS on loopback (Fast DDS, the package\'s profile; BLADE_OSC_DDS=network '
              'for the network, README "Networking"): overrode ' + ', '.join(changed),
              file=sys.stderr)
    return True


_told = []  # the note above, once a process


def overrides(environ=os.environ) -> list[str]:
    """The user's settings that use_loopback_profile() changes or removes."""
    changed = [f'{name} (was {environ[name]!r})' for name in OVERRIDING if name in environ]
    for name, value in (('ROS_AUTOMATIC_DISCOVERY_RANGE', 'SYSTEM_DEFAULT'),
                        ('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')):
        if environ.get(name, value) != value:
            changed.append(f'{name}={value} (was {environ[name]!r})')
    return changed


def package_profile_in_use(environ=os.environ) -> bool:
    """Whether Fast DDS reads this package's profile (use_loopback_profile
    set it), with the writer timings the sim's stream depth relies on."""
    own = environ.get('FASTRTPS_DEFAULT_PROFILES_FILE')
    return bool(own) and os.path.realpath(own) == os.path.realpath(PROFILE)
