"""The rig as the real-time simulator runs it, without any ROS in it.

`Emulator` owns the integrator and adds what a running rig needs beyond the
paper's model: commands (brake/drive torque or an omega setpoint), validated
and counted; the end stops at x = +-L; the joint efforts; and a halt with a
reason when the state stops being finite. The simulator node only moves data
between this object and ROS, so all of this is testable without rclpy.
With the richer model on (richer_model.py) the same holds: commands go
through the integrator, which couples the shaft when couple_shaft is set.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from scipy.optimize import brentq

from .integrator import RigIntegrator, step_problem
from .omega_law import setpoint_law
from .params import RigParams, starting_law_problem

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


def rig_problem(params: RigParams, dt: float, limits: Limits) -> str | None:
    """Why the emulator cannot run this rig under these limits at step dt, or None:
    a starting law past the limits, or a mode that RK4 at dt would amplify."""
    return (starting_law_problem(params, limits.max_brake_torque, limits.max_omega)
            or _step_problem(params, dt, limits))


def _step_problem(params: RigParams, dt: float, limits: Limits) -> str | None:
    """integrator.step_problem for any omega up to max(omega0, max_omega) (a driving
    torque can spin the shaft past max_omega; that is not checked)."""
    problem = step_problem(params, dt, max(params.omega0, limits.max_omega))
    return problem and problem + ': raise integration_rate (the parameter file) or change the rig'


class Emulator:
    def __init__(self, params: RigParams, dt: float, limits: Limits | None = None):
        self.dt = dt
        self.limits = limits or Limits()
        self.params = params
        self.refused = {'brake_torque': 0, 'omega_cmd': 0}
        self.accepted = {'brake_torque': 0, 'omega_cmd': 0}
        self.end_stop_hits = 0
        # Command timeout (s of sim time, 0 = off): with no valid command for
        # that long, the rig brakes with max_brake_torque (a safe action).
        self.command_timeout = 0.0
        self.command_timeouts = 0  # how many times it fell back to the brake
        # The safety monitor's interlock (set_interlock): while engaged the rig
        # brakes with max_brake_torque and takes no command that would drive
        # or free the shaft.
        self.interlocked = False
        self.interlock_refused = 0
        self.reset()

    # -- state ---------------------------------------------------------
    def reset(self) -> None:
        """Back to t = 0, the initial state and the parameters' brake law."""
        problem = rig_problem(self.params, self.dt, self.limits)
        if problem:
            raise ValueError(problem)
        self.integrator = RigIntegrator(self.params, self.dt)
        self.mode = 'torque'
        self.command = self.params.brake_torque
        self.latched_at = 0.0  # +-L while the bead rests on an end stop
        # The end_stop mode of the hit that latched it: a halt holds until
        # reset() even if end_stop is set to bounce meanwhile ("at the next hit").
        self.halted = False
        self.t_end_stop = None
        self.failure = None
        self.last_command_step = 0  # the start's brake law counts as a command
        self.timed_out = False
        self.timed_out_at = None  # sim time of the last fall-back to the brake
        self.timed_out_after = None  # the command_timeout that made it, s
        if self.interlocked:  # a reset is no way around the interlock
            self._interlock_brake()

    @property
    def t(self) -> float:
        return self.integrator.t

    @property
    def step_count(self) -> int:
        return self.integrator.step_count

    @property
    def state(self):
        """(theta, x, xdot, z, zdot); a coupled shaft's omega is in omega()."""
        return tuple(self.integrator.state[:5])

    def omega(self) -> tuple[float, float]:
        return self.integrator.omega()

    def reactions(self) -> tuple[float, float]:
        return self.integrator.reactions()

    def efforts(self) -> tuple[float, float, float]:
        """Joint efforts: the shaft's inertia torque J_z omega' (N*m; the torque
        the command applies, without the bead's reaction torque x*R_y), the
        spring, damper and axial forces on the bead along the rod (N), and the
        hub spring force on the lift joint (N). With the richer model on: the
        torque the brake or drive applies (J_z omega' + x R_y, the same for a
        prescribed shaft), and the bead's force includes the rod's friction."""
        p = self.params
        integrator = self.integrator
        if integrator.richer is not None:
            args = (integrator.t, integrator.state, integrator.omega_law,
                    integrator.shaft_torque)
            _, x, xdot, z, _ = integrator.state[:5]
            return (integrator.richer.applied_torque(*args),
                    p.axial_force - p.k2 * x - p.damping * xdot
                    + integrator.richer.friction_force(*args),
                    -p.k1 * z)
        _, omega_dot = self.omega()
        _, x, xdot, z, _ = self.integrator.state
        return (p.shaft_inertia * omega_dot,
                p.axial_force - p.k2 * x - p.damping * xdot,
                -p.k1 * z)

    def set_params(self, params: RigParams) -> None:
        """New coefficients from the next step; initial-state fields wait for reset().
        A rig with a mode this step would amplify is refused, and the old one kept."""
        problem = _step_problem(params, self.dt, self.limits)
        if problem:
            raise ValueError(problem)
        self.params = params
        self.integrator.set_params(params)

    # -- commands -------------------------------------------------------
    def set_interlock(self, engaged: bool) -> None:
        """The safety monitor's interlock. Engaged: brake with max_brake_torque
        from now and refuse every command that would drive or free the shaft,
        so that no controller can, even for a step. Released: the brake stays
        in force until the next command, a torque command like any other, and
        the command timeout counts from the release."""
        if engaged and not self.interlocked:
            self._interlock_brake()
        elif self.interlocked and not engaged:
            self.mode = 'torque'
            # The watchdog counts from the release, even if it had fired before the
            # interlock (its brake was then the interlock's, and is now a command).
            self.last_command_step = self.step_count
            self.timed_out = False
        self.interlocked = engaged

    def _interlock_brake(self) -> None:
        brake = self.limits.max_brake_torque
        self.integrator.apply_brake_torque(brake)
        self.mode, self.command = 'interlock', brake

    def _interlock_refuses(self, topic: str, value: float) -> str | None:
        # A brake is no override: the interlock brakes harder anyway (and the
        # monitor re-sends its own, whatever its max_brake_torque); a drive,
        # a zero torque or an omega setpoint is refused while it holds.
        if not self.interlocked or (topic == 'brake_torque' and value > 0.0):
            return None
        self.interlock_refused += 1
        return (f'{topic} {value!r} refused: the safety interlock holds (the monitor\'s '
                '~/reset releases it)')

    def command_brake_torque(self, value: float) -> str | None:
        """Apply a brake (> 0) or drive (< 0) torque from now; the reason if refused."""
        limit = self.limits.max_brake_torque
        if not (isinstance(value, float) and math.isfinite(value) and abs(value) <= limit):
            self.refused['brake_torque'] += 1
            return f'brake_torque {value!r} N*m refused: must be finite with |value| <= {limit}'
        held = self._interlock_refuses('brake_torque', value)
        if held:
            return held
        self.accepted['brake_torque'] += 1
        if self.interlocked:
            return None  # a brake: the interlock's, harder, stays in force
        self.integrator.apply_brake_torque(value)
        self.mode, self.command = 'torque', value
        self._commanded()
        return None

    def command_omega(self, value: float) -> str | None:
        """Track an omega setpoint at max_angular_accel from now; the reason if refused."""
        limit = self.limits.max_omega
        if not (isinstance(value, float) and math.isfinite(value) and abs(value) <= limit):
            self.refused['omega_cmd'] += 1
            return f'omega_cmd {value!r} rad/s refused: must be finite with |value| <= {limit}'
        held = self._interlock_refuses('omega_cmd', value)
        if held:
            return held
        self.accepted['omega_cmd'] += 1
        omega, _ = self.omega()
        self.integrator.prescribe_omega(setpoint_law(omega, value, self.limits.max_angular_accel,
                                                     self.t))
        self.mode, self.command = 'omega', value
        self._commanded()
        return None

    def command_problem(self, limits: Limits) -> str | None:
        """Why new `limits` would leave the command in force out of range, or
        None. A command refused when sent must not stay integrated because a
        limit was lowered after it. The brake of a command timeout or of an
        interlock that holds is a safe action and is not checked; once the
        interlock is released its brake is a torque command like any other
        (set_interlock), so a lower max_brake_torque then waits for a new one."""
        if self.mode == 'torque' and abs(self.command) > limits.max_brake_torque:
            return (f'max_brake_torque = {limits.max_brake_torque}: the brake_torque in force, '
                    f'{self.command} N*m, would be out of range; command one within it first')
        if self.mode == 'omega' and abs(self.command) > limits.max_omega:
            return (f'max_omega = {limits.max_omega}: the omega_cmd in force, {self.command} '
                    'rad/s, would be out of range; command one within it first')
        return None

    def _commanded(self) -> None:
        self.last_command_step = self.step_count
        self.timed_out = False

    def set_command_timeout(self, seconds: float) -> None:
        """0 turns it off; otherwise counted from the last valid command (or reset)."""
        if not (math.isfinite(seconds) and seconds >= 0.0):
            raise ValueError(f'command_timeout = {seconds}: must be a finite number >= 0 s')
        self.command_timeout = seconds

    def _check_command_timeout(self) -> None:
        """Brake with max_brake_torque once no valid command came for command_timeout."""
        if self.timed_out or self.command_timeout <= 0.0 or self.interlocked:
            return  # (the interlock brakes already)
        if not self._timed_out_after(self.step_count - self.last_command_step):
            return
        brake = self.limits.max_brake_torque
        self.integrator.apply_brake_torque(brake)
        self.mode, self.command = 'timeout', brake
        self.timed_out = True
        self.timed_out_at = self.t
        self.timed_out_after = self.command_timeout
        self.command_timeouts += 1

    def set_max_angular_accel(self, value: float) -> None:
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f'max_angular_accel = {value}: must be a finite number > 0')
        self.limits.max_angular_accel = value
        if self.mode == 'omega':  # re-plan the ramp at the new slew rate
            omega, _ = self.omega()
            self.integrator.prescribe_omega(setpoint_law(omega, self.command, value, self.t))

    # -- integration ----------------------------------------------------
    def advance(self, steps: int) -> bool:
        """Integrate `steps` steps of dt; False (and `failure` set) once diverged."""
        integrator = self.integrator
        while steps > 0:
            if self.failure:
                return False
            # The paper's model goes in runs (integrator.run), up to the step
            # the command timeout fires at: free flight, or held at a stop in
            # halt mode. A step that would reach a stop or diverge, a bead on
            # a stop in bounce mode and the richer model take _step(), one
            # step at a time.
            done = 0
            if integrator.richer is None:
                chunk = min(steps, self._steps_to_timeout())
                if not self.latched_at:
                    done = integrator.run(chunk, x_limit=self.params.half_length)
                elif self.halted:
                    done = integrator.run(chunk, pinned_x=self.latched_at)
            if done == 0:
                self._step()
                done = 1
            steps -= done
            if self.command_timeout > 0.0 and not self.timed_out:
                self._check_command_timeout()  # the brake applies from this step's end
        return not self.failure

    def _timed_out_after(self, steps_since_command: int) -> bool:
        # 1e-12 s of slack: a timeout that is a whole number of steps fires
        # at that step despite rounding in steps * dt.
        return steps_since_command * self.dt >= self.command_timeout - 1e-12

    def _steps_to_timeout(self) -> int | float:
        """How many steps, up to and including the one after which
        _check_command_timeout fires (inf: it never will)."""
        if self.timed_out or self.command_timeout <= 0.0 or self.interlocked:
            return math.inf
        since = self.step_count - self.last_command_step
        steps = max(1, math.ceil((self.command_timeout - 1e-12) / self.dt) - since - 1)
        # The guess moved onto the first step the same test fires at, so
        # rounding cannot shift it.
        while not self._timed_out_after(since + steps):
            steps += 1
        while steps > 1 and self._timed_out_after(since + steps - 1):
            steps -= 1
        return steps

    def _step(self) -> None:
        integrator = self.integrator
        t_before, before = integrator.t, tuple(integrator.state)
        message = integrator.step()
        if message:
            self.failure = message
            return
        state = integrator.state
        if self.latched_at:
            if not self.halted and self._pulled_inward(integrator.t, state):
                # Resting on the stop, now pulled off it: the bead leaves at
                # the instant inside the step where the pull turned inward,
                # not at the step's end. Stepped freely from its start, it
                # would be pushed outward until then, end the step just past
                # L and count as an impact it never made.
                release = self._release_time(t_before, before)
                at_release = self._pinned(t_before, before, release)
                free = (integrator.advance(release, at_release, integrator.t - release)
                        if release < integrator.t else at_release)
                if not all(map(math.isfinite, free)):
                    self.failure = f'state diverged at t = {integrator.t:.6f} s'
                    return
                state[:] = free
                side, self.latched_at = self.latched_at, 0.0
                if not abs(free[1]) < self.params.half_length:
                    # Released in the last microseconds of the step (or at its
                    # end): it moved less than the rounding of L, so it is
                    # still on the stop, leaving it, not hitting it.
                    state[1], state[2] = side, min(free[2] * side, 0.0) * side
                    return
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
        self.halted = self.limits.end_stop == 'halt'
        state[1], state[2] = side, 0.0

    def _pulled_inward(self, t: float, state) -> bool:
        """Whether the axial forces on a bead resting at the stop at (t, state)
        point inward (and, with dry friction, exceed the static limit mu_s N)."""
        return self._pull_margin(t, state) < 0.0

    def _pull_margin(self, t: float, state) -> float:
        """Outward axial acceleration of the bead held at the stop, less what
        static friction holds (mu_s N), m/s^2: < 0 pulls it off the stop."""
        integrator = self.integrator
        side = self.latched_at
        at_stop = list(state)
        at_stop[1], at_stop[2] = side, 0.0
        if integrator.richer is not None:
            richer, args = integrator.richer, (integrator.omega_law, integrator.shaft_torque)
            accel, normal, _ = richer.free_accel(t, at_stop, *args)
            return accel * side + richer.mu_s * normal
        c = integrator.coefficients
        omega, _ = integrator.omega_law.at(t)
        return (c.axial_accel - (c.k2_rate - omega * omega) * side) * side

    def _pinned(self, t_before: float, before, t: float) -> list:
        """The state at t of a bead held at the stop since (t_before, before)."""
        state = list(self.integrator.advance(t_before, before, t - t_before)
                     if t > t_before else before)
        state[1], state[2] = self.latched_at, 0.0
        return state

    def _release_time(self, t_before: float, before) -> float:
        """When in the step from t_before the pull on the resting bead turned
        inward: it did not pull at t_before (the bead stayed), it does at the
        step's end."""
        t_after = t_before + self.dt

        def margin(t):
            return self._pull_margin(t, self._pinned(t_before, before, t))
        if not margin(t_before) > 0.0:
            return t_before
        if not margin(t_after) < 0.0:
            # The test at the step's end saw the free state (a coupled shaft's
            # omega, the hub's z); held at the stop it barely does not pull yet.
            return t_after
        return brentq(margin, t_before, t_after, xtol=1e-12)

    def counters(self) -> dict:
        return {'commands_accepted': sum(self.accepted.values()),
                'commands_refused': sum(self.refused.values()),
                'brake_torque_refused': self.refused['brake_torque'],
                'omega_cmd_refused': self.refused['omega_cmd'],
                'end_stop_hits': self.end_stop_hits,
                'command_timeouts': self.command_timeouts,
                'interlock_refused': self.interlock_refused}


