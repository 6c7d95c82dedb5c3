"""The physics core (RK4 integrator, simulate(), omega laws) against an
independent reference: scipy's DOP853 at rtol = 1e-13 on a right-hand side
written here from the equations of motion, not taken from blade_osc.

    x'' + (damping/m) x' + (k2/m - omega^2) x = axial_force/m
    z'' + (k1/m) z = -g,   theta' = omega
    omega = omega0 - (M_f/J_z) t, held at 0 once reached when M_f > 0
    R_y = m (2 omega x' + omega' x),   R_z = m g + m z''

Tolerances are absolute and stated at each assertion.
"""
import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from blade_osc import load_scenario, RigParams
from blade_osc.integrator import RigIntegrator
from blade_osc.omega_law import brake_law, OmegaRamp, time_of_angle, torque_law
from blade_osc.simulate import simulate
from rig_variants import heavier

RTOL, ATOL = 1e-13, 1e-15
DAMPINGS = (0.0, 0.5, 1.0, 2.0)
TOL_STATE = 1e-10  # max abs error vs the reference at dt = 1e-3 (measured: 8.1e-11, zdot)
TOL_X = 5e-11  # the README's 'to <= 4e-11 in x' (measured: 3.8e-11)
TOL_EXIT = 5e-11  # s, exit time at dt = 1e-3 (measured: 2.7e-11, transient III at A = 0)


# -- independent reference ------------------------------------------------------

def omega_ref(p, t):
    """The paper's law, written out: omega0 - (M_f/J_z) t, stopping at 0 when braking."""
    w = p.omega0 - p.brake_torque / p.shaft_inertia * t
    return max(w, 0.0) if p.brake_torque > 0.0 else w


def omega_dot_ref(p, t):
    if p.brake_torque > 0.0 and t >= p.omega0 * p.shaft_inertia / p.brake_torque:
        return 0.0
    return -p.brake_torque / p.shaft_inertia


def theta_ref(p, t):
    """Closed-form angle of the law."""
    rate = -p.brake_torque / p.shaft_inertia
    if p.brake_torque > 0.0:
        t_stop = p.omega0 / -rate
        if t > t_stop:
            return p.omega0 * t_stop + 0.5 * rate * t_stop ** 2
    return p.omega0 * t + 0.5 * rate * t * t


class Reference:
    """DOP853 solution on [0, t_end], split at the brake stop (where omega has a
    kink) so that the error control never has to step across it. With
    exit=True it stops at the first |x| = half_length (terminal event)."""

    def __init__(self, p, t_end, exit=False):
        m, L = p.mass, p.half_length

        def rhs(t, y):
            _, x, v, z, w = y
            om = omega_ref(p, t)
            return [om, v, (p.axial_force - p.damping * v - (p.k2 - m * om * om) * x) / m,
                    w, -p.k1 / m * z - p.gravity]

        def leaves(t, y):
            return abs(y[1]) - L
        leaves.terminal = True
        leaves.direction = 1.0

        breaks = [0.0]
        if p.brake_torque > 0.0:
            t_stop = p.omega0 * p.shaft_inertia / p.brake_torque
            if 0.0 < t_stop < t_end:
                breaks.append(t_stop)
        breaks.append(t_end)
        y = [0.0, p.x0, p.v0, p.z0, p.zdot0]
        self.segments = []
        self.t_exit = None
        self.y_exit = None
        for t0, t1 in zip(breaks[:-1], breaks[1:]):
            sol = solve_ivp(rhs, (t0, t1), y, method='DOP853', rtol=RTOL, atol=ATOL,
                            dense_output=True, events=[leaves] if exit else None)
            assert sol.success, sol.message
            self.segments.append((t0, sol.t[-1], sol.sol))
            if exit and sol.t_events[0].size:
                self.t_exit = float(sol.t_events[0][0])
                self.y_exit = sol.y_events[0][0]
                break
            y = sol.y[:, -1]
        self.t_end = self.segments[-1][1]

    def __call__(self, t):
        t = np.asarray(t, dtype=float)
        out = np.empty((5, t.size))
        for i, (t0, t1, sol) in enumerate(self.segments):
            sel = (t >= t0) if i else np.ones(t.size, bool)
            if i + 1 < len(self.segments):
                sel &= t < t1
            if sel.any():
                out[:, sel] = sol(t[sel])
        return out


def params(name, **changes):
    return load_scenario(name, **changes).params


def max_errors(traj, ref):
    y = ref(traj.t)
    return {name: float(np.max(np.abs(getattr(traj, name) - y[i])))
            for i, name in enumerate(('theta', 'x', 'xdot', 'z', 'zdot'))}


# -- simulate() vs the reference ------------------------------------------------

def test_scenarios_are_the_ones_these_tests_assume():
    # (k2, brake_torque, damping, axial_force, x0, v0); the rest is the paper's sample data
    expected = {'transient_i': (10.0, 0.3, 1.0, 0.0, 0.0, 1.0),
                'transient_ii': (8.0, 0.3, 1.0, 0.0, 0.0, 1.0),
                'transient_iii': (30.0, -0.3, 1.0, 0.0, 0.0, 1.0),
                'transient_iv': (8.0, -0.3, 1.0, 0.0, 0.0, 1.0),
                'transient_v': (10.0, 0.0, 1.0, 0.0, 0.0, 1.0),
                'forced': (10.0, 0.3, 1.0, 1.0, 0.0, 1.0)}
    for name, values in expected.items():
        p = params(name)
        assert (p.k2, p.brake_torque, p.damping, p.axial_force, p.x0, p.v0) == values, name
        assert p.replace(k2=10.0, brake_torque=0.3, axial_force=0.0) == RigParams()


