"""The richer model (issue #5): Coulomb friction with stick-slip, an inclined
rod and a coupled shaft, against references written here, not taken from
blade_osc.richer_model:

    x'' = f - (damping/m) x' - (k2/m - omega^2) x - (g + z'') sin(incline) + F_fr/m
    z'' = -(k1/m) z - g,   theta' = omega   (the rod rides the hub: gravity g + z'' on it)
    R_y = m (2 omega x' + omega' x),   R_z = m (g + z'') cos(incline)
    N = hypot(R_y, R_z); sliding: F_fr = -mu_k N sign(x');
    at rest: stuck while m |x''_without_friction| <= mu_s N
    coupled: (J_z + m x^2) omega' = tau - 2 m x x' omega   (derived below with sympy)

Tolerances are absolute unless stated, and given at each assertion.
"""
import math

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

from blade_osc import RigParams
from blade_osc.closed_form import closed_form, ClosedFormSolution
from blade_osc.closed_form_fast import closed_form_fast
from blade_osc.emulator import Emulator, Limits
from blade_osc.integrator import RigIntegrator
from blade_osc.omega_law import setpoint_law
from blade_osc.params import EXTENSION_FIELDS, field_problem
from blade_osc.richer_model import RicherModel
from blade_osc.simulate import simulate

DT = 1e-3
RTOL, ATOL = 1e-12, 1e-14  # the reference's DOP853
TOL_STICK_SLIP = 1e-8  # m and m/s: stepper vs reference through stick and slip, dt = 1 ms
TOL_EVENT_TIME = 1e-8  # s: where the stepper's stuck spells start and end vs the reference

# The bead on transient I's rig with a bouncing hub (z0 = 0: R_z = m g (1 - cos(w1 t)),
# so N swings between 0 and 2 m g) and dry friction: it sticks and breaks away ten times
# in 10 s and reverses without sticking several times.
STICK_SLIP = RigParams(k2=30.0, damping=0.2, x0=0.0, v0=1.0, z0=0.0,
                       friction_static=0.2, friction_kinetic=0.1)


# -- independent reference ------------------------------------------------------------

def omega_paper(p, t):
    """(omega, omega') of the paper's brake law, stopping at 0 when braking."""
    rate = -p.brake_torque / p.shaft_inertia
    if p.brake_torque > 0.0 and t >= p.omega0 / -rate:
        return 0.0, 0.0
    return p.omega0 + rate * t, rate


class Reference:
    """DOP853 through the phases of the motion: sliding in +x, in -x, or stuck,
    and for a coupled shaft turning or stopped by the brake. Each phase ends
    at a terminal event (x' = 0; the static limit reached; omega = 0) or at
    the brake law's stop, and the next phase starts from the located state.
    `transitions` lists (t, phase) of every change of the bead's phase."""

    def __init__(self, p, t_end, coupled=False):
        self.p = p
        m, g = p.mass, p.gravity
        sin_i, cos_i = math.sin(p.incline), math.cos(p.incline)
        J = p.shaft_inertia

        def shaft(t, y, stopped):
            if stopped:
                return 0.0, 0.0
            if not coupled:  # the brake law's ramp (stopped: the segment after its stop)
                return p.omega0 - p.brake_torque / J * t, -p.brake_torque / J
            x, v, omega = y[1], y[2], y[5]
            # omega0 >= 0: a brake (> 0) pulls towards -z until the stop, a drive pushes +z.
            return omega, (-p.brake_torque - 2 * m * x * v * omega) / (J + m * x * x)

        def forces(t, y, stopped):
            """x'' without friction, N/m, omega, omega'."""
            x, v, z = y[1], y[2], y[3]
            omega, omega_dot = shaft(t, y, stopped)
            zdd = -p.k1 / m * z - g
            a = (p.axial_force / m - p.damping / m * v - (p.k2 / m - omega ** 2) * x
                 - (g + zdd) * sin_i)
            return (a, math.hypot(2 * omega * v + omega_dot * x, (g + zdd) * cos_i),
                    omega, omega_dot)

        def rhs(phase, stopped):
            def f(t, y):
                a, n, omega, omega_dot = forces(t, y, stopped)
                zdd = -p.k1 / m * y[3] - g
                if phase == 0:
                    xd = vd = 0.0
                else:
                    xd, vd = y[2], a - p.friction_kinetic * n * phase
                out = [omega, xd, vd, y[4], zdd]
                return out + [omega_dot] if coupled else out
            return f

        def phase_at_rest(t, y, stopped):
            a, n, _, _ = forces(t, y, stopped)
            return 0 if abs(a) <= p.friction_static * n else (1 if a > 0 else -1)

        def event(function, direction):
            function.terminal, function.direction = True, direction
            return function

        y = [0.0, p.x0, p.v0, p.z0, p.zdot0] + ([p.omega0] if coupled else [])
        t = 0.0
        stopped = p.omega0 == 0.0 and p.brake_torque >= 0.0
        phase = (1 if p.v0 > 0 else -1) if p.v0 != 0 else phase_at_rest(t, y, stopped)
        law_stop = p.omega0 * J / p.brake_torque if p.brake_torque > 0 else math.inf
        self.segments, self.transitions = [], [(0.0, phase)]
        while t < t_end:
            t_next = law_stop if not coupled and t < law_stop < t_end else t_end
            events = {}
            if phase != 0:
                events['rest'] = event(lambda t, y: y[2], -phase)
            else:
                for side in (1, -1):
                    events[f'limit{side}'] = event(
                        lambda t, y, side=side: p.friction_static * forces(t, y, stopped)[1]
                        - side * forces(t, y, stopped)[0], -1)
            if coupled and not stopped:
                events['spin'] = event(lambda t, y: y[5], -1)
            sol = solve_ivp(rhs(phase, stopped), (t, t_next), y, method='DOP853', rtol=RTOL,
                            atol=ATOL, dense_output=True, events=list(events.values()))
            assert sol.status >= 0, sol.message
            self.segments.append((t, sol.t[-1], sol.sol))
            t, y = sol.t[-1], list(sol.y[:, -1])
            if sol.status != 1:
                stopped = stopped or t == law_stop  # the end, or the brake law's stop
                continue
            kind = next(k for k, times in zip(events, sol.t_events) if times.size)
            if kind == 'spin':
                y[5], stopped = 0.0, True
                continue
            if kind == 'rest':
                y[2] = 0.0
                phase = phase_at_rest(t, y, stopped)
            else:  # past the static limit: slides off the way the other forces push
                phase = 1 if forces(t, y, stopped)[0] > 0 else -1
            self.transitions.append((t, phase))

    def __call__(self, times):
        out = []
        for t in times:
            for start, end, dense in self.segments:
                if start <= t <= end:
                    out.append(dense(t))
                    break
        return np.array(out)


