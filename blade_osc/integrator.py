"""Fixed-step integrator for the real-time loop and for batch runs.

Classic fourth-order Runge-Kutta at a fixed step. Time is t_start + k*dt
from an integer step counter, so a long real-time run never accumulates
rounding drift in t. The state lives in a preallocated list of floats that
is updated in place: for a five-element state, plain float arithmetic is
several times faster than numpy's per-call overhead.

Shaped like scipy.integrate.OdeSolver: `step()` returns None or a message,
`status` is 'running', 'finished' or 'failed', `t` and `y` read the state.

With an extension of the richer model on (params.EXTENSION_FIELDS), each
step goes to richer_model.RicherModel instead, at the same dt; with all of
them off this module's own stages run, so the paper's model is unchanged.
With couple_shaft, omega is a sixth state element (see RicherModel).
"""
from __future__ import annotations

import cmath
import math
import sys

import numpy as np

from .dynamics import Coefficients, initial_state, reactions
from .omega_law import OmegaRamp, brake_law, torque_law
from .params import RigParams
from .richer_model import RicherModel, shaft_torque

# A damped bead decays to x = 0 and, after ~1400 s of the default transient,
# into subnormal floats, where rounding parks it for good (x = -2e-322) and
# each step costs 1.5x as much (measured). Subnormal x and xdot are flushed
# to zero, as a DSP loop's flush-to-zero mode would: 1e-308 m is no state.
SMALLEST_NORMAL = sys.float_info.min


# The stages, written out per subsystem: x and z are decoupled and omega does
# not depend on the state. Each function is plain arithmetic, so it runs on
# floats (one step of the real-time loop) and on numpy arrays (all steps of a
# batch run at once, see simulate.py) alike.

def rk4_bead(x, v, w1, w2, w3, h, c: Coefficients):
    """RK4 step of x'' = f - A x' - (k2/m - omega^2) x; w1, w2, w3 are omega at
    the start, middle and end of the step."""
    damping, k2, axial = c.damping_rate, c.k2_rate, c.axial_accel
    half = 0.5 * h
    stiffness_mid = k2 - w2 * w2
    a1 = axial - damping * v - (k2 - w1 * w1) * x
    x2 = x + half * v
    v2 = v + half * a1
    a2 = axial - damping * v2 - stiffness_mid * x2
    x3 = x + half * v2
    v3 = v + half * a2
    a3 = axial - damping * v3 - stiffness_mid * x3
    x4 = x + h * v3
    v4 = v + h * a3
    a4 = axial - damping * v4 - (k2 - w3 * w3) * x4
    sixth = h / 6.0
    return (x + sixth * (v + 2.0 * (v2 + v3) + v4),
            v + sixth * (a1 + 2.0 * (a2 + a3) + a4))


def rk4_hub(z, w, h, c: Coefficients):
    """RK4 step of z'' = -(k1/m) z - g."""
    k1, g = c.k1_rate, c.gravity
    half = 0.5 * h
    b1 = -k1 * z - g
    z2 = z + half * w
    w2 = w + half * b1
    b2 = -k1 * z2 - g
    z3 = z + half * w2
    w3 = w + half * b2
    b3 = -k1 * z3 - g
    z4 = z + h * w3
    w4 = w + h * b3
    b4 = -k1 * z4 - g
    sixth = h / 6.0
    return (z + sixth * (w + 2.0 * (w2 + w3) + w4),
            w + sixth * (b1 + 2.0 * (b2 + b3) + b4))


def rk4_angle(theta, w1, w2, w3, h):
    """RK4 (Simpson's rule) for theta' = omega: exact for a piecewise-linear omega
    without a kink inside the step."""
    return theta + (h / 6.0) * (w1 + 4.0 * w2 + w3)


# Fixed-step RK4 multiplies a mode exp(lambda t) by R(lambda dt) = 1 + z + z^2/2 + z^3/6 +
# z^4/24 per step; |R| <= 1 holds on the whole left half-disk |z| <= 2.6156 (computed), so
# a rig whose damped or neutral modes stay within STABLE_REACH / dt is never amplified by
# the stepping. Past it the state is noise growing every step: k2 = 1e7 N/m at 1 kHz gave
# an end-stop "hit" 12 ms into transient I and |R_y| 22 kN (the sweep's rows, seen). This
# is stability only: well inside it RK4 still damps a fast oscillation by |R| per step
# (0.5 at 2.45); accuracy needs |lambda| dt far smaller (1e-10 here at ~0.003).
STABLE_REACH = 2.5