@pytest.mark.parametrize('heavy', [False, True])
@pytest.mark.parametrize('damping', DAMPINGS)
@pytest.mark.parametrize('name', ['transient_i', 'transient_ii', 'transient_iii',
                                  'transient_v', 'forced'])
def test_simulate_matches_dop853(name, damping, heavy):
    """heavy: the scenario with a 2.5 kg bead on a 2 kg m^2 shaft (heavier), the
    reference's m and J_z with it."""
    p = params(name, damping=damping)
    p = heavier(p) if heavy else p
    traj = simulate(p, 10.0, 1e-3)
    ref = Reference(p, 10.0, exit=True)
    # Same exit decision; where both leave the rod, the same exit time.
    if ref.t_exit is None:
        assert traj.t_exit is None
        assert traj.t[-1] == pytest.approx(10.0, abs=1e-12)
    else:
        assert traj.t_exit is not None
        assert abs(traj.t_exit - ref.t_exit) <= TOL_EXIT
    errors = max_errors(traj, ref)
    for key, error in errors.items():
        assert error <= TOL_STATE, (key, errors)
    assert errors['x'] <= TOL_X, errors


def test_transient_v_undamped_is_sin_t():
    """q = 0, A = 0, k2/m - omega0^2 = 1, x0 = 0, v0 = 1: x = sin t exactly (ERRATA #23).
    It touches |x| = L at pi/2 without crossing it: no exit."""
    p = params('transient_v', damping=0.0)
    traj = simulate(p, 10.0, 1e-3)
    assert traj.t_exit is None
    assert np.max(np.abs(traj.x - np.sin(traj.t))) <= 1e-9
    assert np.max(np.abs(traj.xdot - np.cos(traj.t))) <= 1e-9


def convergence_errors(dts):
    p = params('transient_i')
    ref = Reference(p, 10.0)
    return [max_errors(simulate(p, 10.0, dt), ref)['x'] for dt in dts]


def test_observed_order_is_four():
    dts = [0.04, 0.02, 0.01, 0.005]
    errors = convergence_errors(dts)
    # The finest error must stay well above the reference's own accuracy.
    assert min(errors) > 1e-11, errors
    order = np.polyfit(np.log(dts), np.log(errors), 1)[0]
    assert 3.7 <= order <= 4.3, (order, errors)
    # and each halving on its own
    local = [math.log2(a / b) for a, b in zip(errors, errors[1:])]
    assert all(3.5 <= o <= 4.5 for o in local), local


# -- exit from the rod ----------------------------------------------------------

@pytest.mark.parametrize('v0', [1.0, -1.0])
@pytest.mark.parametrize('damping', DAMPINGS)
@pytest.mark.parametrize('half_length', [1.0, 0.6])
def test_exit_time_matches_event_location(damping, v0, half_length):
    """half_length 0.6: the exit is at |x| = L, not 1 m."""
    p = params('transient_iv', damping=damping, v0=v0, half_length=half_length)
    ref = Reference(p, 10.0, exit=True)
    assert ref.t_exit is not None
    side = math.copysign(p.half_length, v0)
    assert ref.y_exit[1] == pytest.approx(side, abs=1e-12)
    for dt in (1e-3, 1e-2):
        traj = simulate(p, 10.0, dt)
        assert traj.t_exit is not None
        # measured: 1.0e-11 s at 1 ms, 2.3e-10 s at 10 ms
        assert abs(traj.t_exit - ref.t_exit) <= (TOL_EXIT if dt == 1e-3 else 1e-9), \
            (dt, traj.t_exit, ref.t_exit)
        # The trajectory ends at the exit, on the correct end of the rod.
        assert traj.t[-1] == traj.t_exit
        assert abs(traj.x[-1] - side) <= 1e-9
        assert np.all(np.abs(traj.x[:-1]) < p.half_length)
        # the sample before the exit is the last full step
        assert traj.t[-2] < traj.t_exit <= traj.t[-2] + dt
        # the exit row agrees with the reference state at the reference exit time
        assert np.max(np.abs(np.array([traj.theta[-1], traj.x[-1], traj.xdot[-1], traj.z[-1],
                                       traj.zdot[-1]]) - ref.y_exit)) <= 1e-6


def test_no_exit_for_transient_i():
    traj = simulate(params('transient_i'), 10.0, 1e-3)
    assert traj.t_exit is None
    assert traj.t.size == 10001
    assert np.max(np.abs(traj.x)) < 1.0


# -- reactions ------------------------------------------------------------------

def away_from_the_stop(p, t):
    """omega_dot is discontinuous at a brake's stop: the samples to compare it at."""
    if p.brake_torque <= 0.0:
        return np.ones(t.size, bool)
    return np.abs(t - p.omega0 * p.shaft_inertia / p.brake_torque) > 1e-9


@pytest.mark.parametrize('heavy', [False, True])
@pytest.mark.parametrize('name,t_end', [('transient_i', 15.0), ('transient_ii', 10.0),
                                        ('transient_iii', 10.0), ('transient_iv', 10.0),
                                        ('transient_v', 10.0), ('forced', 10.0)])
def test_reactions_match_reference(name, t_end, heavy):
    """heavy: also Mars's gravity, which no formula may take for 9.81."""
    p = params(name, z0=0.05, zdot0=-0.3)
    p = heavier(p).replace(gravity=3.71) if heavy else p
    traj = simulate(p, t_end, 1e-3)
    ref = Reference(p, t_end, exit=True)
    theta, x, xdot, z, zdot = ref(traj.t)
    omega = np.array([omega_ref(p, t) for t in traj.t])
    omega_dot = np.array([omega_dot_ref(p, t) for t in traj.t])
    zddot = -p.k1 / p.mass * z - p.gravity
    R_y = p.mass * (2.0 * omega * xdot + omega_dot * x)
    R_z = p.mass * p.gravity + p.mass * zddot
    keep = away_from_the_stop(p, traj.t)
    assert np.max(np.abs(traj.omega - omega)) <= 1e-12
    assert np.max(np.abs(traj.omega_dot[keep] - omega_dot[keep])) <= 1e-12
    assert np.max(np.abs(traj.R_y[keep] - R_y[keep])) <= 1e-8
    assert np.max(np.abs(traj.R_z - R_z)) <= 1e-8