def stepped(p, t_end, dt=DT):
    """RigIntegrator's states at every step, as rows, and the step times."""
    integrator = RigIntegrator(p, dt)
    rows, times = [list(integrator.state)], [0.0]
    for _ in range(round(t_end / dt)):
        assert integrator.step() is None
        rows.append(list(integrator.state))
        times.append(integrator.t)
    return np.array(times), np.array(rows), integrator


def stuck_spells(times, v):
    """(start, end) of every run of steps with x' = 0 exactly."""
    stuck = np.concatenate(([False], v == 0.0, [False]))
    edges = np.flatnonzero(np.diff(stuck.astype(int)))
    return [(times[a], times[b - 1]) for a, b in zip(edges[0::2], edges[1::2])]


def paper_stages(p, t_end, dt=DT):
    """The paper's model stepped with integrator.py's stage functions, as
    RigIntegrator.advance did before the richer model existed."""
    from blade_osc.dynamics import Coefficients
    from blade_osc.integrator import rk4_angle, rk4_bead, rk4_hub
    from blade_osc.omega_law import brake_law
    c, at = Coefficients.of(p), brake_law(p).at
    theta, x, v, z, w = 0.0, p.x0, p.v0, p.z0, p.zdot0
    rows = [(theta, x, v, z, w)]
    for k in range(round(t_end / dt)):
        t = k * dt
        w1, w2, w3 = at(t)[0], at(t + 0.5 * dt)[0], at(t + dt)[0]
        x, v = rk4_bead(x, v, w1, w2, w3, dt, c)
        z, w = rk4_hub(z, w, dt, c)
        theta = rk4_angle(theta, w1, w2, w3, dt)
        rows.append((theta, x, v, z, w))
    return np.array(rows)


SCENARIOS = ['transient_i', 'transient_ii', 'transient_iii', 'transient_iv', 'transient_v',
             'forced']


def scenario_params(name):
    from blade_osc import load_scenario
    return load_scenario(name).params


# -- the parameters ------------------------------------------------------------------

FLOAT_EXTENSIONS = [name for name, spec in EXTENSION_FIELDS.items() if spec.kind is float]
# friction_kinetic <= friction_static: give it room to be anywhere in its range.
COMPANION = {'friction_kinetic': {'friction_static': 10.0}}


def test_extension_fields_are_off_by_default_and_specified():
    p = RigParams()
    for name, spec in EXTENSION_FIELDS.items():
        assert spec.unit and spec.description, name
        assert spec.low <= getattr(p, name) <= spec.high, name
        assert type(getattr(p, name)) is spec.kind, name
    assert (p.friction_static, p.friction_kinetic, p.incline, p.couple_shaft) == \
        (0.0, 0.0, 0.0, False)
    assert p.extensions_on == ()
    assert RigParams(incline=-0.0).extensions_on == ()
    assert RigParams(incline=0.1, couple_shaft=True).extensions_on == ('incline', 'couple_shaft')


