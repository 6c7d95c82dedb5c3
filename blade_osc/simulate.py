"""Batch runs: `simulate(params, t_end, dt)` returns the sampled trajectory.

The run stops where the paper stops it: the first time |x| reaches the end of
the rod, located inside the last step by re-integrating that step with a
shorter RK4 step (so the exit time is as accurate as the integrator, not
rounded to dt).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from .dynamics import reactions
from .integrator import RigIntegrator
from .omega_law import OmegaRamp
from .params import RigParams

EXIT_TIME_TOLERANCE = 1e-10  # s


@dataclass(frozen=True)
class Trajectory:
    t: np.ndarray
    x: np.ndarray
    xdot: np.ndarray
    z: np.ndarray
    zdot: np.ndarray
    theta: np.ndarray
    omega: np.ndarray
    omega_dot: np.ndarray
    R_y: np.ndarray
    R_z: np.ndarray
    t_exit: float | None  # first time |x| = half_length, or None

    def summary(self) -> dict:
        return {'t_end': float(self.t[-1]), 't_exit': self.t_exit,
                'max_abs_x': float(np.max(np.abs(self.x))),
                'max_abs_R_y': float(np.max(np.abs(self.R_y))),
                'max_abs_R_z': float(np.max(np.abs(self.R_z)))}


def simulate(params: RigParams, t_end: float, dt: float = 1e-3,
             omega_law: OmegaRamp | None = None) -> Trajectory:
    """Integrate from t = 0 to t_end (or to the exit from the rod) at step dt."""
    if not (math.isfinite(t_end) and t_end > 0.0):
        raise ValueError(f't_end = {t_end} s: must be a finite number > 0')
    if omega_law is not None and omega_law.t_start != 0.0:
        raise ValueError(f'omega_law starts at t = {omega_law.t_start} s; simulate() starts at 0')
    integrator = RigIntegrator(params, dt, omega_law)
    n_steps = int(math.ceil(t_end / dt - 1e-9))
    rows = np.empty((n_steps + 1, 5))
    rows[0] = integrator.state
    length = params.half_length
    t_exit = None
    count = n_steps + 1
    for k in range(1, n_steps + 1):
        t_before, before = integrator.t, tuple(integrator.state)
        message = integrator.step()
        if message:
            raise FloatingPointError(message)
        if abs(integrator.state[1]) >= length:
            def beyond(h):
                return abs(integrator.advance(t_before, before, h)[1]) - length
            h_exit = brentq(beyond, 0.0, dt, xtol=EXIT_TIME_TOLERANCE)
            t_exit = t_before + h_exit
            rows[k] = integrator.advance(t_before, before, h_exit)
            count = k + 1
            break
        rows[k] = integrator.state
    rows = rows[:count]
    t = dt * np.arange(count, dtype=float)
    if t_exit is not None:
        t[-1] = t_exit
    law = integrator.omega_law
    omega, omega_dot = np.array([law.at(tk) for tk in t]).T
    theta, x, xdot, z, zdot = rows.T
    R_y, R_z = reactions(integrator.coefficients, omega, omega_dot, x, xdot, z)
    return Trajectory(t, x, xdot, z, zdot, theta, omega, omega_dot,
                      np.asarray(R_y), np.asarray(R_z), t_exit)