def test_vertical_reaction_starts_at_zero():
    """ERRATA #5: with z0 = zdot0 = 0 the bead starts in free fall, R_z(0) = 0
    (not the printed m g), and R_z = m g (1 - cos(w t)) in [0, 2 m g]."""
    p = params('transient_i')
    traj = simulate(p, 10.0, 1e-3)
    assert abs(traj.R_z[0]) <= 1e-12
    wbar = math.sqrt(p.k1 / p.mass)
    assert np.max(np.abs(traj.R_z - p.mass * p.gravity * (1 - np.cos(wbar * traj.t)))) <= 1e-8


# -- omega laws -----------------------------------------------------------------

def test_brake_law_stops_at_zero_and_stays():
    p = params('transient_i')  # q = 0.1 1/s: omega reaches 0 at t = 10 s
    traj = simulate(p, 15.0, 1e-3)
    before, after = traj.t < 10.0 - 1e-9, traj.t > 10.0 + 1e-9
    assert np.all(traj.omega >= 0.0)
    assert np.max(np.abs(traj.omega[before] - (3.0 - 0.3 * traj.t[before]))) <= 1e-12
    assert np.all(traj.omega_dot[before] == -0.3)
    assert np.all(traj.omega[after] == 0.0)
    assert np.all(traj.omega_dot[after] == 0.0)
    # the shaft holds: theta stays at omega0^2 J_z / (2 M_f) = 15 rad
    assert np.max(np.abs(traj.theta[after] - 15.0)) <= 1e-9
    # and the bead keeps following the reference across the stop
    errors = max_errors(traj, Reference(p, 15.0))
    assert max(errors.values()) <= 2e-10, errors  # over 15 s (measured: 1.2e-10, zdot)


@pytest.mark.parametrize('law', [OmegaRamp(0.0, 3.0, -0.3, 0.0), OmegaRamp(0.5, 3.0, -3.7, 0.5),
                                 OmegaRamp(0.0, 1.0, 2.0, 4.0), OmegaRamp(0.25, 3.0, 0.0),
                                 OmegaRamp(0.0, 2.0, 1.5)])
def test_the_array_forms_of_a_law_equal_at_at_every_time_the_stop_included(law):
    """simulate() and the reactions use omega_array / omega_dot_array; the
    integrator at(). At the stop instant itself both must say stopped (at 10 s
    transient I's omega' would be -0.3 and R_y -3e-4 N instead of 0)."""
    stop = law.t_stop if math.isfinite(law.t_stop) else 1.0
    t = np.array(sorted({law.t_start, stop, np.nextafter(stop, -np.inf), stop + 1e-3,
                         law.t_start + 0.1, stop + 5.0}))
    omega, omega_dot = zip(*(law.at(value) for value in t))
    assert np.array_equal(law.omega_array(t), np.array(omega, dtype=float))
    assert np.array_equal(law.omega_dot_array(t), np.array(omega_dot, dtype=float))


def test_a_setpoint_law_needs_a_positive_acceleration():
    from blade_osc.omega_law import setpoint_law
    for accel in (0.0, -1.0, math.nan):
        with pytest.raises(ValueError, match='max_angular_accel must be > 0'):
            setpoint_law(1.0, 2.0, accel)
    assert setpoint_law(1.0, 2.0, 0.5).t_stop == 2.0


def test_brake_from_negative_speed_stops_at_zero():
    law = torque_law(-2.0, 1.0, 0.5)  # brakes at 2 rad/s^2 towards 0 from below
    assert law.at(0.5) == (-1.0, 2.0)
    assert law.t_stop == pytest.approx(1.0)
    for t in (1.0, 1.5, 100.0):
        assert law.at(t) == (0.0, 0.0)


def test_braking_a_stopped_shaft_holds_it():
    law = torque_law(0.0, 1.0, 1.0, t_start=3.0)
    assert law.at(3.0) == (0.0, 0.0) and law.at(50.0) == (0.0, 0.0)


def test_driving_torque_has_no_stop():
    p = params('transient_iii')  # brake_torque = -0.3: drives
    law = brake_law(p)
    assert law.t_stop == math.inf
    for t in (0.0, 10.0, 1e3, 1e6):
        omega, omega_dot = law.at(t)
        assert omega == pytest.approx(3.0 + 0.3 * t, rel=1e-14)
        assert omega_dot == 0.3
    # from rest a drive turns the shaft towards +z; from a negative speed it speeds it up
    assert torque_law(0.0, -1.0, 2.0).at(4.0) == (2.0, 0.5)
    assert torque_law(-1.0, -1.0, 1.0).at(2.0) == (-3.0, -1.0)
    traj = simulate(p, 10.0, 1e-3)
    assert np.all(np.diff(traj.omega) > 0.0)


@pytest.mark.parametrize('name,t_end', [('transient_i', 15.0), ('transient_iii', 10.0),
                                        ('transient_v', 10.0), ('forced', 10.0)])
def test_theta_matches_analytic_angle(name, t_end):
    p = params(name)
    traj = simulate(p, t_end, 1e-3)
    law = brake_law(p)
    expected = np.array([theta_ref(p, t) for t in traj.t])
    assert np.max(np.abs(traj.theta - expected)) <= 1e-9
    assert np.max(np.abs(np.array([law.angle(t) for t in traj.t]) - expected)) <= 1e-12


