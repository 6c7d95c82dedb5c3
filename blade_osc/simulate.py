"""Batch runs: `simulate(params, t_end, dt)` returns the sampled trajectory.

It is the real-time loop's RK4, with every step taken at once. For a linear
ODE one RK4 step is an affine map y_{n+1} = P_n y_n + g_n whose P_n and g_n
depend only on omega at the step's start, middle and end, so all maps are
computed in one vectorised pass: the bead's from rk4_bead's stages expanded
(bead_maps), the hub's from rk4_hub itself (one constant map). Chaining the
bead's maps is a lower-triangular banded linear system, which LAPACK's
triangular banded solver (dtbtrs, plain forward substitution) runs in
compiled code; the hub's constant map is chained by doubling. The result
equals stepping RigIntegrator to rounding: 1e-12 relative at 1 ms, and the
doubling's share 1e-11 over 1e5 steps (test_simulate_equals_stepping and
test_simulate_hub_doubling_stays_close_to_stepping_at_a_fine_step).

The run stops where the paper stops it: the first time |x| reaches the end of
the rod, located inside that step by re-integrating it with a shorter RK4
step, so the exit time is as accurate as the integrator, not rounded to dt.

The richer model (any of params.EXTENSION_FIELDS on) is not linear: then
simulate() steps RigIntegrator one step at a time instead, with the same
exit location. R_z is then the reaction normal to an inclined rod, and a
coupled shaft's omega comes from the state.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import lapack
from scipy.optimize import brentq

from .dynamics import Coefficients, reactions
from .integrator import RigIntegrator, rk4_angle, rk4_hub, step_problem
from .omega_law import OmegaRamp, brake_law
from .params import RigParams

# s: below RK4's own error in the exit time at 1 ms (~3e-11 s), so that is what it shows
EXIT_TIME_TOLERANCE = 1e-12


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


def bead_maps(omega_grid, omega_mid, h, c: Coefficients):
    """rk4_bead's steps as affine maps (x, v) -> P (x, v) + g, each entry an
    array over the steps, given omega at the step boundaries (one more than
    steps) and midpoints: the stages expanded (derived with sympy), so the
    maps cost half the array operations of evaluating rk4_bead once per
    column (test_bead_maps_equal_rk4_bead checks it against rk4_bead).
    Returns (p_xx, p_vx, p_xv, p_vv), (g_x, g_v)."""
    d, f = c.damping_rate, c.axial_accel
    stiffness = c.k2_rate - omega_grid * omega_grid  # a step's end is the next one's start
    s1, s2, s3 = stiffness[:-1], c.k2_rate - omega_mid * omega_mid, stiffness[1:]
    dh, hh = d * h, h * h
    s12, s23 = s1 * s2, s2 * s3
    p_xx = (1.0 + (2 * dh - dh * dh - 4) * hh / 24 * s1 + (2 * dh - 8) * hh / 24 * s2
            + hh * hh / 24 * s12)
    p_xv = h / 24 * (24 - 12 * dh + 4 * dh * dh - dh ** 3) + (2 * dh - 4) * h * hh / 24 * s2
    p_vx = -h / 24 * ((4 - 4 * dh + 2 * dh * dh - dh ** 3) * s1 + (16 - 8 * dh + 2 * dh * dh) * s2
                      + 4 * s3 + (dh - 2) * hh * s12 + dh * hh * (s1 * s3) - 2 * hh * s23)
    p_vv = ((24 - 24 * dh + 12 * dh * dh - 4 * dh ** 3 + dh ** 4) / 24
            + (6 * dh - 2 * dh * dh - 8) * hh / 24 * s2 + (2 * dh - dh * dh - 4) * hh / 24 * s3
            + hh * hh / 24 * s23)
    if f == 0.0:
        return (p_xx, p_vx, p_xv, p_vv), (0.0, 0.0)
    g_x = -f * hh / 24 * (4 * dh - dh * dh - 12 + hh * s2)
    g_v = f * h / 24 * (24 - 12 * dh + 4 * dh * dh - dh ** 3 + (dh - 2) * hh * (s2 + s3))
    return (p_xx, p_vx, p_xv, p_vv), (g_x, g_v)


def affine_map_of(step):
    """The constant affine two-state map `step(p, q) -> (p', q')` as
    ((p_of_p, q_of_p, p_of_q, q_of_q), (g_p, g_q))."""
    g = step(0.0, 0.0)
    p_of_p, q_of_p = (a - b for a, b in zip(step(1.0, 0.0), g))
    p_of_q, q_of_q = (a - b for a, b in zip(step(0.0, 1.0), g))
    return (p_of_p, q_of_p, p_of_q, q_of_q), g


def chain_constant_affine(matrix, g, start, n_steps: int):
    """Iterate one constant affine map (affine_map_of) n_steps times from
    `start` by doubling: with y_0..y_{m-1} known and the map of m steps
    (A, b), y_m..y_{2m-1} = A y_0..y_{m-1} + b, and (A, b) becomes the map
    of 2m steps. log2(n) array passes instead of a banded solve; its rounding
    grows with log2(n): within 1e-11 of stepping over 1e5 steps (test_integrator)."""
    p_of_p, q_of_p, p_of_q, q_of_q = matrix
    a = np.array([[p_of_p, p_of_q], [q_of_p, q_of_q]], dtype=float)
    b = np.array(g, dtype=float)
    y = np.empty((2, n_steps + 1))
    y[:, 0] = start
    known = 1
    while known < n_steps + 1:
        count = min(known, n_steps + 1 - known)
        y[:, known:known + count] = a @ y[:, :count] + b[:, None]
        a, b = a @ a, a @ b + b
        known += count
    return y[0], y[1]


def chain_affine_steps(matrix, g, start, n_steps: int):
    """Iterate the affine two-state maps (p, q) -> P_n (p, q) + g_n, n = 0 ..
    n_steps - 1, from `start`: matrix = (p_of_p, q_of_p, p_of_q, q_of_q) and
    g = (g_p, g_q), arrays over the steps or scalars. Returns both components
    at every step, start included."""
    p_of_p, q_of_p, p_of_q, q_of_q = matrix
    # Unknowns interleaved as p0, q0, p1, q1, ...; row 2n+2 reads
    # p_{n+1} - p_of_p p_n - p_of_q q_n = g_p and row 2n+3
    # q_{n+1} - q_of_p p_n - q_of_q q_n = g_q. In LAPACK's lower band storage
    # band[d, j] holds the matrix entry (j + d, j); Fortran order saves a copy.
    size = 2 * (n_steps + 1)
    # The diagonal is all ones: diag='U' tells LAPACK so, which then never
    # reads band[0] and skips its check for zero pivots (half the solve time).
    band = np.zeros((4, size), order='F')
    band[1, 1:-1:2] = -p_of_q
    band[2, 0:-2:2] = -p_of_p
    band[2, 1:-1:2] = -q_of_q
    band[3, 0:-2:2] = -q_of_p
    rhs = np.zeros((size, 1))
    rhs[0:2, 0] = start
    rhs[2::2, 0] = g[0]
    rhs[3::2, 0] = g[1]
    solution, info = lapack.dtbtrs(band, rhs, uplo='L', diag='U')
    if info != 0:
        raise FloatingPointError(f'dtbtrs failed with info = {info}')
    return solution[0::2, 0], solution[1::2, 0]


def exit_within_step(integrator: RigIntegrator, t_before: float, before, dt: float,
                     length: float) -> float:
    """How far into the step from (t_before, before) |x| reaches `length`, s.
    Where the step found the bead outside but this re-integration still has it
    (just) inside at the step's end (the batch solution and the stepper agree
    to ~1e-12 m), the exit is that end: brentq needs a sign change."""
    def beyond(h):
        return abs(integrator.advance(t_before, before, h)[1]) - length
    return brentq(beyond, 0.0, dt, xtol=EXIT_TIME_TOLERANCE) if beyond(dt) > 0.0 else dt


def span_problem(t_end: float, dt: float) -> str | None:
    """Why simulate() would refuse this t_end and dt, or None."""
    if not (math.isfinite(t_end) and t_end > 0.0):
        return f't_end = {t_end} s: must be a finite number > 0'
    if not (math.isfinite(dt) and 0.0 < dt <= t_end):
        return f'dt = {dt} s: must be a finite number in (0, t_end]'
    return None


def simulate(params: RigParams, t_end: float, dt: float = 1e-3,
             omega_law: OmegaRamp | None = None) -> Trajectory:
    """Integrate from t = 0 to t_end (or to the exit from the rod) at step dt,
    the last step shorter where dt does not divide t_end."""
    problem = span_problem(t_end, dt)
    if problem:
        raise ValueError(problem)
    if omega_law is not None and omega_law.t_start != 0.0:
        raise ValueError(f'omega_law starts at t = {omega_law.t_start} s; simulate() starts at 0')
    # Whole steps of dt, then, where dt does not divide t_end, one shorter
    # step onto t_end: the run ends at t_end, never past it (1e-9 of a step
    # absorbs the rounding of t_end / dt).
    n_steps = int(math.floor(t_end / dt + 1e-9))
    last_step = t_end - n_steps * dt
    if not last_step > 1e-9 * dt:
        last_step = 0.0
    law = omega_law if omega_law is not None else brake_law(params)
    # The laws are monotone ramps: their fastest omega is at an end of the run.
    problem = step_problem(params, dt, float(np.max(np.abs(law.omega_array(
        np.array([0.0, t_end]))))))
    if problem:
        raise ValueError(f'{problem}: use a smaller dt')
    if params.extensions_on:
        return simulate_stepping(params, n_steps, dt, omega_law, last_step)
    t = dt * np.arange(n_steps + 1, dtype=float)
    omega_grid = law.omega_array(t)
    w1, w2, w3 = omega_grid[:-1], law.omega_array(t[:-1] + 0.5 * dt), omega_grid[1:]
    c = Coefficients.of(params)
    maps, offsets = bead_maps(omega_grid, w2, dt, c)
    increments = rk4_angle(0.0, w1, w2, w3, dt)
    split = int(law.t_stop // dt) if 0.0 < law.t_stop < n_steps * dt else None
    if split is not None and t[split] < law.t_stop < t[split] + dt:
        # The step the law stops in, split there as RigIntegrator.advance does
        # (omega' jumps): its map is the two sub-steps' composed.
        integrator = RigIntegrator(params, dt, law)
        maps, offsets = (np.array([np.broadcast_to(entry, n_steps) for entry in group])
                         for group in (maps, offsets))
        (maps[:, split], offsets[:, split]) = affine_map_of(
            lambda x0, v0: integrator.advance(t[split], (0.0, x0, v0, 0.0, 0.0), dt)[1:3])
        increments[split] = integrator.advance(t[split], (0.0, 0.0, 0.0, 0.0, 0.0), dt)[0]
    with np.errstate(over='ignore', invalid='ignore'):
        x, xdot = chain_affine_steps(maps, offsets, (params.x0, params.v0), n_steps)
        # The hub's map does not depend on omega: one constant map.
        z, zdot = chain_constant_affine(*affine_map_of(lambda p, q: rk4_hub(p, q, dt, c)),
                                        (params.z0, params.zdot0), n_steps)
    theta = np.concatenate(([0.0], np.cumsum(increments)))
    if last_step:
        last = RigIntegrator(params, dt, law).advance(
            t[-1], (theta[-1], x[-1], xdot[-1], z[-1], zdot[-1]), last_step)
        t, theta, x, xdot, z, zdot = (np.append(a, b) for a, b in
                                      zip((t, theta, x, xdot, z, zdot), (t_end,) + last))
        omega_grid = law.omega_array(t)

    outside = np.flatnonzero(~(np.abs(x) < params.half_length))  # NaN counts as outside
    t_exit = None
    count = t.size
    if outside.size:
        k = int(outside[0])
        if not (np.isfinite(x[k]) and np.isfinite(xdot[k])):
            raise FloatingPointError(f'state diverged at t = {t[k]:.6f} s')
        integrator = RigIntegrator(params, dt, law)
        before = (theta[k - 1], x[k - 1], xdot[k - 1], z[k - 1], zdot[k - 1])
        t_before = t[k - 1]

        h_exit = exit_within_step(integrator, t_before, before, t[k] - t_before,
                                  params.half_length)
        t_exit = t_before + h_exit
        theta[k], x[k], xdot[k], z[k], zdot[k] = integrator.advance(t_before, before, h_exit)
        t[k] = t_exit
        count = k + 1
    if not (np.all(np.isfinite(z[:count])) and np.all(np.isfinite(xdot[:count]))):
        raise FloatingPointError('state diverged')
    t, x, xdot, z, zdot, theta = (a[:count].copy() for a in (t, x, xdot, z, zdot, theta))
    omega = omega_grid if t_exit is None else law.omega_array(t)
    omega_dot = law.omega_dot_array(t)
    R_y, R_z = reactions(c, omega, omega_dot, x, xdot, z)
    return Trajectory(t, x, xdot, z, zdot, theta, omega, omega_dot,
                      np.asarray(R_y), np.asarray(R_z), t_exit)


def simulate_stepping(params: RigParams, n_steps: int, dt: float,
                      omega_law: OmegaRamp | None = None, last_step: float = 0.0) -> Trajectory:
    """n_steps steps of RigIntegrator one by one (the richer model's path of
    simulate()), then one of last_step if it is > 0, ending at the first
    |x| = half_length as simulate() does."""
    integrator = RigIntegrator(params, dt, omega_law)
    richer = integrator.richer  # not None: an extension is on
    length = params.half_length
    t, rows, omegas, reaction_rows = [], [], [], []

    def record(t_now, state):
        args = (t_now, state, integrator.omega_law, integrator.shaft_torque)
        t.append(t_now)
        rows.append(tuple(state[:5]))
        omegas.append(richer.shaft_motion(*args))
        reaction_rows.append(richer.reactions(*args))
    record(integrator.t, integrator.state)
    t_exit = None
    for k in range(n_steps + (last_step > 0.0)):
        t_before, before = integrator.t, tuple(integrator.state)
        h = dt if k < n_steps else last_step
        if k < n_steps:
            if integrator.step():
                raise FloatingPointError(integrator.message)
            t_after, after = integrator.t, integrator.state
        else:
            t_after, after = t_before + h, integrator.advance(t_before, before, h)
            if not all(map(math.isfinite, after)):
                raise FloatingPointError(f'state diverged at t = {t_before:.6f} s')
        if abs(after[1]) < length:
            record(t_after, after)
            continue
        h_exit = exit_within_step(integrator, t_before, before, h, length)
        t_exit = t_before + h_exit
        record(t_exit, integrator.advance(t_before, before, h_exit))
        break
    theta, x, xdot, z, zdot = (np.array(column) for column in zip(*rows))
    omega, omega_dot = (np.array(column) for column in zip(*omegas))
    R_y, R_z = (np.array(column) for column in zip(*reaction_rows))
    return Trajectory(np.array(t), x, xdot, z, zdot, theta, omega, omega_dot, R_y, R_z, t_exit)