@pytest.mark.parametrize('name', FLOAT_EXTENSIONS)
def test_float_extensions_raise_on_non_finite_and_out_of_range(name):
    spec = EXTENSION_FIELDS[name]
    for value in [math.nan, math.inf, -math.inf, math.nextafter(spec.low, -math.inf),
                  math.nextafter(spec.high, math.inf), True, '0.1', None]:
        with pytest.raises(ValueError, match=rf'^{name} = '):
            RigParams(**{name: value, **COMPANION.get(name, {})})
    for value in (spec.low, spec.high, 0.5 * (spec.low + spec.high)):
        assert getattr(RigParams(**{name: value, **COMPANION.get(name, {})}), name) == value


@pytest.mark.parametrize('value', [1, 0, 'true', None, 1.0])
def test_couple_shaft_raises_on_non_bool(value):
    with pytest.raises(ValueError, match=r'^couple_shaft = .*bool'):
        RigParams(couple_shaft=value)
    assert field_problem('couple_shaft', True) is None


def test_kinetic_friction_raises_above_static():
    with pytest.raises(ValueError, match=r'^friction_kinetic = 0.3.*friction_static = 0.2'):
        RigParams(friction_static=0.2, friction_kinetic=0.3)
    assert RigParams(friction_static=0.2, friction_kinetic=0.2).friction_kinetic == 0.2
    assert RigParams(friction_static=0.2).friction_kinetic == 0.0


# -- off: the paper's model -----------------------------------------------------------

@pytest.mark.parametrize('name', SCENARIOS)
def test_default_path_is_the_papers_stages_bit_for_bit(name):
    p = scenario_params(name)
    assert p.extensions_on == ()
    times, rows, integrator = stepped(p, 3.0)
    assert integrator.richer is None and integrator.shaft_torque is None
    assert np.array_equal(rows, paper_stages(p, 3.0))  # not to rounding: equal
    # simulate() keeps its banded solve (it equals stepping to rounding, test_integrator)
    trajectory = simulate(p, 3.0, DT)
    n = trajectory.x.size - (trajectory.t_exit is not None)  # the exit is located in its step
    assert np.max(np.abs(trajectory.x[:n] - rows[:n, 1])) <= 1e-12


def test_extensions_switched_back_off_take_the_papers_path():
    p = scenario_params('transient_i')
    integrator = RigIntegrator(p, DT)
    integrator.set_params(p.replace(friction_static=0.3, friction_kinetic=0.2, incline=0.1))
    assert integrator.richer is not None
    integrator.set_params(p.replace(friction_static=0.0, friction_kinetic=0.0, incline=0.0))
    assert integrator.richer is None
    for _ in range(3000):
        integrator.step()
    assert np.array_equal(np.array(integrator.state), paper_stages(p, 3.0)[-1])


@pytest.mark.parametrize('name', SCENARIOS)
def test_richer_model_with_everything_off_matches_the_paper(name):
    """The richer model's own RK4, called with every extension at 0 (and, for
    the six-element state, the shaft prescribed), against RigIntegrator:
    equal to rounding (1e-13 m, m/s, rad over 10 s)."""
    p = scenario_params(name)
    model = RicherModel(p)
    integrator = RigIntegrator(p, DT)
    law = integrator.omega_law
    s5 = tuple(integrator.state)
    s6 = s5 + (p.omega0,)
    worst = 0.0
    for k in range(10000):
        t = integrator.t
        s5 = model.advance(t, s5, DT, law, None)
        s6 = model.advance(t, s6, DT, law, None)
        assert integrator.step() is None
        if not abs(integrator.state[1]) < p.half_length:
            break  # off the rod: the paper's run ends there
        worst = max(worst, np.max(np.abs(np.array(s5) - integrator.state)),
                    np.max(np.abs(np.array(s6[:5]) - integrator.state)))
        assert abs(s6[5] - law.at(integrator.t)[0]) <= 1e-12  # t + dt vs (k + 1) dt
    assert worst <= 1e-13, worst


@pytest.mark.parametrize('incline', [0.3, -0.2, 1.0])
def test_incline_without_friction_is_the_papers_mu(incline):
    """ERRATA #24: the paper's constant mu models an inclined rod. Without
    friction, on a hub at rest (z = -m g/k1, so g + z'' = g), incline is
    axial_force = -m g sin(incline) (1e-12 m over 10 s), and R_z is the
    level rod's times cos(incline)."""
    p = scenario_params('forced')
    p = p.replace(axial_force=0.0, incline=incline, z0=-p.mass * p.gravity / p.k1, zdot0=0.0)
    paper = p.replace(incline=0.0, axial_force=-p.mass * p.gravity * math.sin(incline))
    inclined, level = simulate(p, 10.0, DT), simulate(paper, 10.0, DT)
    n = min(inclined.t.size, level.t.size) - 1  # the last sample may be an exit
    assert np.max(np.abs(inclined.x[:n] - level.x[:n])) <= 1e-12
    assert np.max(np.abs(inclined.R_y[:n] - level.R_y[:n])) <= 1e-11
    assert np.max(np.abs(inclined.R_z[:n] - level.R_z[:n] * math.cos(incline))) <= 1e-11
    assert (inclined.t_exit is None) == (level.t_exit is None)
    if level.t_exit is not None:
        assert abs(inclined.t_exit - level.t_exit) <= 1e-10