@pytest.mark.parametrize('changes', [
    {},  # transient I: brakes, q = 0.1
    {'brake_torque': -0.3},  # q < 0 (ERRATA #14)
    {'brake_torque': 0.0},  # q = 0: t = theta/omega0
    {'brake_torque': 1e-12},  # tiny q: the root must not cancel
    {'omega0': 0.0, 'brake_torque': -2.0},  # driven from rest
])
def test_time_of_angle_inverts_angle(changes):
    p = RigParams(**changes)
    law = brake_law(p)
    t_max = min(law.t_stop, 50.0)
    for t in np.linspace(0.0, t_max, 101)[1:]:
        t_back = time_of_angle(p, theta_ref(p, t))
        assert t_back == pytest.approx(t, rel=1e-12, abs=1e-12)


def test_time_of_angle_refuses_unreachable_angles():
    p = RigParams()  # stops after 15 rad
    with pytest.raises(ValueError, match='stops'):
        time_of_angle(p, 15.0 + 1e-6)
    with pytest.raises(ValueError):
        time_of_angle(RigParams(omega0=0.0, brake_torque=0.0), 1.0)


def test_time_of_angle_at_the_stop_angle():
    """The stop angle itself is reachable; for these parameters the rounding in
    omega0^2 + 2 rate theta makes it slightly negative (math domain error)."""
    p = RigParams(omega0=13.354740100499315, brake_torque=74.97719980989785,
                  shaft_inertia=5.158720612679161)
    law = brake_law(p)
    assert time_of_angle(p, law.angle(law.t_stop)) == pytest.approx(law.t_stop, rel=1e-6)


# -- RigIntegrator --------------------------------------------------------------

def test_divergence_fails_without_committing():
    # omega0 = 1e4 rad/s with no spring: x grows like exp(1e4 t) and overflows
    p = RigParams(omega0=1e4, k2=0.0, brake_torque=0.0, damping=0.0)
    integ = RigIntegrator(p, 1e-3)
    last = list(integ.state)
    for _ in range(10_000):
        if integ.step():
            break
        last = list(integ.state)
    assert integ.status == 'failed'
    assert isinstance(integ.message, str) and 'diverged' in integ.message
    assert all(map(math.isfinite, integ.state))
    assert integ.state == last
    assert 0 < integ.step_count < 10_000
    assert integ.t == integ.step_count * 1e-3
    with pytest.raises(RuntimeError):
        integ.step()


@pytest.mark.parametrize('value', [math.nan, math.inf])
@pytest.mark.parametrize('field', ['damping_rate', 'k2_rate', 'k1_rate', 'axial_accel',
                                   'gravity'])
def test_non_finite_coefficient_fails_the_step(field, value):
    integ = RigIntegrator(RigParams(), 1e-3)
    for _ in range(5):
        assert integ.step() is None
    before = list(integ.state)
    integ.coefficients = dataclasses.replace(integ.coefficients, **{field: value})
    message = integ.step()
    assert message and integ.message == message
    assert integ.status == 'failed'
    assert integ.state == before
    assert integ.step_count == 5


def test_time_is_step_count_times_dt():
    dt = 1e-3
    integ = RigIntegrator(RigParams(), dt)
    accumulated = 0.0
    for k in range(1, 10 ** 6 + 1):
        integ.step()
        accumulated += dt
    assert integ.step_count == 10 ** 6
    assert integ.t == 1000.0
    # what a "t += dt" clock would have read instead
    assert abs(accumulated - 1000.0) > 1e-10


def test_time_starts_at_the_law_start():
    law = OmegaRamp(t_start=0.25, omega_start=3.0, rate=0.0)
    integ = RigIntegrator(RigParams(), 0.1, omega_law=law)
    for k in range(1, 1001):
        integ.step()
        assert integ.t == 0.25 + k * 0.1


def test_t_bound_finishes():
    integ = RigIntegrator(RigParams(), 0.1, t_bound=1.0)
    for _ in range(10):
        integ.step()
    assert integ.status == 'finished'
    with pytest.raises(RuntimeError):
        integ.step()


@pytest.mark.parametrize('dt', [0.0, -1e-3, math.nan, math.inf])
def test_bad_dt_refused(dt):
    with pytest.raises(ValueError):
        RigIntegrator(RigParams(), dt)


def test_set_params_applies_from_next_step():
    p1, p2 = RigParams(), RigParams(k2=20.0, damping=0.2, k1=3.0, axial_force=0.5)
    a = RigIntegrator(p1, 1e-3)
    for _ in range(100):
        a.step()
    at_switch = list(a.state)
    a.set_params(p2)
    assert a.state == at_switch and a.step_count == 100  # nothing changes until a step
    # b: an integrator that had p2 all along, started from a's state at the switch
    b = RigIntegrator(p2, 1e-3, omega_law=a.omega_law)
    b.state[:] = at_switch
    b.step_count = 100
    c = RigIntegrator(p1, 1e-3)  # never switched
    for _ in range(100):
        c.step()
    for _ in range(50):
        a.step()
        b.step()
        c.step()
        assert a.state == b.state
    assert abs(a.state[1] - c.state[1]) > 1e-6 and abs(a.state[3] - c.state[3]) > 1e-6