class Faults:
    """Sensor faults injected into what the simulator publishes, never into
    the integrator's state: a frozen sensor (the last values published while a
    fault was on, or else those of the freeze's first publication, again with new
    stamps), a seeded fraction of dropped publications, and Gaussian
    noise of one standard deviation on every published position, velocity
    (SI units: m, rad, m/s, rad/s) and reaction force (N).

    `apply(values, exact)` takes the true published values and returns what
    to publish, or None for a dropped publication. With the same seed and the
    same sequence of calls it returns the same results (one uniform draw per
    call and, with noise on, one normal draw per value, dropped or not).
    """

    def __init__(self, freeze: bool = False, drop_fraction: float = 0.0,
                 noise_std: float = 0.0, seed: int = 0):
        self.freeze = False
        self.drop_fraction = 0.0
        self.noise_std = 0.0
        self._last = None  # what was published last, while a fault was on
        self.configure(freeze=freeze, drop_fraction=drop_fraction, noise_std=noise_std)
        self.reseed(seed)
        self.frozen_publications = 0
        self.dropped_publications = 0

    @staticmethod
    def problem(name: str, value) -> str | None:
        if name == 'freeze':
            return None if isinstance(value, bool) else f'fault_freeze = {value!r}: must be a bool'
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(value):
            return f'fault_{name} = {value!r}: must be a finite number'
        if name == 'drop_fraction' and not 0.0 <= value <= 1.0:
            return f'fault_drop_fraction = {value}: must be in [0, 1]'
        if name == 'noise_std' and value < 0.0:
            return f'fault_noise_std = {value}: must be >= 0'
        return None

    def configure(self, **changes) -> None:
        for name, value in changes.items():
            reason = self.problem(name, value)
            if reason:
                raise ValueError(reason)
        was_off = self.active() == 'none'
        for name, value in changes.items():
            setattr(self, name, bool(value) if name == 'freeze' else float(value))
        if was_off and self.active() != 'none':
            # The simulator calls apply() only while a fault is on, so what apply() saw
            # last may be from long ago (an earlier fault): forget it, and a freeze holds
            # the values of its first publication instead.
            self._last = None

    def reseed(self, seed: int) -> None:
        import random
        self.seed = int(seed)
        self._rng = random.Random(self.seed)

    def active(self) -> str:
        """'none', or the active faults, e.g. 'freeze, drop 0.1, noise 0.01'."""
        parts = (['freeze'] if self.freeze else []) \
            + ([f'drop {self.drop_fraction:g}'] if self.drop_fraction > 0.0 else []) \
            + ([f'noise {self.noise_std:g}'] if self.noise_std > 0.0 else [])
        return ', '.join(parts) or 'none'

    def apply(self, values, exact=()):
        """(noisy values, exact values) to publish, or None if dropped; `exact`
        (the efforts) are frozen and dropped with the rest, but get no noise."""
        rng = self._rng
        dropped = rng.random() < self.drop_fraction
        if self.noise_std > 0.0:
            std = self.noise_std
            published = (tuple(v + rng.gauss(0.0, std) for v in values), tuple(exact))
        else:
            published = (tuple(values), tuple(exact))
        if self.freeze and self._last is not None:
            published = self._last
            self.frozen_publications += 1
        if dropped:
            self.dropped_publications += 1
            return None
        self._last = published
        return published
