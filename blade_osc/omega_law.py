"""Shaft speed laws omega(t).

Every law the rig uses is a linear ramp that may end at a stop value: the
paper's brake law omega0 - (M_f/J_z) t (which stops at omega = 0: a brake never
reverses the shaft), a driving torque (no stop), a constant speed, and an
omega command tracked at a bounded angular acceleration (stops at the
setpoint). So one small class covers them, and the simulator swaps in a new
one, starting at the current time and speed, whenever a command arrives.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class OmegaRamp:
    """omega(t) = omega_start + rate (t - t_start) until it reaches omega_stop,
    then omega_stop. Times before t_start are not part of the law."""

    t_start: float
    omega_start: float
    rate: float  # rad/s^2
    omega_stop: float | None = None  # None: the ramp never ends
    t_stop: float = field(init=False)

    def __post_init__(self):
        for name in ('t_start', 'omega_start', 'rate'):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f'{name} must be finite')
        t_stop = math.inf
        if self.omega_stop is not None:
            gap = self.omega_stop - self.omega_start
            if gap == 0.0 or self.rate == 0.0:
                t_stop = self.t_start if gap == 0.0 else math.inf
            elif (gap > 0.0) == (self.rate > 0.0):
                t_stop = self.t_start + gap / self.rate
            # a ramp heading away from its stop never reaches it
        object.__setattr__(self, 't_stop', t_stop)

    def at(self, t: float) -> tuple[float, float]:
        """(omega, omega_dot) at time t."""
        if t >= self.t_stop:
            return self.omega_stop, 0.0
        return self.omega_start + self.rate * (t - self.t_start), self.rate

    def omega_array(self, t: np.ndarray) -> np.ndarray:
        """omega at every time of the array t (the vectorised at(t)[0])."""
        ramp = self.omega_start + self.rate * (t - self.t_start)
        return np.where(t >= self.t_stop, self.omega_stop if self.omega_stop is not None
                        else 0.0, ramp)

    def omega_dot_array(self, t: np.ndarray) -> np.ndarray:
        return np.where(t >= self.t_stop, 0.0, self.rate)

    def angle(self, t: float) -> float:
        """Angle turned between t_start and t, rad."""
        if t <= self.t_stop:
            span = t - self.t_start
            return span * (self.omega_start + 0.5 * self.rate * span)
        return self.angle(self.t_stop) + self.omega_stop * (t - self.t_stop)


def torque_law(omega: float, brake_torque: float, shaft_inertia: float,
               t_start: float = 0.0) -> OmegaRamp:
    """The shaft under a constant torque: positive brake_torque brakes (opposes
    the rotation and holds the shaft once stopped), negative drives it (in its
    sense of rotation, or +z from rest)."""
    magnitude = abs(brake_torque) / shaft_inertia
    if brake_torque > 0.0:
        if omega == 0.0:
            return OmegaRamp(t_start, 0.0, 0.0)
        return OmegaRamp(t_start, omega, -math.copysign(magnitude, omega), 0.0)
    direction = -1.0 if omega < 0.0 else 1.0
    return OmegaRamp(t_start, omega, direction * magnitude)


def setpoint_law(omega: float, omega_setpoint: float, max_angular_accel: float,
                 t_start: float = 0.0) -> OmegaRamp:
    """omega tracks omega_setpoint at max_angular_accel, then holds it."""
    if not max_angular_accel > 0.0:
        raise ValueError('max_angular_accel must be > 0')
    rate = math.copysign(max_angular_accel, omega_setpoint - omega)
    return OmegaRamp(t_start, omega, rate if omega_setpoint != omega else 0.0, omega_setpoint)


def brake_law(params) -> OmegaRamp:
    """The paper's law for RigParams: omega0 under the constant brake_torque."""
    return torque_law(params.omega0, params.brake_torque, params.shaft_inertia)


def time_of_angle(params, theta: float) -> float:
    """t(theta) for the paper's law (ERRATA #14): the inverse of theta(t)."""
    law = brake_law(params)
    if law.rate == 0.0:
        if params.omega0 == 0.0:
            raise ValueError('the shaft does not turn')
        return theta / params.omega0
    if law.t_stop < math.inf and theta > law.angle(law.t_stop):
        raise ValueError(f'theta = {theta} rad: the shaft stops after '
                         f'{law.angle(law.t_stop)} rad')
    # theta = omega0 t + rate t^2 / 2, root written so it does not cancel for small rate
    omega0 = params.omega0
    # max(): at the stop angle itself rounding can make the radicand -1e-16
    return 2.0 * theta / (omega0 + math.sqrt(max(0.0, omega0 * omega0 + 2.0 * law.rate * theta)))