def test_a_heavy_coupled_shaft_is_the_prescribed_one():
    """couple_shaft with J_z 1e6 times the paper's (and M_f with it, so the
    brake law is the same): omega differs from the prescribed law by
    O(m x^2 / J_z) = O(1e-6) (measured 6e-7 rad/s), and x by 4e-7 m."""
    p = scenario_params('transient_i').replace(shaft_inertia=1e6, brake_torque=0.3e6)
    times, rows, _ = stepped(p.replace(couple_shaft=True), 10.0)
    paper = paper_stages(p, 10.0)
    omega = np.array([omega_paper(p, t)[0] for t in times])
    assert np.max(np.abs(rows[:, 5] - omega)) <= 2e-6
    assert np.max(np.abs(rows[:, 1] - paper[:, 1])) <= 2e-6
    assert np.max(np.abs(rows[:, 5] - omega)) >= 1e-9  # coupled: not the same law


# -- Coulomb friction against the event-located reference ---------------------------

REFERENCE_CASES = {
    'stick_slip': (STICK_SLIP, False),
    # the brake law stops at 5 s, inside the run: omega' jumps, and enters N through R_y
    'law_stops_at_5s': (STICK_SLIP.replace(brake_torque=0.6), False),
    'incline': (STICK_SLIP.replace(incline=0.2), False),
    'incline_down_mu_k_eq_mu_s': (STICK_SLIP.replace(incline=-0.15, friction_kinetic=0.2,
                                                     v0=0.7), False),
    'coupled': (STICK_SLIP.replace(couple_shaft=True), True),
    # the brake stops the coupled shaft at about 3 s, and it stays stopped
    'coupled_brake_stops': (STICK_SLIP.replace(couple_shaft=True, brake_torque=1.0), True),
    'coupled_drive_incline': (STICK_SLIP.replace(couple_shaft=True, incline=0.1,
                                                 brake_torque=-0.3, k2=40.0), True),
}


@pytest.mark.parametrize('case', sorted(REFERENCE_CASES))
def test_coulomb_friction_matches_the_event_located_reference(case):
    """The stepper at dt = 1 ms against DOP853 (rtol 1e-12) through every stick
    and slip phase of 10 s: within TOL_STICK_SLIP = 1e-8 m and m/s (measured:
    at most 1.2e-9), and 1e-8 rad/s for a coupled shaft's omega. The
    reference sees at least five stuck spells and two reversals through
    x' = 0 without sticking; the stepper is stuck (x' = 0 exactly, x
    constant) on the same steps."""
    p, coupled = REFERENCE_CASES[case]
    ref = Reference(p, 10.0, coupled=coupled)
    phases = [phase for _, phase in ref.transitions]
    assert phases.count(0) >= 5
    assert sum(a * b == -1 for a, b in zip(phases, phases[1:])) >= 2

    times, rows, integrator = stepped(p, 10.0)
    expected = ref(times)
    assert rows.shape == expected.shape == (times.size, 6 if coupled else 5)
    error = np.max(np.abs(rows - expected), axis=0)
    assert np.all(error[1:5] <= TOL_STICK_SLIP), error
    assert error[0] <= 1e-9 and (not coupled or error[5] <= 1e-8), error
    assert integrator.richer.capped_steps == 0

    # Stuck spells: each reference spell [t_in, t_out] is the steps inside it.
    starts = [t for (t, phase) in ref.transitions if phase == 0]
    ends = [t for (t, phase), previous in zip(ref.transitions[1:], phases) if previous == 0]
    ends += [10.0] * (len(starts) - len(ends))
    expected_spells = [(math.ceil(a / DT - 1e-9) * DT, math.floor(b / DT + 1e-9) * DT)
                       for a, b in zip(starts, ends)]
    spells = stuck_spells(times, rows[:, 2])
    assert np.allclose(spells, expected_spells, atol=1e-12, rtol=0.0), (spells, expected_spells)
    for a, b in spells:
        inside = (times >= a) & (times <= b)
        assert np.all(rows[inside, 1] == rows[inside, 1][0])  # no creep, no chattering


@pytest.mark.parametrize('incline, sticks', [(0.15, True), (-0.15, True), (0.3, False),
                                             (-0.5, False)])