@pytest.mark.parametrize('name', ['transient_i', 'transient_iv', 'forced'])
def test_simulate_equals_stepping(name):
    """simulate() chains the bead's RK4 maps in one banded solve and the hub's
    constant map by doubling; it must be the same numbers as stepping
    RigIntegrator, to rounding (1e-12 relative here)."""
    from blade_osc.integrator import RigIntegrator
    p = load_scenario(name).params
    trajectory = simulate(p, 3.0, 1e-3)
    integrator = RigIntegrator(p, 1e-3)
    steps = len(trajectory.t) - 1 - (trajectory.t_exit is not None)
    rows = [tuple(integrator.state)]
    for _ in range(steps):
        integrator.step()
        rows.append(tuple(integrator.state))
    theta, x, xdot, z, zdot = np.array(rows).T
    n = len(rows)
    for stepped, batch in ((theta, trajectory.theta), (x, trajectory.x), (xdot, trajectory.xdot),
                           (z, trajectory.z), (zdot, trajectory.zdot)):
        scale = np.max(np.abs(stepped)) + 1e-300
        assert np.max(np.abs(stepped - batch[:n])) <= 1e-12 * scale


# Measured at dt = 1 ms, 201 samples each: <= 3.7e-11 m in x and 6.1e-11 m/s in x'
# (transient III, damping 0; the others <= 2e-11); a 5 ms step gives ~2e-8 there.
TOL_CLOSED_FORM_X, TOL_CLOSED_FORM_V = 1e-10, 2e-10


@pytest.mark.parametrize('name,damping,heavy',
                         [(name, damping, False) for name in
                          ('transient_i', 'transient_ii', 'transient_iii', 'transient_iv',
                           'transient_v', 'forced') for damping in DAMPINGS]
                         + [(name, 1.0, True) for name in ('transient_i', 'transient_iv',
                                                           'forced')])
def test_simulate_matches_the_closed_form(name, damping, heavy):
    """The issue's anchor: simulate() at dt = 1 ms against the paper's closed form
    (mpmath) over each transient's span on the rod (to its exit, if any), in x, x'
    and R_y. R_y is formed here from the closed form's x, x' and the law written
    above (omega_ref), so a wrong reaction formula in blade_osc cannot hide."""
    from blade_osc.closed_form import closed_form
    p = params(name, damping=damping)
    p = heavier(p) if heavy else p
    trajectory = simulate(p, 10.0, 1e-3)
    pick = slice(None, None, 50)  # 201 points over 10 s; mpmath costs ~ms each
    t = trajectory.t[pick]
    x, xdot = closed_form(p, t)
    assert np.max(np.abs(trajectory.x[pick] - x)) <= TOL_CLOSED_FORM_X
    assert np.max(np.abs(trajectory.xdot[pick] - xdot)) <= TOL_CLOSED_FORM_V
    omega = np.array([omega_ref(p, time) for time in t])
    omega_dot = np.array([omega_dot_ref(p, time) for time in t])
    R_y = p.mass * (2.0 * omega * xdot + omega_dot * x)
    keep = away_from_the_stop(p, t)
    # |R_y error| <= m (2 |omega| TOL_V + |omega_dot| TOL_X), |omega| <= 6 rad/s here.
    assert np.max(np.abs(trajectory.R_y[pick][keep] - R_y[keep])) <= p.mass * 3e-9


def test_bead_position_in_the_fixed_frame():
    from blade_osc.dynamics import bead_position
    p = load_scenario('transient_i').params
    trajectory = simulate(p, 2.0, 1e-3)
    k = 1234
    X, Y, Z = bead_position(p, trajectory.theta[k], trajectory.x[k], trajectory.z[k])
    assert math.hypot(X, Y) == pytest.approx(abs(trajectory.x[k]), abs=1e-15)
    assert math.atan2(Y, X) == pytest.approx(math.remainder(
        trajectory.theta[k] + (math.pi if trajectory.x[k] < 0 else 0.0), 2 * math.pi), abs=1e-12)
    assert Z == pytest.approx(p.shaft_height + trajectory.z[k], abs=1e-15)


@pytest.mark.parametrize('name', ['transient_i', 'transient_ii', 'transient_iii', 'transient_iv',
                                  'transient_v', 'forced'])
def test_bead_maps_equal_rk4_bead(name):
    """simulate()'s expanded bead map is rk4_bead's step: its columns and
    offset, against rk4_bead on (1, 0), (0, 1) and (0, 0), to rounding."""
    from blade_osc.dynamics import Coefficients
    from blade_osc.integrator import rk4_bead
    from blade_osc.simulate import bead_maps
    p = load_scenario(name).params
    c, h = Coefficients.of(p), 1e-3
    rng = np.random.default_rng(5)
    grid = np.cumsum(rng.uniform(-0.2, 0.2, 501)) + rng.uniform(-20.0, 20.0)
    w1, w2, w3 = grid[:-1], grid[:-1] + rng.uniform(-0.1, 0.1, 500), grid[1:]
    (p_xx, p_vx, p_xv, p_vv), (g_x, g_v) = bead_maps(grid, w2, h, c)
    g_ref = rk4_bead(0.0, 0.0, w1, w2, w3, h, c)
    col_x = [a - b for a, b in zip(rk4_bead(1.0, 0.0, w1, w2, w3, h, c), g_ref)]
    col_v = [a - b for a, b in zip(rk4_bead(0.0, 1.0, w1, w2, w3, h, c), g_ref)]
    for ours, reference in ((p_xx, col_x[0]), (p_vx, col_x[1]), (p_xv, col_v[0]),
                            (p_vv, col_v[1]), (g_x, g_ref[0]), (g_v, g_ref[1])):
        reference = np.broadcast_to(reference, w1.shape)
        scale = np.max(np.abs(reference)) + 1e-300
        assert np.max(np.abs(ours - reference)) <= 1e-14 * scale


