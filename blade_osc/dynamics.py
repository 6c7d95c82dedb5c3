"""Equations of motion of the bead in the rod's co-rotating frame.

With the rod along i, the shaft along k and omega(t) prescribed:
    x'' + (damping/m) x' + (k2/m - omega^2) x = axial_force/m
    z'' + (k1/m) z = -g
and the rod's reaction on the bead (the paper's (equadinn), ERRATA #1-5):
    R_y = 2 m omega x' + m omega' x,    R_z = m g + m z''  (= -k1 z).
The state vector is (theta, x, xdot, z, zdot); theta' = omega.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .params import RigParams


@dataclass(frozen=True)
class Coefficients:
    """The per-unit-mass coefficients the integrator uses at every stage."""

    damping_rate: float  # damping/m, 1/s
    k2_rate: float  # k2/m, 1/s^2
    k1_rate: float  # k1/m, 1/s^2
    axial_accel: float  # axial_force/m, m/s^2
    gravity: float
    mass: float

    @classmethod
    def of(cls, params: RigParams) -> 'Coefficients':
        return cls(params.damping_rate, params.k2 / params.mass,
                   params.k1 / params.mass, params.axial_accel,
                   params.gravity, params.mass)


def initial_state(params: RigParams) -> list[float]:
    return [0.0, params.x0, params.v0, params.z0, params.zdot0]


def reactions(c: Coefficients, omega: float, omega_dot: float, x: float, xdot: float,
              z: float) -> tuple[float, float]:
    """(R_y, R_z): the rod's reaction on the bead in the co-rotating frame, N."""
    zddot = -c.k1_rate * z - c.gravity
    return (c.mass * (2.0 * omega * xdot + omega_dot * x),
            c.mass * (c.gravity + zddot))


def bead_position(params: RigParams, theta: float, x: float, z: float):
    """The bead in the fixed frame (origin at the base of the shaft, z up), m."""
    return (x * math.cos(theta), x * math.sin(theta), params.shaft_height + z)