def test_inclined_slide_at_rest_obeys_the_static_limit(incline, sticks):
    """The textbook incline: no spin, no spring, hub at rest (R_z = m g), so
    N = m g cos(incline). tan(incline) <= mu_s = 0.2: the bead stays put
    (exactly); otherwise it slides down the slope, x'' = -g (sin(incline) -
    mu_k cos(incline) sign(incline)), which RK4 integrates exactly (1e-12),
    and simulate() finds where it leaves the rod (1e-10 s). Positive incline
    lifts +x, so the bead leaves at -L."""
    p = RigParams(omega0=0.0, brake_torque=0.0, k2=0.0, damping=0.0, x0=0.2, v0=0.0,
                  z0=-9.81 / 10.0, friction_static=0.2, friction_kinetic=0.1, incline=incline)
    trajectory = simulate(p, 3.0, DT)
    if sticks:
        assert math.tan(abs(incline)) <= p.friction_static
        assert trajectory.t_exit is None
        assert np.all(trajectory.x == p.x0) and np.all(trajectory.xdot == 0.0)
        return
    g, s, c = p.gravity, math.sin(incline), math.cos(incline)
    accel = -g * (s - p.friction_kinetic * c * math.copysign(1.0, incline))
    assert accel * incline < 0.0  # down the slope
    t = trajectory.t
    assert np.max(np.abs(trajectory.x - (p.x0 + 0.5 * accel * t * t))) <= 1e-12
    side = -math.copysign(p.half_length, incline)
    t_exit = math.sqrt(2.0 * (side - p.x0) / accel)
    assert trajectory.t_exit == pytest.approx(t_exit, abs=1e-10)
    assert trajectory.x[-1] == pytest.approx(side, abs=1e-12)
    assert np.allclose(trajectory.R_z, p.mass * g * c, rtol=1e-12, atol=0.0)


def test_on_a_hub_in_free_fall_nothing_slides():
    """The hub starts at its spring's natural length (z0 = 0), so it falls
    freely at first and then oscillates: the effective gravity g + z'' on the
    rod runs from 0 to 2 g, along the rod as normal to it, so a slope that
    sticks under g (tan(0.2) < mu_s) sticks throughout, exactly, with the
    rod's normal reaction 0 at t = 0."""
    p = RigParams(omega0=0.0, brake_torque=0.0, k2=0.0, damping=0.0, x0=0.2, v0=0.0,
                  z0=0.0, zdot0=0.0, friction_static=0.3, friction_kinetic=0.2, incline=0.2)
    trajectory = simulate(p, 10.0, DT)
    assert math.tan(p.incline) < p.friction_static
    assert trajectory.t_exit is None and trajectory.R_z[0] == 0.0
    assert np.all(trajectory.x == p.x0) and np.all(trajectory.xdot == 0.0)
    assert np.min(trajectory.R_z) == 0.0
    assert np.max(trajectory.R_z) > 1.9 * p.gravity * math.cos(0.2)


# -- the coupled shaft -------------------------------------------------------------

def test_coupled_shaft_equation_derived_with_sympy():
    """Shaft (J_z) and bead (m at radius x on the rod) as one Lagrangian system
    with theta free and the applied torque tau as its generalized force. The
    kinetic energy does not depend on theta, so Lagrange's theta-equation is
    d/dt[(J_z + m x^2) theta'] = tau: the angular momentum about the shaft
    changes only by tau. Solved for omega' it is the module's equation, and
    the bead's x-equation from the same Lagrangian keeps the centrifugal
    term m x omega^2; J_z omega' = tau - x R_y with R_y = m (2 omega x' +
    omega' x) follows. Then RicherModel.shaft_motion against the derived
    expression at random states (1e-12 relative)."""
    t = sp.symbols('t')
    m, J, k2, tau = sp.symbols('m J_z k_2 tau', positive=True)
    x, theta = sp.Function('x')(t), sp.Function('theta')(t)
    kinetic = (sp.Rational(1, 2) * m * (x.diff(t) ** 2 + x ** 2 * theta.diff(t) ** 2)
               + sp.Rational(1, 2) * J * theta.diff(t) ** 2)
    lagrangian = kinetic - sp.Rational(1, 2) * k2 * x ** 2
    angular_momentum = sp.diff(lagrangian, theta.diff(t))
    assert sp.simplify(angular_momentum - (J + m * x ** 2) * theta.diff(t)) == 0
    theta_equation = sp.diff(angular_momentum, t) - sp.diff(lagrangian, theta) - tau
    omega_dot = sp.solve(theta_equation, theta.diff(t, 2))[0]
    X, V, W = sp.symbols('X V W')  # x, x', omega
    plain = {x.diff(t): V, theta.diff(t): W}
    derived = omega_dot.subs(plain).subs(x, X)
    assert sp.simplify(derived - (tau - 2 * m * X * V * W) / (J + m * X ** 2)) == 0
    x_equation = sp.diff(sp.diff(lagrangian, x.diff(t)), t) - sp.diff(lagrangian, x)
    x_ddot = sp.solve(x_equation, x.diff(t, 2))[0].subs(plain).subs(x, X)
    assert sp.simplify(x_ddot - (X * W ** 2 - k2 * X / m)) == 0
    r_y = m * (2 * W * V + derived * X)
    assert sp.simplify(J * derived - (tau - X * r_y)) == 0

    derived_f = sp.lambdify((X, V, W, m, J, tau), derived)
    rng = np.random.default_rng(5)
    for _ in range(50):
        mass, inertia = rng.uniform(0.1, 5.0, 2)
        x0, v0, omega = rng.uniform(-1, 1), rng.uniform(-3, 3), rng.uniform(0.1, 10.0)
        brake = rng.uniform(-2.0, 2.0)
        p = RigParams(mass=mass, shaft_inertia=inertia, couple_shaft=True, brake_torque=brake)
        integrator = RigIntegrator(p, DT)
        integrator.state[1:3], integrator.state[5] = [x0, v0], omega
        integrator.apply_brake_torque(brake)  # tau = -brake for omega > 0
        _, got = integrator.omega()
        want = derived_f(x0, v0, omega, mass, inertia, -brake)
        assert got == pytest.approx(want, rel=1e-12, abs=1e-15)