def test_simulate_hub_doubling_stays_close_to_stepping_at_a_fine_step():
    """The doubling's rounding grows with the number of steps: at 0.1 ms over
    10 s (1e5 steps) z and zdot stay within 1e-11 relative of stepping
    (measured 1e-12 and 2e-12), far below the integrator's own error."""
    from blade_osc.dynamics import Coefficients
    from blade_osc.integrator import rk4_hub
    p = load_scenario('transient_i').params
    c, dt = Coefficients.of(p), 1e-4
    trajectory = simulate(p, 10.0, dt)
    n = len(trajectory.t)
    z, w = p.z0, p.zdot0
    zs, ws = [z], [w]
    for _ in range(n - 1):
        z, w = rk4_hub(z, w, dt, c)
        zs.append(z)
        ws.append(w)
    for stepped, batch in ((np.array(zs), trajectory.z), (np.array(ws), trajectory.zdot)):
        assert np.max(np.abs(stepped - batch)) <= 1e-11 * np.max(np.abs(stepped))


# -- run(): the real-time loop's path -------------------------------------------

def _law_off_the_grid():
    # A setpoint reached at 0.6757 s, between steps at every dt below, at a
    # speed where omega^2 still changes: omega' jumps from -3.7 to 0 there.
    return OmegaRamp(0.0, 3.0, -3.7, 0.5)


# _law_off_the_grid written out: omega = max(3 - 3.7 t, 0.5), reached at 2.5/3.7 s.
OFF_GRID_STOP = 2.5 / 3.7


def off_grid_omega(t):
    return max(3.0 - 3.7 * t, 0.5)


def off_grid_angle(t):
    """The integral of off_grid_omega from 0 to t >= OFF_GRID_STOP."""
    return 3.0 * OFF_GRID_STOP - 1.85 * OFF_GRID_STOP ** 2 + 0.5 * (t - OFF_GRID_STOP)


def _reference_split_at_the_stop(p, law, t_end):
    """DOP853 (rtol 1e-13) on each side of the stop, x'' + A x' + (k2/m - omega^2) x
    = f and the law (off_grid_omega) written out here, not taken from `law`."""
    assert law.t_stop == pytest.approx(OFF_GRID_STOP, abs=1e-15)

    def rhs(t, y):
        omega = off_grid_omega(t)
        return [y[1], p.axial_force / p.mass - p.damping / p.mass * y[1]
                - (p.k2 / p.mass - omega * omega) * y[0]]
    first = solve_ivp(rhs, (0.0, OFF_GRID_STOP), [p.x0, p.v0], method='DOP853', rtol=1e-13,
                      atol=1e-15)
    second = solve_ivp(rhs, (OFF_GRID_STOP, t_end), first.y[:, -1], method='DOP853',
                       rtol=1e-13, atol=1e-15)
    return second.y[:, -1]


def test_a_law_that_stops_between_steps_keeps_rk4s_order():
    """A step that the law stops inside is split at the stop (omega' jumps
    there), so RK4 stays fourth order: sampled across the kink instead, the
    error at 1 ms was 3.9e-10 and fell only 4x over two halvings of dt
    (measured now: 3.2e-11, 2.0e-12, 1.1e-13 at 2, 1 and 0.5 ms)."""
    p = RigParams(k2=10.0, damping=0.2, x0=0.0, v0=1.0)
    law = _law_off_the_grid()
    expected = _reference_split_at_the_stop(p, law, 3.0)
    errors = []
    for dt in (2e-3, 1e-3, 5e-4):  # below 5e-4 the error meets the reference's rounding
        assert not (law.t_stop / dt).is_integer()
        integrator = RigIntegrator(p, dt, omega_law=law)
        for _ in range(round(3.0 / dt)):
            integrator.step()
        errors.append(np.max(np.abs(np.array(integrator.state[1:3]) - expected)))
    assert errors[1] <= 1e-11, errors  # dt = 1 ms
    assert errors[0] / errors[1] >= 12 and errors[1] / errors[2] >= 12, errors  # 16 for order 4


def test_simulate_splits_the_step_the_law_stops_in_as_stepping_does():
    p = RigParams(k2=10.0, damping=0.2, x0=0.0, v0=1.0, axial_force=0.2)
    law = _law_off_the_grid()
    trajectory = simulate(p, 3.0, 1e-3, omega_law=law)
    integrator = RigIntegrator(p, 1e-3, omega_law=law)
    rows = [tuple(integrator.state)]
    for _ in range(3000):
        integrator.step()
        rows.append(tuple(integrator.state))
    for stepped, batch in zip(np.array(rows).T, (trajectory.theta, trajectory.x,
                                                 trajectory.xdot, trajectory.z, trajectory.zdot)):
        assert np.max(np.abs(stepped - batch)) <= 1e-12 * np.max(np.abs(stepped))
    assert trajectory.theta[-1] == pytest.approx(off_grid_angle(3.0), abs=1e-12)  # exact for a ramp


def _run_laws():
    # A brake that stops the shaft inside the run (omega_law.at's kink), a
    # setpoint ramp that reaches its stop, a drive without a stop, a constant.
    return {'brake stops': torque_law(0.05, 0.3, 1.0),
            'setpoint': OmegaRamp(0.0, 3.0, -1.0, 2.9),
            'setpoint between steps': _law_off_the_grid(),
            'drive': torque_law(3.0, -0.3, 1.0, 0.25),
            'constant': OmegaRamp(0.0, 3.0, 0.0)}


