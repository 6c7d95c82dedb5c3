"""A richer model than the paper (issue #5): Coulomb friction with stick-slip,
an inclined rod, and a shaft that the bead's reaction acts back on.

All three are off by default (params.EXTENSION_FIELDS), and RigIntegrator
then never calls this module, so the paper's cases stay exact. With any of
them on, the rod's co-rotating frame (i along the rod, k up) gives

    x'' = f - A x' - (k2/m - omega^2) x - (g + z'') sin(incline) + F_fr/m
    z'' = -(k1/m) z - g,   theta' = omega
    R_y = m (2 omega x' + omega' x),   R_z = m (g + z'') cos(incline) = -k1 z cos(incline)

with f = axial_force/m and A = damping/m as in dynamics.py.

Incline (the paper's reading, ERRATA #24: its constant mu "models a blade
inclination"): positive incline lifts the +x end. The rod rides the hub,
which accelerates at z'', so on the rod the bead feels the effective gravity
g + z'' = -(k1/m) z: its component along the rod, -(g + z'') sin(incline),
joins the x-equation, and the rod carries its normal one, R_z = m (g + z'')
cos(incline) (m g cos(incline) for a hub at rest, 0 for a hub in free fall,
where nothing slides either). The hub moves as in the paper and does not
feel the bead: its coupling to x is left out, below. The rotation keeps the
level rod's kinematics (radius x, not x cos(incline)), as the paper's mu
does: what that leaves out is O(incline) in the normal force (the
centrifugal part m omega^2 x sin(incline)) and in the hub, which the tilted
rod would couple to x. So this is an inclined slide, not a tilted rotor.

Coulomb friction (not the paper's constant mu, ERRATA #24), with
N = hypot(R_y, R_z) the magnitude of the rod's normal reaction:
  sliding (x' != 0): F_fr = -mu_k N sign(x');
  at rest: stuck (x' = 0; the rod holds F_fr = -m a_other, a_other being
  x'' without friction) while m |a_other| <= mu_s N; past that it breaks
  away in the direction of a_other. mu_k <= mu_s, so a bead that comes to
  rest and does not stick slides back off at once: no chattering.

Coupled shaft (couple_shaft, torque-commanded): the angular momentum of shaft
and bead about the shaft, (J_z + m x^2) omega, changes only by the applied
torque tau, so
    (J_z + m x^2) omega' = tau - 2 m x x' omega      (test_richer_model derives it)
and omega is the sixth state element. tau = -brake_torque sign(omega) for a
brake, which stops the shaft at omega = 0 and holds it there (as
omega_law.torque_law does: a brake never reverses the shaft); a negative
brake_torque drives in the sense of rotation (+z from rest). With an omega
command the shaft is prescribed again and state[5] follows the law.

Each step is the integrator's RK4 at the same dt, cut where the bead's
velocity reaches zero, where a stuck bead breaks away, or where a brake
stops a coupled shaft: the point is located by re-integrating the step with
a shorter RK4 step (brentq, to EVENT_TOLERANCE), and the step goes on from
there in the new mode. An event is seen when it holds at the end of a
(sub-)step, so a velocity reversal and return within one step goes unseen.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from scipy.optimize import brentq

from .dynamics import Coefficients
from .omega_law import OmegaRamp
from .params import RigParams

EVENT_TOLERANCE = 1e-14  # s, on the location of an event inside a step
# Events located in one step before the rest of it is taken without looking
# for more (then held at rest if at rest): a bound against grazing contacts.
MAX_EVENTS = 8
STUCK = 0  # bead mode; +1 and -1 are the directions of sliding


@dataclass(frozen=True)
class ShaftTorque:
    """The torque on a coupled shaft, N*m about +z, fixed at the command."""

    torque: float
    brakes: bool  # a brake: stops the shaft at omega = 0 and holds it


def shaft_torque(omega: float, brake_torque: float) -> ShaftTorque:
    """What a brake_torque command applies to a coupled shaft turning at omega:
    the signs of omega_law.torque_law (positive brakes, negative drives)."""
    if brake_torque > 0.0:
        return ShaftTorque(0.0 if omega == 0.0 else -math.copysign(brake_torque, omega), True)
    direction = -1.0 if omega < 0.0 else 1.0
    return ShaftTorque(direction * abs(brake_torque), False)


class RicherModel:
    """Right-hand side and event-located RK4 step of the richer model.

    States are tuples (theta, x, xdot, z, zdot), plus omega when the shaft is
    coupled. `law` is the prescribed OmegaRamp and `torque` a ShaftTorque or
    None: with a six-element state and a torque, omega is free; otherwise the
    law prescribes it.
    """

    def __init__(self, params: RigParams):
        self.c = Coefficients.of(params)
        self.mu_s = params.friction_static
        self.mu_k = params.friction_kinetic
        self.friction = self.mu_s > 0.0 or self.mu_k > 0.0
        self.incline_sin = math.sin(params.incline)
        self.normal_cos = math.cos(params.incline)
        self.mass = params.mass
        self.shaft_inertia = params.shaft_inertia
        self.capped_steps = 0  # advance() calls that reached MAX_EVENTS

    # -- right-hand side ---------------------------------------------------
    def shaft_motion(self, t, s, law, torque) -> tuple[float, float]:
        """(omega, omega_dot) at (t, s)."""
        if torque is None or len(s) < 6:
            return law.at(t)
        omega = s[5]
        if torque.brakes and omega == 0.0:
            return 0.0, 0.0  # stopped and held
        x, v, m = s[1], s[2], self.mass
        return omega, (torque.torque - 2.0 * m * x * v * omega) / (self.shaft_inertia + m * x * x)

    def free_accel(self, t, s, law, torque) -> tuple[float, float, float]:
        """(a_other, N/m, omega_dot): x'' without friction and the normal
        reaction per unit mass at (t, s)."""
        c = self.c
        x, v = s[1], s[2]
        omega, omega_dot = self.shaft_motion(t, s, law, torque)
        zddot = -c.k1_rate * s[3] - c.gravity
        a = (c.axial_accel - c.damping_rate * v - (c.k2_rate - omega * omega) * x
             - (c.gravity + zddot) * self.incline_sin)
        normal = math.hypot(2.0 * omega * v + omega_dot * x,
                            (c.gravity + zddot) * self.normal_cos)
        return a, normal, omega_dot

    def rates(self, t, s, mode, law, torque) -> tuple:
        """ds/dt with the bead stuck (mode 0) or sliding in direction mode."""
        c = self.c
        omega, omega_dot = self.shaft_motion(t, s, law, torque)
        zddot = -c.k1_rate * s[3] - c.gravity
        if mode == STUCK:
            xdot = vdot = 0.0
        else:
            x, xdot = s[1], s[2]
            vdot = (c.axial_accel - c.damping_rate * xdot - (c.k2_rate - omega * omega) * x
                    - (c.gravity + zddot) * self.incline_sin)
            if self.mu_k > 0.0:
                normal = math.hypot(2.0 * omega * xdot + omega_dot * x,
                                    (c.gravity + zddot) * self.normal_cos)
                vdot -= self.mu_k * normal * mode
        if len(s) < 6:
            return omega, xdot, vdot, s[4], zddot
        return omega, xdot, vdot, s[4], zddot, omega_dot

    def rk4(self, t, s, h, mode, law, torque) -> tuple:
        """One classic RK4 step of size h in a fixed mode (the stages of integrator.py)."""
        half = 0.5 * h
        k1 = self.rates(t, s, mode, law, torque)
        k2 = self.rates(t + half, tuple(a + half * b for a, b in zip(s, k1)), mode, law, torque)
        k3 = self.rates(t + half, tuple(a + half * b for a, b in zip(s, k2)), mode, law, torque)
        k4 = self.rates(t + h, tuple(a + h * b for a, b in zip(s, k3)), mode, law, torque)
        sixth = h / 6.0
        new = tuple(a + sixth * (b1 + 2.0 * (b2 + b3) + b4)
                    for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4))
        if len(s) == 6 and torque is None:  # prescribed: omega is the law's, not integrated
            new = new[:5] + (law.at(t + h)[0],)
        return new

    # -- modes and events ----------------------------------------------------
    def rest_mode(self, t, s, law, torque) -> int:
        """STUCK, or the direction a bead at rest (s[2] = 0) slides off in."""
        a, normal, _ = self.free_accel(t, s, law, torque)
        if abs(a) <= self.mu_s * normal:
            return STUCK
        return 1 if a > 0.0 else -1

    def mode_at(self, t, s, law, torque) -> int:
        v = s[2]
        if v != 0.0 or not self.friction:
            return -1 if v < 0.0 else 1
        return self.rest_mode(t, s, law, torque)

    def _first_event(self, t, s, h, new, mode, law, torque):
        """(h_event, kind) of the earliest event inside the step (t, s) -> new of
        size h, or None. kind: 'rest' (velocity zero), 'breakaway', 'shaft_stop'."""
        def at(h_sub):
            return self.rk4(t, s, h_sub, mode, law, torque)
        found = []
        if self.friction and mode != STUCK and mode * new[2] < 0.0:
            h_lo = 0.0
            if s[2] == 0.0:  # slid off from rest: bracket away from the start
                h_lo = 0.5 * h
                while mode * at(h_lo)[2] <= 0.0:
                    h_lo *= 0.5
                    if h_lo < EVENT_TOLERANCE:
                        return 0.0, 'rest'  # a graze too short to resolve: at rest
            found.append((brentq(lambda u: at(u)[2], h_lo, h, xtol=EVENT_TOLERANCE), 'rest'))
        if self.friction and mode == STUCK:
            def margin(u, s_u):
                a, normal, _ = self.free_accel(t + u, s_u, law, torque)
                return self.mu_s * normal - abs(a)
            if margin(h, new) < 0.0:
                found.append((brentq(lambda u: margin(u, at(u)), 0.0, h, xtol=EVENT_TOLERANCE),
                              'breakaway'))
        if torque is not None and torque.brakes and len(s) == 6 and s[5] != 0.0:
            if new[5] * s[5] < 0.0:
                found.append((brentq(lambda u: at(u)[5], 0.0, h, xtol=EVENT_TOLERANCE),
                              'shaft_stop'))
        return min(found) if found else None

    def advance(self, t, state, h, law, torque) -> tuple:
        """One step of size h from (t, state), events located; commits nothing.

        A prescribed law that stops inside the step (a brake reaching omega =
        0, a setpoint reached) is split there, its ramp integrated up to the
        stop: omega' jumps there, and with friction it enters N through R_y."""
        t_stop = law.t_stop
        if (torque is None or len(state) < 6) and t < t_stop <= t + h:
            ramp = OmegaRamp(law.t_start, law.omega_start, law.rate)  # no stop
            before = self._advance(t, state, t_stop - t, ramp, torque)
            if len(before) == 6:
                before = before[:5] + (law.omega_stop,)
            return self._advance(t_stop, before, t + h - t_stop, law, torque)
        return self._advance(t, state, h, law, torque)

    def _advance(self, t, state, h, law, torque) -> tuple:
        s = tuple(state)
        elapsed = 0.0
        forced = None
        for _ in range(MAX_EVENTS):
            remaining = h - elapsed
            if remaining <= 0.0:
                return s
            mode = forced if forced is not None else self.mode_at(t + elapsed, s, law, torque)
            forced = None
            new = self.rk4(t + elapsed, s, remaining, mode, law, torque)
            event = self._first_event(t + elapsed, s, remaining, new, mode, law, torque)
            if event is None:
                return new
            h_event, kind = event
            s = self.rk4(t + elapsed, s, h_event, mode, law, torque)
            elapsed += h_event
            if kind == 'rest':
                s = s[:2] + (0.0,) + s[3:]
                forced = self.rest_mode(t + elapsed, s, law, torque)
            elif kind == 'breakaway':
                # Past the static limit by construction: slide, even if rounding
                # left the located point a hair inside it.
                a, _, _ = self.free_accel(t + elapsed, s, law, torque)
                forced = 1 if a > 0.0 else -1
            else:  # shaft_stop: the bead decides afresh (a stuck one may be past its limit)
                s = s[:5] + (0.0,)
        # A graze that keeps switching: take the rest of the step without events,
        # held if at rest (no chattering about v = 0).
        self.capped_steps += 1
        mode = STUCK if s[2] == 0.0 and self.friction else (-1 if s[2] < 0.0 else 1)
        return self.rk4(t + elapsed, s, h - elapsed, mode, law, torque)

    # -- what the rig reports ----------------------------------------------
    def reactions(self, t, s, law, torque) -> tuple[float, float]:
        """(R_y, R_z): the rod's reaction on the bead, N; R_z is normal to the
        rod in the vertical plane (vertical for a level rod)."""
        c = self.c
        x, v = s[1], s[2]
        omega, omega_dot = self.shaft_motion(t, s, law, torque)
        zddot = -c.k1_rate * s[3] - c.gravity
        return (self.mass * (2.0 * omega * v + omega_dot * x),
                self.mass * (c.gravity + zddot) * self.normal_cos)

    def friction_force(self, t, s, law, torque) -> float:
        """The rod's friction on the bead along the rod now, N."""
        if not self.friction:
            return 0.0
        a, normal, _ = self.free_accel(t, s, law, torque)
        v = s[2]
        mode = self.mode_at(t, s, law, torque)
        if v == 0.0 and mode == STUCK:
            return -self.mass * a  # holds whatever the other forces ask, up to mu_s N
        return -self.mass * self.mu_k * normal * mode

    def applied_torque(self, t, s, law, torque) -> float:
        """The torque the brake or drive applies to the shaft now, N*m:
        J_z omega' plus the bead's reaction torque x R_y."""
        _, omega_dot = self.shaft_motion(t, s, law, torque)
        r_y, _ = self.reactions(t, s, law, torque)
        return self.shaft_inertia * omega_dot + s[1] * r_y