def test_coupled_brake_stops_the_shaft_and_holds_it():
    """A brake on a coupled shaft: omega falls to 0 at a located time (the
    reference's 'spin' event, 1e-9 rad/s either side) and stays at exactly 0
    while the bead goes on moving; it never reverses."""
    p = RigParams(couple_shaft=True, brake_torque=1.0, x0=0.2, v0=1.0, damping=0.5)
    ref = Reference(p, 6.0, coupled=True)
    times, rows, integrator = stepped(p, 6.0)
    omega = rows[:, 5]
    assert np.all(omega >= 0.0)
    stopped = np.flatnonzero(omega == 0.0)
    assert stopped.size and np.all(np.diff(stopped) == 1) and stopped[-1] == times.size - 1
    assert np.max(np.abs(omega - ref(times)[:, 5])) <= 1e-9
    assert np.max(np.abs(rows[:, 1] - ref(times)[:, 1])) <= 1e-9
    assert np.ptp(rows[stopped, 1]) > 0.01  # the bead still moves on the stopped shaft
    assert integrator.omega() == (0.0, 0.0)


# -- energy --------------------------------------------------------------------------

ENERGY_CASES = {
    'friction': STICK_SLIP,
    'friction_incline': STICK_SLIP.replace(incline=0.2, axial_force=0.3),
    'friction_incline_coupled': STICK_SLIP.replace(incline=0.2, couple_shaft=True),
    'coupled_drive': RigParams(couple_shaft=True, brake_torque=-0.2, x0=0.1, v0=0.5),
}
TOL_ENERGY = 1e-7  # J, over 10 s at dt = 0.2 ms (measured: at most 3e-8)


@pytest.mark.parametrize('case', sorted(ENERGY_CASES))
def test_energy_bookkeeping_in_the_inertial_frame(case):
    """With the level rod's kinematics the bead moves at (x', omega x, z'), so
        E = m (x'^2 + omega^2 x^2 + z'^2)/2 + k2 x^2/2 + k1 z^2/2
            + m g (z + x sin(incline)) - axial_force x  [+ J_z omega^2/2, coupled]
    and E(t) - E(0) is the work of what is not in E: the damper (-c x'^2), the
    kinetic friction (-mu_k N |x'|; a stuck bead does not move), the force of
    the hub's accelerating frame along an inclined rod (-m z'' sin(incline)
    x'': the rod rides the hub) and, with omega prescribed, the shaft through
    the rod (omega x R_y), or, coupled, the brake or drive (tau omega). Both
    sides from the stepper's states with formulas written here; the work by
    Simpson's rule on the steps."""
    from scipy.integrate import cumulative_simpson
    p = ENERGY_CASES[case]
    dt = 2e-4
    times, rows, _ = stepped(p, 10.0, dt)
    m, g = p.mass, p.gravity
    x, v, z, w = rows[:, 1], rows[:, 2], rows[:, 3], rows[:, 4]
    if p.couple_shaft:
        omega = rows[:, 5]
        tau = np.where(omega > 0.0, -p.brake_torque, 0.0)  # omega0 > 0; held once stopped
        omega_dot = (tau - 2 * m * x * v * omega) / (p.shaft_inertia + m * x * x)
    else:
        omega, omega_dot = np.array([omega_paper(p, t) for t in times]).T
    r_y = m * (2 * omega * v + omega_dot * x)
    r_z = m * (g - p.k1 / m * z - g) * math.cos(p.incline)
    s = math.sin(p.incline)
    energy = (0.5 * m * (v * v + omega ** 2 * x * x + w * w) + 0.5 * p.k2 * x * x
              + 0.5 * p.k1 * z * z + m * g * (z + s * x) - p.axial_force * x)
    # The rod rides the hub, which accelerates at z'': on the rod the bead also
    # feels the frame's force -m z'' sin(incline) along it, which does work.
    zddot = -p.k1 / m * z - g
    power = (-p.damping * v * v - p.friction_kinetic * np.hypot(r_y, r_z) * np.abs(v)
             - m * s * zddot * v)
    if p.couple_shaft:
        energy = energy + 0.5 * p.shaft_inertia * omega ** 2
        power = power + tau * omega
    else:
        power = power + omega * x * r_y
    work = cumulative_simpson(power, x=times, initial=0.0)
    assert np.max(np.abs(energy - energy[0])) > 0.1  # something happens
    assert np.max(np.abs(energy - energy[0] - work)) <= TOL_ENERGY


