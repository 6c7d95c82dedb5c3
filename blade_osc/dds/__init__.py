"""Keep DDS traffic on loopback unless the user asks otherwise.

rclpy reads FASTRTPS_DEFAULT_PROFILES_FILE when the first context is
initialised, so `use_loopback_profile()` must run before `rclpy.init()`.
Every executable of this package calls it; a user who wants the rig on the
network sets BLADE_OSC_DDS=network (or points FASTRTPS_DEFAULT_PROFILES_FILE at
a profile of their own), see the README section "Networking".
"""
from __future__ import annotations

import os
from pathlib import Path

PROFILE = Path(__file__).with_name('fastdds-loopback.xml')


def use_loopback_profile(environ=os.environ) -> bool:
    """Point Fast DDS at the loopback-only profile; True if it did."""
    if environ.get('BLADE_OSC_DDS', 'loopback') == 'network':
        return False
    if environ.get('FASTRTPS_DEFAULT_PROFILES_FILE'):
        return False  # the user's own profile wins
    environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(PROFILE)
    environ['FASTDDS_DEFAULT_PROFILES_FILE'] = str(PROFILE)  # the name newer Fast DDS reads
    # LOCALHOST would make rmw_fastrtps add its own UDP transport on 0.0.0.0
    # next to the profile's, which puts traffic back on the network.
    environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SYSTEM_DEFAULT'
    environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    return True