@pytest.mark.parametrize('law', list(_run_laws()))
@pytest.mark.parametrize('name', ['transient_i', 'forced'])
def test_run_equals_step(name, law):
    """run() in chunks of random sizes gives bitwise the states of step(): the
    same arithmetic, so the real-time loop is the integrator the accuracy
    tests check."""
    p = load_scenario(name).params
    reference = RigIntegrator(p, 1e-3, omega_law=_run_laws()[law])
    fast = RigIntegrator(p, 1e-3, omega_law=_run_laws()[law])
    rng = np.random.default_rng(7)
    while fast.step_count < 3000:
        chunk = int(rng.integers(1, 60))
        assert fast.run(chunk) == chunk
        for _ in range(chunk):
            assert reference.step() is None
        assert [v.hex() for v in fast.state] == [v.hex() for v in reference.state]
        assert fast.step_count == reference.step_count


def test_run_stops_before_the_step_that_reaches_the_limit():
    p = load_scenario('transient_iv').params  # the bead leaves the rod at t = 1.13 s
    reference = RigIntegrator(p, 1e-3)
    fast = RigIntegrator(p, 1e-3)
    done = fast.run(10 ** 6, x_limit=p.half_length)
    assert 0 < done < 10 ** 6 and fast.step_count == done
    for _ in range(done):
        reference.step()
    assert fast.state == reference.state
    assert abs(fast.state[1]) < p.half_length
    reference.step()  # the step run() left: it reaches the limit
    assert abs(reference.state[1]) >= p.half_length
    assert fast.run(5, x_limit=p.half_length) == 0
    assert fast.status == 'running'


def test_run_pinned_holds_x_and_integrates_the_rest():
    p = load_scenario('transient_i').params
    reference = RigIntegrator(p, 1e-3)
    fast = RigIntegrator(p, 1e-3)
    for integ in (reference, fast):
        integ.state[1], integ.state[2] = p.half_length, 0.0
    assert fast.run(500, x_limit=0.5, pinned_x=p.half_length) == 500  # no limit when pinned
    for _ in range(500):
        reference.step()
        reference.state[1], reference.state[2] = p.half_length, 0.0
    assert fast.state == reference.state


def test_run_leaves_a_diverging_step_uncommitted():
    p = RigParams(omega0=1e4, k2=0.0, brake_torque=0.0, damping=0.0)
    fast = RigIntegrator(p, 1e-3)
    done = fast.run(10 ** 6)
    assert 0 < done < 10 ** 6
    assert fast.status == 'running' and all(map(math.isfinite, fast.state))
    assert fast.step() and fast.status == 'failed'  # step() names the failure
    with pytest.raises(RuntimeError):
        fast.run(1)


def test_run_finishes_at_t_bound_and_refuses_the_richer_model():
    integ = RigIntegrator(RigParams(), 0.1, t_bound=1.0)
    assert integ.run(50) == 10
    assert integ.status == 'finished'
    richer = RigIntegrator(RigParams(friction_kinetic=0.1, friction_static=0.2), 1e-3)
    with pytest.raises(RuntimeError, match='paper model'):
        richer.run(1)


def test_subnormal_bead_state_is_flushed_to_zero():
    """A decayed bead reaches x = 0 instead of parking on subnormal floats
    (where each step costs 1.5x); a small normal value is left alone."""
    p = load_scenario('transient_i').params
    for path in (RigIntegrator.step, lambda integ: integ.run(1)):
        integ = RigIntegrator(p, 1e-3)
        integ.state[1], integ.state[2] = -2.08e-322, -3.95e-322  # where it parked
        path(integ)
        assert integ.state[1] == 0.0 and integ.state[2] == 0.0
        integ.state[1], integ.state[2] = 1e-300, -1e-300
        path(integ)
        assert abs(integ.state[1]) >= 1e-301 and abs(integ.state[2]) >= 1e-301


@pytest.mark.parametrize('incline', [0.0, 0.1])  # 0.1: the richer model, stepped one by one
@pytest.mark.parametrize('dt', [3e-3, 7e-4])
def test_simulate_ends_at_t_end_when_dt_does_not_divide_it(dt, incline):
    """Whole steps of dt, then one shorter step onto t_end: the run ends at
    t_end, not up to a step past it, and its last state is the reference's
    at t_end (DOP853 on the inclined rod's equation written here)."""
    p = params('transient_i', incline=incline)
    trajectory = simulate(p, 10.0, dt)
    assert trajectory.t_exit is None
    assert trajectory.t[-1] == pytest.approx(10.0, abs=1e-12)
    steps = np.diff(trajectory.t)
    assert np.allclose(steps[:-1], dt, rtol=0, atol=1e-12) and 0 < steps[-1] < dt
    m = p.mass

    def rhs(t, y):
        _, x, v, z, w = y
        om = omega_ref(p, t)
        zddot = -p.k1 / m * z - p.gravity
        return [om, v, (p.axial_force - p.damping * v - (p.k2 - m * om * om) * x) / m
                - (p.gravity + zddot) * math.sin(incline), w, zddot]
    reference = solve_ivp(rhs, (0.0, 10.0), [0.0, p.x0, p.v0, p.z0, p.zdot0], method='DOP853',
                          rtol=RTOL, atol=ATOL).y[:, -1]
    last = np.array([getattr(trajectory, name)[-1] for name in ('theta', 'x', 'xdot', 'z', 'zdot')])
    # RK4's error after 10 s, largest in zdot (the hub, k1 = 10 N/m, is the fastest
    # mode): measured 6.5e-9 at 3 ms, 1.9e-11 at 0.7 ms.
    assert np.max(np.abs(last - reference)) <= (1e-8 if dt == 3e-3 else 5e-11)


def test_simulate_reports_no_exit_after_t_end():
    """Transient IV leaves the rod at 1.125441 s; a run to 1.1252 s ends inside
    the rod at 1.1252 s (before, its last whole step reached 1.126 s and
    reported the exit)."""
    p = params('transient_iv')
    assert 1.1254 < simulate(p, 2.0, 1e-3).t_exit < 1.1255
    trajectory = simulate(p, 1.1252, 1e-3)
    assert trajectory.t_exit is None
    assert trajectory.t[-1] == pytest.approx(1.1252, abs=1e-12)
    assert np.all(np.abs(trajectory.x) < p.half_length)