def step_problem(params: RigParams, dt: float, omega_max: float = 0.0) -> str | None:
    """Why fixed-step RK4 at dt would amplify a mode this rig damps or keeps, or None.

    The modes are those of x'' + A x' + (k2/m - omega^2) x = f and of z'' + (k1/m) z = -g;
    each with Re lambda <= 0 must have |lambda| dt <= STABLE_REACH. Over omega in
    [0, omega_max] the bead's oscillation is fastest at omega = 0 and its decay at
    omega_max, so those two are checked; the mode the rotation grows (x flung out) is
    never faster than the decaying one (their sum is -A <= 0). A coupled shaft trades
    speed with the bead: about an orbit at x != 0 the radial stiffness gains up to 4
    omega^2, so sqrt(k2/m + 3 omega_max^2) is checked too (omega itself can then pass
    omega_max as the bead moves in; that is not bounded here)."""
    A, K0 = params.damping_rate, params.k2 / params.mass
    modes = []
    for omega in sorted({0.0, abs(omega_max)}):
        root = cmath.sqrt(A * A / 4 - (K0 - omega * omega))
        for lam in (-A / 2 - root, -A / 2 + root):
            modes.append((lam, f'the bead at omega = {omega:g} rad/s'))
    if params.couple_shaft:
        modes.append((1j * math.sqrt(K0 + 3 * omega_max * omega_max),
                      f'the bead on the coupled shaft at omega = {abs(omega_max):g} rad/s'))
    modes.append((1j * math.sqrt(params.k1 / params.mass), 'the hub on k1'))
    lam, where = max(((lam, where) for lam, where in modes if lam.real <= 0.0),
                     key=lambda mode: abs(mode[0]))
    if abs(lam) * dt <= STABLE_REACH:
        return None
    kind = 'an oscillation' if lam.imag else 'a decay'
    return (f'{where} has {kind} at {abs(lam):.4g} 1/s (k2 = {params.k2:g} N/m, damping = '
            f'{params.damping:g} N*s/m, k1 = {params.k1:g} N/m, mass = {params.mass:g} kg): '
            f'|lambda| dt = {abs(lam) * dt:.4g} at dt = {dt:g} s, past the {STABLE_REACH:g} '
            'within which fixed-step RK4 does not amplify it')