# -- simulate(), the closed form --------------------------------------------------------

def test_simulate_steps_the_richer_model():
    """With an extension on, simulate() is RigIntegrator step by step (equal
    samples), omega and the reactions included, and it stops at the exit."""
    p = STICK_SLIP.replace(incline=0.1, couple_shaft=True)
    trajectory = simulate(p, 4.0, DT)
    times, rows, integrator = stepped(p, 4.0)
    assert np.array_equal(trajectory.t, times)
    assert np.array_equal(np.column_stack([trajectory.theta, trajectory.x, trajectory.xdot,
                                           trajectory.z, trajectory.zdot]), rows[:, :5])
    assert np.array_equal(trajectory.omega, rows[:, 5])
    assert trajectory.t_exit is None
    assert (trajectory.omega_dot[-1], trajectory.R_y[-1], trajectory.R_z[-1]) == \
        (integrator.omega()[1], *integrator.reactions())
    thrown = simulate(p.replace(brake_torque=-3.0, friction_static=0.05,
                                friction_kinetic=0.05), 10.0, DT)
    # At the exit time, located to EXIT_TIME_TOLERANCE = 1e-12 s (and RK4's own
    # error in it) at |x'| < 10 m/s.
    assert thrown.t_exit is not None and abs(thrown.x[-1]) == pytest.approx(1.0, abs=1e-9)


@pytest.mark.parametrize('changes', [dict(friction_static=0.1), dict(incline=0.1),
                                     dict(couple_shaft=True),
                                     dict(friction_static=0.2, friction_kinetic=0.1)])
def test_closed_form_raises_on_the_richer_model(changes):
    p = RigParams(**changes)
    for call in (lambda: closed_form(p, [0.5]), lambda: closed_form(p, [0.5], method='auto'),
                 lambda: closed_form_fast(p, [0.5]), lambda: ClosedFormSolution(p)):
        with pytest.raises(ValueError, match=r"closed form is the paper's model only: .*"
                                             + next(iter(changes))):
            call()


# -- the emulator with the richer model on ------------------------------------------

def test_emulator_coupled_shaft_follows_torque_and_omega_commands():
    """couple_shaft: under a torque command omega is free, omega' from the
    coupled equation; an omega command prescribes it again (the setpoint
    law exactly); a torque command frees it from the speed it has. The brake
    stops it and holds it; it never reverses. The state stays five long."""
    p = RigParams(couple_shaft=True, brake_torque=0.0, x0=0.3, v0=0.5, damping=0.5)
    em = Emulator(p, DT, Limits(max_angular_accel=2.0))

    def coupled_omega_dot(torque):
        _, x, v, _, _ = em.state
        omega = em.omega()[0]
        return (torque - 2 * p.mass * x * v * omega) / (p.shaft_inertia + p.mass * x * x)

    em.advance(500)
    assert len(em.state) == 5
    assert em.omega()[1] == pytest.approx(coupled_omega_dot(0.0), abs=1e-15)
    assert em.omega()[0] != p.omega0  # free: the bead's motion changed it

    assert em.command_omega(5.0) is None
    law = setpoint_law(em.omega()[0], 5.0, 2.0, em.t)
    for _ in range(1500):
        em.advance(1)
        assert em.omega() == pytest.approx(law.at(em.t), abs=1e-12)
    assert em.omega() == (5.0, 0.0)

    assert em.command_brake_torque(2.0) is None
    assert em.omega()[0] == 5.0
    assert em.omega()[1] == pytest.approx(coupled_omega_dot(-2.0), rel=1e-12)
    assert em.efforts()[0] == pytest.approx(-2.0, rel=1e-12)  # what the brake applies
    omegas = []
    for _ in range(6000):  # the bead rests on the stop: J_z + m L^2 = 2 kg m^2, 5 s
        em.advance(1)
        omegas.append(em.omega()[0])
    omegas = np.array(omegas)
    assert np.all(omegas >= 0.0) and omegas[-1] == 0.0
    assert np.all(omegas[np.argmax(omegas == 0.0):] == 0.0)  # held once stopped
    assert em.efforts()[0] == 0.0 and em.omega() == (0.0, 0.0)


def test_emulator_timeout_brakes_a_coupled_shaft():
    em = Emulator(RigParams(couple_shaft=True, brake_torque=-0.5), DT,
                  Limits(max_brake_torque=3.0))
    em.set_command_timeout(0.5)
    em.advance(600)
    assert em.timed_out and em.mode == 'timeout'
    assert em.integrator.shaft_torque.brakes and em.integrator.shaft_torque.torque == -3.0


def test_couple_shaft_applies_from_reset():
    p = RigParams()
    em = Emulator(p, DT)
    em.advance(100)
    em.set_params(p.replace(couple_shaft=True))
    em.advance(100)
    assert len(em.integrator.state) == 5 and em.omega()[1] == pytest.approx(-0.3)
    em.reset()
    assert len(em.integrator.state) == 6 and em.integrator.shaft_torque is not None


