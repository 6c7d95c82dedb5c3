"""An example closed-loop controller: change the shaft speed as fast as the
reaction R_y allows (the control law, without ROS; governor_node.py is the
ROS adapter, executable `governor`).

The rod pushes the bead sideways with R_y = m (2 omega xdot + omega_dot x)
(Coriolis plus angular-acceleration term). The torque on the shaft sets
omega_dot at once, omega_dot = -s tau / J_z, where s is the sense of rotation
(+1 for omega >= 0) and tau > 0 brakes (the simulator's brake_torque
convention). So at each sample, with the state (omega, x, xdot):

    R_y(tau) = C - g tau,   C = 2 m omega xdot,   g = s m x / J_z

C is what the torque cannot change within the sample; tau moves R_y along a
line of slope -g. The governor takes the band |R_y| <= (1 - margin) target,
which is an interval of tau, intersects it with [-max_torque, max_torque],
and picks the end that changes the speed fastest: the largest tau (brake
hardest) for a spin-down, the smallest (drive hardest) for a spin-up. The
margin absorbs what happens within the sample period: x, xdot and omega move,
and the command arrives late. If no torque keeps R_y in the band (the
Coriolis term alone is too large), it takes the torque that makes |R_y|
smallest. Near the goal speed the torque is capped so that one sample period
does not overshoot it (a brake stops at omega = 0 by itself).

The law is greedy: it looks one sample ahead and no further. Braking pulls
the bead inwards (less centrifugal force), and its inward speed raises the
Coriolis term, which the torque can then only offset by driving the shaft.
Where that term outgrows the band (k2 = 30 N/m at 5 rad/s with the bead at
0.8 m, say) |R_y| exceeds the target even with a margin of 0.2; such a rig
needs a controller that plans ahead (MPC). test_governor.py shows a rig where
the law holds the target and stops the shaft faster than any constant brake
that keeps it. Run with the monitor, note that (1 - margin) ry_target with
the defaults is the monitor's WARN level (warn_fraction 0.9 of ry_limit).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .scenarios import config_dir, read_ros_parameters

DIRECTIONS = ('down', 'up')


@dataclass(frozen=True)
class GovernorConfig:
    mass: float  # kg, the bead
    shaft_inertia: float  # kg*m^2, J_z
    max_torque: float  # N*m, |tau| the rig accepts (the simulator's max_brake_torque)
    ry_target: float  # N, keep |R_y| below this
    margin: float = 0.1  # aim at (1 - margin) ry_target
    direction: str = 'down'  # 'down': brake towards omega_goal; 'up': drive towards it
    omega_goal: float = 0.0  # rad/s

    def __post_init__(self):
        for name in ('mass', 'shaft_inertia', 'max_torque', 'ry_target'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'{name} = {value}: must be a finite number > 0')
        if not 0.0 <= self.margin < 1.0:
            raise ValueError(f'margin = {self.margin}: must be in [0, 1)')
        if self.direction not in DIRECTIONS:
            raise ValueError(f'direction = {self.direction!r}: must be one of {DIRECTIONS}')
        if not math.isfinite(self.omega_goal) or self.omega_goal < 0.0:
            raise ValueError(f'omega_goal = {self.omega_goal}: must be a finite number >= 0')
        if self.direction == 'up' and self.omega_goal == 0.0:
            # |omega| >= 0 always: it would be done at once.
            raise ValueError("direction 'up' needs omega_goal > 0 rad/s")

    def reached(self, omega: float) -> bool:
        """Whether |omega| has reached the goal speed."""
        if self.direction == 'down':
            return abs(omega) <= self.omega_goal
        return abs(omega) >= self.omega_goal

    def final_torque(self) -> float | None:
        """The command at the goal: torque 0, which holds the speed reached
        (the rig keeps the last command, and a brake or drive left on would
        carry the shaft past the goal), or None for a spin-down to rest,
        which the last brake holds by itself."""
        return None if self.direction == 'down' and self.omega_goal == 0.0 else 0.0


def choose_torque(config: GovernorConfig, omega: float, x: float, xdot: float,
                  period: float = 0.0) -> float:
    """The brake (> 0) or drive (< 0) torque to apply for the next sample, N*m.

    `period` is the sample period, s: with it, the torque is capped so that
    omega does not run past the goal within one period (0: no cap)."""
    c = config
    sense = -1.0 if omega < 0.0 else 1.0
    coriolis = 2.0 * c.mass * omega * xdot
    slope = sense * c.mass * x / c.shaft_inertia
    band = (1.0 - c.margin) * c.ry_target
    low, high = -c.max_torque, c.max_torque
    if slope != 0.0:
        ends = sorted(((coriolis - band) / slope, (coriolis + band) / slope))
        low, high = max(low, ends[0]), min(high, ends[1])
    elif abs(coriolis) > band:
        low, high = math.inf, -math.inf  # nothing the torque can do this sample
    if low <= high:
        torque = high if c.direction == 'down' else low
    elif slope != 0.0:
        torque = min(max(coriolis / slope, -c.max_torque), c.max_torque)  # least |R_y|
    else:
        torque = c.max_torque if c.direction == 'down' else -c.max_torque
    if period > 0.0 and c.direction == 'up':
        # A drive has no stop: cap it so that one period lands on the goal.
        torque = max(torque, -c.shaft_inertia * max(c.omega_goal - abs(omega), 0.0) / period)
    elif period > 0.0 and c.omega_goal > 0.0:
        torque = min(torque, c.shaft_inertia * max(abs(omega) - c.omega_goal, 0.0) / period)
    return torque


def reaction_y(config: GovernorConfig, omega: float, x: float, xdot: float,
               torque: float) -> float:
    """R_y, N, that `torque` gives at this state (the model the law inverts)."""
    sense = -1.0 if omega < 0.0 else 1.0
    omega_dot = -sense * torque / config.shaft_inertia
    return config.mass * (2.0 * omega * xdot + omega_dot * x)


NODE_NAME = 'blade_governor'


def parameter_defaults() -> dict:
    """The node's parameters, {name: (default, description, range or
    choices)}: here, without rclpy, so that the sim and the monitor can know
    them (node_runtime). GovernorConfig checks them together."""
    from .params import ALL_FIELDS
    rig = read_ros_parameters(config_dir() / 'rig.yaml', node_name=NODE_NAME)
    mass, inertia = ALL_FIELDS['mass'], ALL_FIELDS['shaft_inertia']
    return {
        'ry_target': (float(rig['ry_limit']), 'keep |R_y| below this, N', (1e-6, 1e9)),
        'margin': (0.1, 'aim at (1 - margin) * ry_target, in [0, 1)', (0.0, 1.0)),
        'direction': ('down', 'down: brake towards omega_goal; up: drive towards it',
                      DIRECTIONS),
        'omega_goal': (0.0, 'the shaft speed to reach, rad/s', (0.0, 1e6)),
        'max_brake_torque': (float(rig['max_brake_torque']),
                             'largest |torque| commanded, N*m', (1e-6, 1e6)),
        'mass': (float(rig['mass']), 'mass m of the bead, kg', (mass.low, mass.high)),
        'shaft_inertia': (float(rig['shaft_inertia']), 'axial moment of inertia J_z, kg*m^2',
                          (inertia.low, inertia.high)),
    }