class RigIntegrator:
    order = 4

    def __init__(self, params: RigParams, dt: float, omega_law: OmegaRamp | None = None,
                 t_bound: float = math.inf):
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f'dt = {dt} s: must be a finite number > 0')
        self.dt = dt
        self.t_bound = t_bound
        self.params = params
        self.coefficients = Coefficients.of(params)
        self.omega_law = omega_law if omega_law is not None else brake_law(params)
        self.t_start = self.omega_law.t_start
        self.step_count = 0
        # couple_shaft holds from construction, as it sets the state's length:
        # omega is then state[5], free under shaft_torque while torque-commanded
        # (the parameters' brake_torque unless a law is given) and prescribed
        # by omega_law while shaft_torque is None.
        self.coupled = params.couple_shaft
        self.shaft_torque = None
        self.state = initial_state(params)
        if self.coupled:
            self.state.append(self.omega_law.at(self.t_start)[0])
            if omega_law is None:
                self.shaft_torque = shaft_torque(params.omega0, params.brake_torque)
        self.richer = self._richer_model(params)
        self.status = 'running'
        self.message = None

    def _richer_model(self, params: RigParams) -> RicherModel | None:
        """The richer model if any extension is on or the shaft was built
        coupled. couple_shaft itself counts only from construction (the next
        reset): set live, it must not switch the stepping and the meaning of
        the rotor effort over to the richer model of a shaft still uncoupled."""
        others = set(params.extensions_on) - {'couple_shaft'}
        return RicherModel(params) if others or self.coupled else None

    @property
    def t(self) -> float:
        return self.t_start + self.step_count * self.dt

    @property
    def y(self) -> np.ndarray:
        return np.array(self.state)

    def set_params(self, params: RigParams) -> None:
        """Apply new coefficients from the next step on (the state is kept)."""
        self.params = params
        self.coefficients = Coefficients.of(params)
        self.richer = self._richer_model(params)

    def apply_brake_torque(self, brake_torque: float) -> None:
        """Torque-command the shaft from now (> 0 brakes, < 0 drives): a new
        brake law, or, for a coupled shaft, a torque it turns under."""
        omega, _ = self.omega()
        if self.coupled:
            self.shaft_torque = shaft_torque(omega, brake_torque)
            self.state[5] = omega
        else:
            self.omega_law = torque_law(omega, brake_torque, self.params.shaft_inertia, self.t)

    def prescribe_omega(self, law: OmegaRamp) -> None:
        """omega follows `law` from now (a coupled shaft too)."""
        self.omega_law = law
        self.shaft_torque = None

    def advance(self, t: float, state, h: float) -> tuple[float, ...]:
        """One RK4 step of size h from (t, state); commits nothing."""
        if self.richer is not None:
            return self.richer.advance(t, state, h, self.omega_law, self.shaft_torque)
        t_stop = self.omega_law.t_stop
        if t < t_stop < t + h:
            # omega' jumps where the law stops (a setpoint reached, a brake at
            # rest): RK4 keeps its order only on either side, so split there.
            return self._paper_step(t_stop, self._paper_step(t, state, t_stop - t),
                                    t + h - t_stop)
        return self._paper_step(t, state, h)

    def _paper_step(self, t: float, state, h: float) -> tuple[float, ...]:
        c = self.coefficients
        at = self.omega_law.at
        w1, _ = at(t)
        w2, _ = at(t + 0.5 * h)
        w3, _ = at(t + h)
        theta, x, v, z, w = state
        x, v = rk4_bead(x, v, w1, w2, w3, h, c)
        if -SMALLEST_NORMAL < x < SMALLEST_NORMAL:
            x = 0.0
        if -SMALLEST_NORMAL < v < SMALLEST_NORMAL:
            v = 0.0
        z, w = rk4_hub(z, w, h, c)
        return rk4_angle(theta, w1, w2, w3, h), x, v, z, w

    def step(self) -> str | None:
        """Advance one dt. A non-finite result is not committed: status 'failed'."""
        if self.status != 'running':
            raise RuntimeError(f'step() on a {self.status} integrator')
        new = self.advance(self.t, self.state, self.dt)
        if not all(map(math.isfinite, new)):
            self.status = 'failed'
            self.message = f'state diverged at t = {self.t:.6f} s'
            return self.message
        self.state[:] = new
        self.step_count += 1
        if self.t >= self.t_bound:
            self.status = 'finished'
        return None

    def run(self, steps: int, x_limit: float = math.inf, pinned_x: float | None = None) -> int:
        """Up to `steps` steps of step(), stopping before the first step whose
        |x| would reach x_limit or whose state would not be finite (left for
        step() and its caller to handle); returns how many were committed.
        With pinned_x, each step ends with x = pinned_x, xdot = 0 (a bead
        held at an end stop) and x_limit does not apply.

        The real-time loop's path: the same arithmetic as step() (the same
        rk4_* calls on the same omegas, so bitwise the same states, see
        test_run_equals_step), with the law, the coefficients and the state
        in local variables. step()'s per-call lookups, omega_law.at() calls
        and copies cost over half of each step (py-spy at RTF 50)."""
        if self.status != 'running':
            raise RuntimeError(f'run() on a {self.status} integrator')
        if self.richer is not None:
            raise RuntimeError('run() steps the paper model only: step() the richer one')
        # omega_law is an OmegaRamp (all laws are, omega_law.py); its at() is
        # written out below, and test_run_equals_step holds the two together.
        law, c, h = self.omega_law, self.coefficients, self.dt
        ramp_start, omega_start, rate = law.t_start, law.omega_start, law.rate
        t_stop, omega_stop = law.t_stop, law.omega_stop
        half, t_start, t_bound = 0.5 * h, self.t_start, self.t_bound
        theta, x, v, z, w = self.state
        step_count, done = self.step_count, 0
        isfinite, tiny = math.isfinite, SMALLEST_NORMAL
        while done < steps:
            t = t_start + step_count * h
            ends = t + h
            if t < t_stop < ends:  # once per law: advance() splits the step at the stop
                new_theta, new_x, new_v, new_z, new_w = self.advance(t, (theta, x, v, z, w), h)
            else:
                # omega_law.at(t), at(t + h/2) and at(t + h), written out.
                mid = t + half
                w1 = omega_stop if t >= t_stop else omega_start + rate * (t - ramp_start)
                w2 = omega_stop if mid >= t_stop else omega_start + rate * (mid - ramp_start)
                w3 = omega_stop if ends >= t_stop else omega_start + rate * (ends - ramp_start)
                new_x, new_v = rk4_bead(x, v, w1, w2, w3, h, c)
                if -tiny < new_x < tiny:  # flush subnormals, as advance() does
                    new_x = 0.0
                if -tiny < new_v < tiny:
                    new_v = 0.0
                new_z, new_w = rk4_hub(z, w, h, c)
                new_theta = rk4_angle(theta, w1, w2, w3, h)
            # One sum is non-finite if any term is (or, harmlessly, on an
            # overflow near 1e308): step() then decides that step exactly.
            if not isfinite(new_theta + new_x + new_v + new_z + new_w):
                break
            if pinned_x is not None:
                new_x, new_v = pinned_x, 0.0
            elif not abs(new_x) < x_limit:
                break
            theta, x, v, z, w = new_theta, new_x, new_v, new_z, new_w
            step_count += 1
            done += 1
            if t_start + step_count * h >= t_bound:
                self.status = 'finished'
                break
        self.state[:] = theta, x, v, z, w
        self.step_count = step_count
        return done

    def omega(self) -> tuple[float, float]:
        """(omega, omega_dot) now."""
        if self.richer is not None:
            return self.richer.shaft_motion(self.t, self.state, self.omega_law,
                                            self.shaft_torque)
        return self.omega_law.at(self.t)

    def reactions(self) -> tuple[float, float]:
        """(R_y, R_z) now, N (R_z normal to an inclined rod)."""
        return self.reactions_at(self.t, self.state)

    def reactions_at(self, t: float, state) -> tuple[float, float]:
        """(R_y, R_z) at (t, state) under this integrator's command, N: with a
        coupled shaft omega' depends on the state, so R_y = 2 m omega x' + m omega' x
        does too."""
        if self.richer is not None:
            return self.richer.reactions(t, state, self.omega_law, self.shaft_torque)
        omega, omega_dot = self.omega_law.at(t)
        return reactions(self.coefficients, omega, omega_dot, state[1], state[2], state[3])