# --------------------------------------------------------------------------
# A step too long for the rig: refused, never integrated into noise

def test_the_stable_reach_lies_inside_rk4s_stability_region():
    """|R(z)| <= 1 on the closed left half-disk of radius STABLE_REACH (sampled densely,
    boundary included), and not much beyond: on the negative real axis RK4 amplifies
    from 2.785, on the imaginary axis from 2.828."""
    from blade_osc.integrator import STABLE_REACH

    def amplification(z):
        return np.abs(1 + z * (1 + z / 2 * (1 + z / 3 * (1 + z / 4))))
    radius = np.linspace(0.0, STABLE_REACH, 251)[:, None]
    angle = np.linspace(np.pi / 2, 3 * np.pi / 2, 721)[None, :]
    assert np.max(amplification(radius * np.exp(1j * angle))) <= 1.0 + 1e-15
    assert amplification(-2.80) > 1.0 and amplification(2.84j) > 1.0
    assert STABLE_REACH >= 2.5


@pytest.mark.parametrize('changes, dt, where', [
    (dict(k2=1e7), 1e-3, 'the bead at omega = 0 rad/s has an oscillation'),  # 3162 1/s
    (dict(k2=1e5, mass=1e-2), 1e-3, 'the bead at omega = 0 rad/s'),
    (dict(damping=3000.0), 1e-3, 'the bead at omega = 3 rad/s has a decay'),  # about -A
    (dict(k1=1e7), 1e-3, 'the hub on k1'),
    (dict(omega0=3000.0), 1e-3, 'the bead at omega = 3000 rad/s'),  # flung: -omega too
    (dict(), 1.0, 'the bead at omega = 0 rad/s'),  # the default rig at 1 s steps
])
def test_a_rig_faster_than_the_step_is_refused_with_its_mode(changes, dt, where):
    from blade_osc.integrator import step_problem
    p = RigParams(**changes)
    problem = step_problem(p, dt, p.omega0)
    assert problem is not None and problem.startswith(where), problem
    assert 'fixed-step RK4' in problem
    with pytest.raises(ValueError, match='fixed-step RK4.*use a smaller dt'):
        simulate(p, 2.0 * dt, dt)
    # Finer steps follow it: 100 times finer, 20 steps against DOP853 to 1e-6.
    fine = dt / 100
    assert step_problem(p, fine, p.omega0) is None
    trajectory = simulate(p, 20 * fine, fine)
    x_ref = Reference(p, trajectory.t[-1])(trajectory.t)[1]
    assert np.max(np.abs(trajectory.x - x_ref)) <= 1e-6 * np.max(np.abs(x_ref))


@pytest.mark.parametrize('z', [0.99 * 2.5, 3.0])
def test_the_integrator_multiplies_an_undamped_spring_by_r_of_z_each_step(z):
    """What step_problem reasons about is this integrator: on x'' = -beta^2 x each step
    multiplies the amplitude hypot(x, x'/beta) by |R(i beta dt)| exactly (both modes have
    it), so it decays inside the reach (RK4 damps, |R| = 0.502 at 2.475) and grows past
    2.828 on the imaginary axis (|R| = 1.505 at 3): before, k2 = 1e7 N/m at 1 kHz 'hit'
    the end stop 12 ms into transient I."""
    from blade_osc.integrator import STABLE_REACH, step_problem
    dt = 1e-3
    beta = z / dt
    p = RigParams(k2=beta ** 2, damping=0.0, x0=0.01, v0=0.0)
    assert (step_problem(p, dt) is None) == (z <= STABLE_REACH)
    integrator = RigIntegrator(p, dt, omega_law=OmegaRamp(0.0, 0.0, 0.0))
    for _ in range(20):
        integrator.step()
    amplification = abs(1 + 1j * z * (1 + 1j * z / 2 * (1 + 1j * z / 3 * (1 + 1j * z / 4))))
    amplitude = math.hypot(integrator.state[1], integrator.state[2] / beta)
    assert amplitude == pytest.approx(0.01 * amplification ** 20, rel=1e-9)
    assert (amplification < 0.51) if z < STABLE_REACH else (amplification > 1.5)


def test_a_coupled_shafts_orbit_is_checked_with_its_stiffer_radial_mode():
    """A free coupled shaft at 2000 rad/s with J_z = 0.01 kg m^2: about the orbit the
    radial stiffness is k2/m + 3 omega^2 (4000 1/s), past 2.5/dt at 1 kHz, where the
    prescribed-omega modes (2000 1/s) pass; stepped anyway at 1 kHz, omega ran to -9222
    rad/s and the bead off the rod in 7 ms. At 0.1 ms it holds the orbit."""
    from blade_osc.integrator import step_problem
    p = RigParams(couple_shaft=True, shaft_inertia=0.01, omega0=2000.0, brake_torque=0.0,
                  k2=4e6, damping=0.0, x0=0.5, v0=0.01)
    assert step_problem(p.replace(couple_shaft=False), 1e-3, 2000.0) is None
    problem = step_problem(p, 1e-3, 2000.0)
    assert problem.startswith('the bead on the coupled shaft at omega = 2000 rad/s has an '
                              'oscillation at 4000 1/s'), problem
    with pytest.raises(ValueError, match='coupled shaft'):
        simulate(p, 0.05, 1e-3)
    fine = simulate(p, 0.05, 1e-4)
    assert fine.t_exit is None and np.max(np.abs(fine.x - 0.5)) < 1e-5