def test_emulator_friction_efforts_and_stuck_bead():
    """The bead's effort includes the rod's friction: while stuck the joint's
    forces (spring, damper, friction) hold the bead against the centrifugal
    force, effort = -m omega^2 x; sliding, friction is mu_k N against x'."""
    em = Emulator(STICK_SLIP, DT)
    stuck_seen = sliding_seen = 0
    for _ in range(10000):
        em.advance(1)
        _, x, xdot, z, _ = em.state
        bead = em.efforts()[1]
        if xdot == 0.0:
            assert bead == pytest.approx(-STICK_SLIP.mass * em.omega()[0] ** 2 * x, abs=1e-12)
            stuck_seen += 1
        else:
            r_y, r_z = em.reactions()
            spring = STICK_SLIP.axial_force - STICK_SLIP.k2 * x - STICK_SLIP.damping * xdot
            friction = -STICK_SLIP.friction_kinetic * math.hypot(r_y, r_z) * math.copysign(1, xdot)
            assert bead == pytest.approx(spring + friction, rel=1e-12, abs=1e-12)
            sliding_seen += 1
    assert stuck_seen > 1000 and sliding_seen > 1000


@pytest.mark.parametrize('friction, released', [(0.0, True), (0.5, False)])
def test_bounce_rest_releases_only_past_static_friction(friction, released):
    """A bead resting on the +L stop (restitution 0, bounce mode) is pulled
    inward by (k2 - m omega^2) L, 1 N at omega = 3 rising to 3.2 N at 2.6 rad/s
    after 2 s of the weak brake. Without friction that frees it at once; with
    mu_s = 0.5 the rod holds it, mu_s N >= mu_s m g = 4.9 N."""
    p = RigParams(x0=0.9, v0=2.0, z0=-0.981, brake_torque=0.2, omega0=3.0,
                  friction_static=friction, friction_kinetic=0.8 * friction)
    em = Emulator(p, DT, Limits(end_stop='bounce', restitution=0.0))
    em.advance(2000)
    assert em.end_stop_hits == 1
    assert (em.latched_at == 0.0) == released


@pytest.mark.parametrize('end_stop', ['halt', 'bounce'])
@pytest.mark.parametrize('dt', [1e-3, 2e-2])
def test_random_command_streams_with_every_extension_on(end_stop, dt):
    """Seeded streams of brake, drive and omega commands on a rig with
    friction, incline and a coupled shaft: the emulator never raises, the
    state stays finite and on the rod, a stopped brake never reverses."""
    rng = np.random.default_rng(11)
    p = STICK_SLIP.replace(incline=0.2, couple_shaft=True, friction_static=0.4)
    # max_omega 10 rad/s (the commands ask up to 6): at the default 100 the coupled shaft's
    # orbit mode, sqrt(k2/m + 3 omega^2) = 173 1/s, is too fast for 20 ms steps.
    em = Emulator(p, dt, Limits(end_stop=end_stop, restitution=0.6, max_omega=10.0))
    for _ in range(300):
        if rng.random() < 0.5:
            assert em.command_brake_torque(float(rng.uniform(-3.0, 3.0))) is None
        else:
            assert em.command_omega(float(rng.uniform(0.0, 6.0))) is None
        assert em.advance(int(rng.integers(0, 60))), em.failure
        assert all(map(math.isfinite, em.state + em.omega() + em.efforts()))
        assert abs(em.state[1]) <= p.half_length
        if em.mode == 'torque' and em.command > 0.0:
            assert em.omega()[0] >= 0.0  # every omega_cmd here is >= 0
    assert em.integrator.richer.capped_steps == 0


def test_a_coupled_shaft_torque_has_the_signs_of_the_torque_law():
    """Positive brakes against the rotation and holds at rest; negative drives along it,
    and from rest towards +z (omega_law.torque_law's senses)."""
    from blade_osc.richer_model import ShaftTorque, shaft_torque
    assert shaft_torque(2.0, 0.3) == ShaftTorque(-0.3, True)
    assert shaft_torque(-2.0, 0.3) == ShaftTorque(0.3, True)
    assert shaft_torque(0.0, 0.3) == ShaftTorque(0.0, True)
    assert shaft_torque(2.0, -0.3) == ShaftTorque(0.3, False)
    assert shaft_torque(-2.0, -0.3) == ShaftTorque(-0.3, False)
    assert shaft_torque(0.0, -0.3) == ShaftTorque(0.3, False)
    # From rest, the drive spins the coupled shaft up about +z, as the uncoupled one does.
    p = RigParams(couple_shaft=True, omega0=0.0, brake_torque=-0.3, x0=0.1, v0=0.0)
    coupled = simulate(p, 1.0)
    uncoupled = simulate(p.replace(couple_shaft=False), 1.0)
    assert coupled.omega[-1] > 0.2 and uncoupled.omega[-1] == pytest.approx(0.3)
