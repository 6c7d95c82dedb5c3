"""The rig as the real-time simulator runs it, without any ROS in it.

`Emulator` owns the integrator and adds what a running rig needs beyond the
paper's model: commands (brake/drive torque or an omega setpoint), validated
and counted; the end stops at x = +-L; the joint efforts; and a halt with a
reason when the state stops being finite. The simulator node only moves data
between this object and ROS, so all of this is testable without rclpy.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from scipy.optimize import brentq

from .dynamics import reactions
from .integrator import RigIntegrator
from .omega_law import setpoint_law, torque_law
from .params import RigParams

END_STOPS = ('halt', 'bounce')
# Below this rebound speed a bouncing bead is taken as resting on the stop, so
# bounces cannot pile up without end (Zeno) inside one step.
REST_SPEED = 1e-6  # m/s


@dataclass
class Limits:
    """What a command may ask for, and how the rig behaves at the rod's ends."""

    max_brake_torque: float = 10.0  # N*m, |brake_torque command|
    max_omega: float = 100.0  # rad/s, |omega_cmd|
    max_angular_accel: float = 1.0  # rad/s^2, slew rate for omega_cmd
    end_stop: str = 'halt'
    restitution: float = 0.5

    def __post_init__(self):
        for name in ('max_brake_torque', 'max_omega', 'max_angular_accel'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'{name} = {value}: must be a finite number > 0')
        if self.end_stop not in END_STOPS:
            raise ValueError(f'end_stop = {self.end_stop!r}: must be one of {END_STOPS}')
        if not 0.0 <= self.restitution <= 1.0:
            raise ValueError(f'restitution = {self.restitution}: must be in [0, 1]')


class Emulator:
    def __init__(self, params: RigParams, dt: float, limits: Limits | None = None):
        self.dt = dt
        self.limits = limits or Limits()
        self.params = params
        self.refused = {'brake_torque': 0, 'omega_cmd': 0}
        self.accepted = {'brake_torque': 0, 'omega_cmd': 0}
        self.end_stop_hits = 0
        self.reset()

    # -- state ---------------------------------------------------------
    def reset(self) -> None:
        """Back to t = 0, the initial state and the parameters' brake law."""
        self.integrator = RigIntegrator(self.params, self.dt)
        self.mode = 'torque'
        self.command = self.params.brake_torque
        self.latched_at = 0.0  # +-L while the bead rests on an end stop (halt)
        self.t_end_stop = None
        self.failure = None

    @property
    def t(self) -> float:
        return self.integrator.t

    @property
    def step_count(self) -> int:
        return self.integrator.step_count

    @property
    def state(self):
        """(theta, x, xdot, z, zdot)."""
        return tuple(self.integrator.state)

    def omega(self) -> tuple[float, float]:
        return self.integrator.omega()

    def reactions(self) -> tuple[float, float]:
        return self.integrator.reactions()

    def efforts(self) -> tuple[float, float, float]:
        """Joint efforts: the net torque on the shaft J_z omega' (N*m), the
        spring, damper and axial forces on the bead along the rod (N), and the
        hub spring force on the lift joint (N)."""
        p = self.params
        _, omega_dot = self.omega()
        _, x, xdot, z, _ = self.integrator.state
        return (p.shaft_inertia * omega_dot,
                p.axial_force - p.k2 * x - p.damping * xdot,
                -p.k1 * z)

    def set_params(self, params: RigParams) -> None:
        """New coefficients from the next step; initial-state fields wait for reset()."""
        self.params = params
        self.integrator.set_params(params)

    # -- commands -------------------------------------------------------
    def command_brake_torque(self, value: float) -> str | None:
        """Apply a brake (> 0) or drive (< 0) torque from now; the reason if refused."""
        limit = self.limits.max_brake_torque
        if not (isinstance(value, float) and math.isfinite(value) and abs(value) <= limit):
            self.refused['brake_torque'] += 1
            return f'brake_torque {value!r} N*m refused: must be finite with |value| <= {limit}'
        self.accepted['brake_torque'] += 1
        omega, _ = self.omega()
        self.integrator.omega_law = torque_law(omega, value, self.params.shaft_inertia, self.t)
        self.mode, self.command = 'torque', value
        return None

    def command_omega(self, value: float) -> str | None:
        """Track an omega setpoint at max_angular_accel from now; the reason if refused."""
        limit = self.limits.max_omega
        if not (isinstance(value, float) and math.isfinite(value) and abs(value) <= limit):
            self.refused['omega_cmd'] += 1
            return f'omega_cmd {value!r} rad/s refused: must be finite with |value| <= {limit}'
        self.accepted['omega_cmd'] += 1
        omega, _ = self.omega()
        self.integrator.omega_law = setpoint_law(omega, value, self.limits.max_angular_accel,
                                                 self.t)
        self.mode, self.command = 'omega', value
        return None

    def set_max_angular_accel(self, value: float) -> None:
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f'max_angular_accel = {value}: must be a finite number > 0')
        self.limits.max_angular_accel = value
        if self.mode == 'omega':  # re-plan the ramp at the new slew rate
            omega, _ = self.omega()
            self.integrator.omega_law = setpoint_law(omega, self.command, value, self.t)

    # -- integration ----------------------------------------------------
    def advance(self, steps: int) -> bool:
        """Integrate `steps` steps of dt; False (and `failure` set) once diverged."""
        for _ in range(steps):
            if self.failure:
                return False
            self._step()
        return not self.failure

    def _step(self) -> None:
        integrator = self.integrator
        t_before, before = integrator.t, tuple(integrator.state)
        message = integrator.step()
        if message:
            self.failure = message
            return
        state = integrator.state
        if self.latched_at:
            if self.limits.end_stop == 'bounce' and self._pulled_inward():
                self.latched_at = 0.0  # resting on the stop, now pulled off it
            else:
                state[1], state[2] = self.latched_at, 0.0
                return
        length = self.params.half_length
        if abs(state[1]) < length:
            return
        # The bead reached an end stop inside this step: find where, as
        # simulate() does, and never carry on as if the rod were infinite.
        def beyond(h):
            return abs(integrator.advance(t_before, before, h)[1]) - length
        h_hit = brentq(beyond, 0.0, self.dt, xtol=1e-12)
        hit = list(integrator.advance(t_before, before, h_hit))
        side = math.copysign(length, hit[1])
        self.end_stop_hits += 1
        if self.t_end_stop is None:
            self.t_end_stop = t_before + h_hit
        speed = self.limits.restitution * abs(hit[2]) if self.limits.end_stop == 'bounce' else 0.0
        if speed > REST_SPEED:
            hit[1], hit[2] = side, -math.copysign(speed, side)
            rest = integrator.advance(t_before + h_hit, hit, self.dt - h_hit)
            if abs(rest[1]) < length:
                state[:] = rest
                return
        self.latched_at = side
        state[1], state[2] = side, 0.0

    def _pulled_inward(self) -> bool:
        """Whether the axial forces on a bead resting at the stop point inward."""
        c = self.integrator.coefficients
        omega, _ = self.omega()
        side = self.latched_at
        accel = c.axial_accel - (c.k2_rate - omega * omega) * side
        return accel * side < 0.0

    def counters(self) -> dict:
        return {'commands_accepted': sum(self.accepted.values()),
                'commands_refused': sum(self.refused.values()),
                'brake_torque_refused': self.refused['brake_torque'],
                'omega_cmd_refused': self.refused['omega_cmd'],
                'end_stop_hits': self.end_stop_hits}
