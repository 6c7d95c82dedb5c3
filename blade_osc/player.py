"""Command profiles for the `player` executable, without ROS (player_node.py
is the ROS adapter).

A profile is a list of (t, value) points for one command topic: at time t
after the start of play (sim time) the value is sent, and it holds until the
next point, as the simulator keeps the last command. Play ends at `end`.

- A scenario's profile is its constant brake torque from t = 0 for the
  scenario's duration: spin-down (I, II), spin-up (III, IV), constant omega
  (V, torque 0). The rig's other parameters (k2, damping, ...) are the
  simulator's: start it with the same scenario file to reproduce the paper.
- A profile file is CSV: one `t, value` pair a line, t in s (strictly
  increasing, from 0), value in N*m (brake_torque) or rad/s (omega_cmd);
  `#` starts a comment and a first line that is not numbers is a header.
  Play ends at the last point's time.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

from .scenarios import config_dir, load_scenario, read_ros_parameters

# The player node's parameters and defaults: resend_period, s of sim time
# between repeats of the value in force (0: never).
PARAMETERS = {'resend_period': 0.1}

# topic: (unit, the simulator's limit parameter for |value|)
TOPICS = {'brake_torque': ('N*m', 'max_brake_torque'), 'omega_cmd': ('rad/s', 'max_omega')}


@dataclass(frozen=True)
class Profile:
    topic: str
    times: tuple[float, ...]  # s after the start of play
    values: tuple[float, ...]
    end: float  # s after the start of play: then play is done

    def due(self, elapsed_ns: int) -> int:
        """Index of the point in force `elapsed_ns` ns after the start, -1 before
        the first. In whole nanoseconds, as the stamps are: in float seconds
        0.04 - 0.03 is 0.009999999999999998, and a point at 0.01 s would go
        out one /clock sample late."""
        index = -1
        for i, t in enumerate(self.times):
            if to_ns(t) <= elapsed_ns:
                index = i
        return index

    def ended(self, elapsed_ns: int) -> bool:
        return elapsed_ns >= to_ns(self.end)


def to_ns(seconds: float) -> int:
    """A time in s as whole nanoseconds, rounded to the nearest."""
    return round(seconds * 1e9)


def stamp_ns(sec: int, nanosec: int) -> int:
    """A builtin_interfaces/Time's (sec, nanosec) as whole nanoseconds."""
    return sec * 1_000_000_000 + nanosec


def command_limits() -> dict[str, float]:
    """|value| the simulator accepts on each topic, from config/rig.yaml."""
    defaults = read_ros_parameters(config_dir() / 'rig.yaml')
    return {topic: float(defaults[limit]) for topic, (_, limit) in TOPICS.items()}


def check_profile(profile: Profile, limits: dict[str, float] | None = None) -> Profile:
    """The profile itself, or ValueError saying what is wrong with it."""
    if profile.topic not in TOPICS:
        raise ValueError(f'topic {profile.topic!r}: must be one of {", ".join(TOPICS)}')
    if not profile.times or len(profile.times) != len(profile.values):
        raise ValueError('a profile needs at least one (t, value) point')
    limit = (limits or command_limits())[profile.topic]
    unit = TOPICS[profile.topic][0]
    if profile.times[0] != 0.0:
        # Play starts at t = 0: a first point later would leave the rig on
        # whatever it had until then (and a typo in the first line, taken for
        # a header, would do exactly that).
        raise ValueError(f'the first point is at t = {profile.times[0]} s: a profile starts at '
                         't = 0 (was the line before it taken for a header?)')
    previous = -math.inf
    for t, value in zip(profile.times, profile.values):
        if not (math.isfinite(t) and t >= 0.0 and t > previous):
            raise ValueError(f't = {t} s: times must be finite, >= 0 and strictly increasing')
        if not (math.isfinite(value) and abs(value) <= limit):
            # The simulator would refuse it; better to say so before starting.
            raise ValueError(f'{profile.topic} = {value} {unit} at t = {t} s: must be finite '
                             f'with |value| <= {limit} {unit} (config/rig.yaml)')
        previous = t
    if not (math.isfinite(profile.end) and profile.end >= profile.times[-1]):
        raise ValueError(f'end = {profile.end} s: must be finite and >= the last point')
    return profile


def played_until(profile: Profile, until: float) -> Profile:
    """`profile` ending at `until` s (if that is sooner): the points from then
    on dropped, so that a run shorter than the profile ends its play too."""
    if not (math.isfinite(until) and until > 0.0):
        raise ValueError(f'until = {until} s: must be a finite time > 0')
    if until >= profile.end:
        return profile
    kept = sum(1 for t in profile.times if t < until)
    return Profile(profile.topic, profile.times[:kept], profile.values[:kept], until)


def scenario_profile(name: str) -> Profile:
    """The paper's transient `name`: its constant brake torque for its duration."""
    scenario = load_scenario(name)
    return check_profile(Profile('brake_torque', (0.0,), (scenario.params.brake_torque,),
                                 scenario.duration))


def profile_path(name: str) -> Path:
    """A path as given, or a file of config/profiles/ by name (with or without .csv)."""
    path = Path(name)
    if path.is_file():
        return path
    for candidate in (config_dir() / 'profiles' / name, config_dir() / 'profiles' / f'{name}.csv'):
        if candidate.is_file():
            return candidate
    raise ValueError(f'profile {name!r}: no such file (nor in {config_dir() / "profiles"})')


def load_profile(name: str, topic: str) -> Profile:
    path = profile_path(name)
    times, values = [], []
    header_seen = False
    with open(path, encoding='utf-8', newline='') as stream:
        lines = (line.split('#', 1)[0] for line in stream)
        for number, row in enumerate(csv.reader(lines), start=1):
            cells = [cell.strip() for cell in row if cell.strip()]
            if not cells:
                continue
            try:
                numbers = [float(cell) for cell in cells]
            except ValueError:
                if not times and not header_seen:
                    header_seen = True  # e.g. "t, value"
                    continue
                numbers = []
            if len(numbers) != 2:
                raise ValueError(f'{path}:{number}: expected "t, value", got {row}')
            times.append(numbers[0])
            values.append(numbers[1])
    if not times:
        raise ValueError(f'{path}: no (t, value) points')
    try:
        return check_profile(Profile(topic, tuple(times), tuple(values), times[-1]))
    except ValueError as error:
        raise ValueError(f'{path}: {error}') from None
