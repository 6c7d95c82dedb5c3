"""blade_osc.closed_form against routes that share none of its code.

References: DOP853 on a right-hand side written here, ODE residuals by mpmath.diff,
Abel's identity, the paper's own basis (eq. eh, written here), elementary formulas for
constant omega, and the paper's Fourier-Bessel route for the forced case. No expected
trajectory is hard-coded; the few numbers below are the errata's claims being checked.
"""
import math

import mpmath
import numpy as np
import pytest
from scipy import special
from scipy.integrate import solve_ivp

from blade_osc.closed_form import ClosedFormSolution, closed_form
from blade_osc.params import RigParams
from blade_osc.scenarios import load_scenario
from rig_variants import heavier

SCENARIOS = ['transient_i', 'transient_ii', 'transient_iii', 'transient_iv', 'transient_v',
             'forced']
DAMPINGS = [0.0, 0.5, 1.0, 2.0]
# The forced case pays a quadrature per output interval; fewer points keep the file fast.
POINTS = {'forced': 61}


# -- independent references ----------------------------------------------------------
def omega_law(p, t):
    """omega(t), written here: a brake stops the shaft and holds it at rest."""
    omega = p.omega0 - p.brake_torque / p.shaft_inertia * t
    return max(omega, 0.0) if p.brake_torque > 0 else omega


def dop853(p, t_eval):
    """x, x' by DOP853, restarted at the brake stop (omega has a kink there)."""
    t_eval = np.asarray(t_eval, dtype=float)
    m = p.mass

    def rhs(t, s):
        w = omega_law(p, t)
        return [s[1], p.axial_force / m - p.damping / m * s[1] - (p.k2 / m - w * w) * s[0]]

    breaks = [0.0, float(t_eval[-1])]
    if p.brake_torque > 0 and p.omega0 > 0:
        t_stop = p.omega0 * p.shaft_inertia / p.brake_torque
        if t_stop < breaks[-1]:
            breaks.insert(1, t_stop)
    state, xs, vs = [p.x0, p.v0], [], []
    for a, b in zip(breaks[:-1], breaks[1:]):
        inside = t_eval[(t_eval >= a) & (t_eval < b)]
        sol = solve_ivp(rhs, (a, b), state, method='DOP853', rtol=1e-13, atol=1e-15,
                        t_eval=np.append(inside, b))
        assert sol.success, sol.message
        xs.append(sol.y[0, :-1])
        vs.append(sol.y[1, :-1])
        state = sol.y[:, -1]
    # t_eval ends at breaks[-1], the end state of the last piece (t_eval is sorted).
    return np.append(np.concatenate(xs), state[0]), np.append(np.concatenate(vs), state[1])


def relative_error(value, reference):
    return np.max(np.abs(value - reference)) / np.max(np.abs(reference))


def pointwise_error(p, x, v, x_ref, v_ref):
    """max over t of the error in (x, x'/rate) relative to the state's size there,
    max(|x|, |x'|/rate): a growing solution (transient IV reaches |x| ~ 1e14 in 10 s)
    is checked where it is small too, which a tolerance relative to max|x| is not."""
    rate = math.sqrt(p.k2 / p.mass + p.omega0 ** 2 + abs(p.brake_torque / p.shaft_inertia)
                     + (p.damping / p.mass) ** 2)
    size = np.maximum(np.abs(x_ref), np.abs(v_ref) / rate)
    return float(np.max(np.maximum(np.abs(x - x_ref), np.abs(v - v_ref) / rate) / size))


def assert_matches_dop853(p, t, tol=1e-8):
    """<= tol relative to max|x| and max|x'| over t, and pointwise relative to the
    state's size at each t."""
    x, v = closed_form(p, t)
    x_ref, v_ref = dop853(p, t)
    assert relative_error(x, x_ref) <= tol, relative_error(x, x_ref)
    assert relative_error(v, v_ref) <= tol, relative_error(v, v_ref)
    assert pointwise_error(p, x, v, x_ref, v_ref) <= tol, pointwise_error(p, x, v, x_ref, v_ref)


def paper_basis(A, q, omega0, k2m, t, value_only=False):
    """The paper's (eh): x1 = E H_nu(T), x2 = E 1F1(-nu/2; 1/2; T^2), nu = beta - 1/2.

    Principal roots sqrt(a) = |q| omega0, a^{3/4} = sqrt(a)^{3/2} (ERRATA #13).
    Arguments may be decimal strings, so nu is exact to the working precision.
    Returns x1, x1', x2, x2', nu; with value_only just x2 (all fhat needs).
    """
    A, q, omega0, k2m, t = (mpmath.mpf(v) for v in (A, q, omega0, k2m, t))
    a, b, c = (q * omega0) ** 2, -2 * q * omega0 ** 2, omega0 ** 2 - k2m
    sa = abs(q) * omega0
    a34 = sa ** mpmath.mpf(1.5)
    beta = (b * b - a * (A * A + 4 * c)) / (8 * sa ** 3)
    nu = beta - mpmath.mpf(1) / 2
    e = mpmath.exp(-(a * t * t + t * (b + sa * A)) / (2 * sa))
    T, dT = (b + 2 * a * t) / (2 * a34), a / a34
    k = mpmath.hyp1f1(-nu / 2, 0.5, T * T)
    if value_only:
        return e * k
    de = -(2 * a * t + b + sa * A) / (2 * sa) * e
    dk = -nu * 2 * T * dT * mpmath.hyp1f1(1 - nu / 2, 1.5, T * T)
    h, dh = mpmath.hermite(nu, T), 2 * nu * mpmath.hermite(nu - 1, T) * dT
    return e * h, de * h + e * dh, e * k, de * k + e * dk, nu


def paper_args(p):
    """(A, q, omega0, k2/m) of a RigParams, for paper_basis.

    Formed in mpmath from the stored floats: p.q rounded to double would already put
    nu 1e-17 away from the module's.
    """
    with mpmath.workdps(100):
        mpf = mpmath.mpf
        q = mpf(p.brake_torque) / (mpf(p.shaft_inertia) * mpf(p.omega0))
        return mpf(p.damping) / mpf(p.mass), q, mpf(p.omega0), mpf(p.k2) / mpf(p.mass)


# -- 1. agreement with DOP853 ---------------------------------------------------------
@pytest.mark.parametrize('damping', DAMPINGS)
@pytest.mark.parametrize('name', SCENARIOS)
def test_matches_dop853_over_scenario_span(name, damping):
    """<= 1e-8 of max|x| (and of max|x'|) over [0, duration], and of the state's size
    at each output time."""
    scenario = load_scenario(name, damping=damping)
    t = np.linspace(0.0, scenario.duration, POINTS.get(name, 101))
    assert_matches_dop853(scenario.params, t)


@pytest.mark.parametrize('name', SCENARIOS)
def test_matches_dop853_heavier_rig(name):
    """The same at damping 0.5 with a 2.5 kg bead on a 2 kg m^2 shaft (heavier),
    to 14 s, 4 s past the brake stop (at 10 s, as at 1 kg m^2) where it is braked: every
    division by m or J_z counts (at m = J_z = 1 none does)."""
    scenario = load_scenario(name, damping=0.5)
    t_end = 14.0 if scenario.params.brake_torque > 0 else scenario.duration
    assert_matches_dop853(heavier(scenario.params), np.linspace(0.0, t_end, 57))


@pytest.mark.parametrize('name,damping', [('transient_i', 0.0), ('transient_i', 1.0),
                                          ('forced', 1.0)])
def test_matches_dop853_past_brake_stop(name, damping):
    """Through the kink at t_stop = 10 s to 14 s (omega = 0 afterwards), <= 1e-8."""
    p = load_scenario(name, damping=damping).params
    assert_matches_dop853(p, np.linspace(0.0, 14.0, 57))


@pytest.mark.parametrize('changes,t_end,points', [
    (dict(omega0=0.0, brake_torque=0.3), 8.0, 41),           # braked shaft at rest stays so
    (dict(omega0=0.0, brake_torque=-0.3), 8.0, 41),          # driven from rest: t* = 0
    (dict(brake_torque=-0.3, axial_force=-2.0), 6.0, 31),    # driven, forced
    (dict(brake_torque=0.6, k2=3.0, x0=0.2, v0=-0.5, axial_force=0.5), 8.0, 41),  # stop at 5 s
    # tau(0)^2 = 270: the Kummer fit cancels ~100 digits, so 40-digit arithmetic alone
    # would return noise; the module must raise its precision by itself.
    (dict(omega0=9.0, brake_torque=0.3, damping=3.0), 35.0, 71),
], ids=['rest-braked', 'rest-driven', 'driven-forced', 'early-stop-forced', 'ill-conditioned'])
def test_matches_dop853_other_shaft_laws(changes, t_end, points):
    """Shaft-law corner cases, <= 1e-8 over [0, t_end]."""
    assert_matches_dop853(RigParams(**changes), np.linspace(0.0, t_end, points))


def test_caller_order_and_shape_preserved():
    p = load_scenario('transient_i').params
    t = np.array([[7.0, 0.0], [3.5, 9.0]])
    x, v = closed_form(p, t)
    assert x.shape == v.shape == (2, 2)
    x_sorted, v_sorted = closed_form(p, np.sort(t.ravel()))
    order = np.argsort(t.ravel())
    assert np.array_equal(x.ravel()[order], x_sorted)
    assert np.array_equal(v.ravel()[order], v_sorted)
    with pytest.raises(ValueError):
        closed_form(p, [-1.0])


# -- 2. the closed form satisfies the ODE ------------------------------------------------
@pytest.mark.parametrize('name,damping,times', [
    ('transient_i', 0.5, [0.5, 3.3, 7.9, 12.0]),    # q > 0, and after the stop
    ('transient_iii', 1.0, [0.5, 5.1, 9.7]),        # q < 0, tau^2 up to 117
    ('transient_v', 1.0, [0.7, 6.2]),               # q = 0
    ('forced', 1.0, [0.5, 4.4, 9.6, 11.0]),         # forced, before and after the stop
])
def test_ode_residual_30_digits(name, damping, times):
    """d/dt x = x' and x'' + A x' + (k2/m - omega^2) x - f = 0 to 1e-30 of the terms.

    Derivatives are mpmath.diff central differences (h = 1e-20) of a 60-digit solution,
    so their own error is ~1e-40; the residual is summed at 40 digits.
    """
    p = load_scenario(name, damping=damping).params
    solution = ClosedFormSolution(p, dps=60)
    with mpmath.workdps(40):
        h = mpmath.mpf('1e-20')
        for t in times:  # increasing, so the forcing integrals advance once
            t = mpmath.mpf(t)
            dx = mpmath.diff(lambda s: solution.state(s)[0], t, h=h)
            dv = mpmath.diff(lambda s: solution.state(s)[1], t, h=h)
            x, v = solution.state(t)
            A, k2m, f = (mpmath.mpf(val) for val in (p.damping_rate, p.k2 / p.mass,
                                                      p.axial_accel))
            omega = p.omega0 + p.angular_accel * t
            if p.brake_torque > 0:
                omega = max(omega, 0)
            terms = [dv, A * v, k2m * x, -omega ** 2 * x, -f]
            assert abs(mpmath.fsum(terms)) <= 1e-30 * max(abs(term) for term in terms)
            assert abs(dx - v) <= 1e-30 * (abs(v) + abs(x) * mpmath.sqrt(k2m))


# -- 3. Abel's identity -----------------------------------------------------------------
@pytest.mark.parametrize('name,damping,after_stop,times', [
    ('transient_i', 1.0, False, [0.3, 2.5, 5.0, 7.5, 9.9]),
    ('transient_i', 1.0, True, [0.0, 1.0, 4.0]),       # the omega = 0 segment after the stop
    ('transient_iii', 0.5, False, [1.0, 5.0, 10.0]),
    ('transient_iv', 2.0, False, [1.0, 5.0, 10.0]),    # basis terms up to 1e34 times W
    ('transient_v', 1.0, False, [0.0, 4.0, 10.0]),
])
def test_abel_wronskian(name, damping, after_stop, times):
    """W(t) = W(t_s) e^{-A (t - t_s)} to 1e-30, t_s = start of the segment holding t
    (times are counted from t_stop for the segment after the stop).

    80 digits, because in transient IV the basis terms x1 x2' exceed W by up to 1e34.
    """
    p = load_scenario(name, damping=damping).params
    solution = ClosedFormSolution(p, dps=80)
    t_start = solution.t_stop if after_stop else mpmath.mpf(0)

    def wronskian(t):
        x1, d1, x2, d2 = solution.basis(t)
        return x1 * d2 - x2 * d1

    with mpmath.workdps(80):
        w_start = wronskian(t_start)
        assert w_start != 0
        for t in (t_start + t for t in times):
            expected = w_start * mpmath.exp(-mpmath.mpf(p.damping_rate) * (t - t_start))
            assert abs(wronskian(t) / expected - 1) <= 1e-30


# -- the paper's basis ---------------------------------------------------------------
@pytest.mark.parametrize('name', ['transient_i', 'transient_iii'])
def test_paper_basis_agrees_where_fundamental(name):
    """(eh) solves the ODE (1e-30) and, fitted to (x0, v0), equals ours to 1e-30.

    nu = 15.75 (I, q > 0) and 49.08 (III, q < 0, principal roots); for I also
    W0 = 4.3015486168155e21 as ERRATA #20 states.
    """
    p = load_scenario(name, damping=1.0).params
    args = paper_args(p)
    ours = ClosedFormSolution(p, dps=50)
    with mpmath.workdps(50):
        x1, d1, x2, d2, nu = paper_basis(*args, 0)
        w0 = x1 * d2 - x2 * d1
        if name == 'transient_i':
            assert abs(w0 / mpmath.mpf('4.3015486168155e21') - 1) < 1e-13  # ERRATA #20
        c1 = (p.x0 * d2 - p.v0 * x2) / w0
        c2 = (p.v0 * x1 - p.x0 * d1) / w0
        for t in (1.0, 5.0, 9.0):
            y1, e1, y2, e2, _ = paper_basis(*args, t)
            x, v = ours.state(t)
            assert abs(c1 * y1 + c2 * y2 - x) <= 1e-30 * abs(x)
            assert abs(c1 * e1 + c2 * e2 - v) <= 1e-30 * abs(v)
    with mpmath.workdps(40):
        for t in (mpmath.mpf(2), mpmath.mpf(8)):
            for i in (0, 2):
                def xi(s, i=i):
                    with mpmath.workdps(70):
                        return paper_basis(*args, s)[i]

                def dxi(s, i=i):
                    with mpmath.workdps(70):
                        return paper_basis(*args, s)[i + 1]
                ddx = mpmath.diff(dxi, t, h=mpmath.mpf('1e-20'))
                omega = p.omega0 + p.angular_accel * t
                terms = [ddx, p.damping_rate * dxi(t), (p.k2 / p.mass - omega ** 2) * xi(t)]
                assert abs(mpmath.fsum(terms)) <= 1e-30 * max(abs(term) for term in terms)
                assert abs(mpmath.diff(xi, t, h=mpmath.mpf('1e-20')) - dxi(t)) <= 1e-30 * (
                    abs(dxi(t)) + abs(xi(t)))


# -- 4. even-integer nu: the paper's pair degenerates, ours does not -----------------------
@pytest.mark.parametrize('k2,damping,nu', [('9.9', '0', 16), ('8.95', '1', 14)])
def test_degenerate_nu(k2, damping, nu):
    """ERRATA #11: H_nu = H_nu(0) 1F1(-nu/2; 1/2; .) for even nu, so W_paper = 0.

    Paper basis at 50 digits from the decimal data (nu exact to ~1e-49): its Wronskian is
    < 1e-40 of its terms, H_nu/1F1 is constant (518918400 for nu = 16), and the fit to
    (x0, v0) = (0, 1) is noise (coefficients > 1e30, off by > 1e-3). Ours: W = sqrt|alpha|
    at t = 0, >= 1e-3 of its terms, and closed_form matches DOP853 to 1e-8.
    """
    p = RigParams(k2=float(k2), damping=float(damping), brake_torque=0.3, omega0=3.0)
    args = (damping, '0.1', 3, k2)
    t_grid = [0.5, 2.0, 5.0, 9.0]
    x_ours = closed_form(p, t_grid)[0]
    with mpmath.workdps(50):
        x1, d1, x2, d2, nu_paper = paper_basis(*args, 0)
        assert abs(nu_paper - nu) < 1e-45
        w = x1 * d2 - x2 * d1
        assert abs(w) < 1e-40 * (abs(x1 * d2) + abs(x2 * d1))
        h0 = (-1) ** (nu // 2) * mpmath.factorial(nu) / mpmath.factorial(nu // 2)
        if nu == 16:
            assert h0 == 518918400
        for tau in ('0.3', '2', '-3.7', '5.5'):
            tau = mpmath.mpf(tau)
            ratio = mpmath.hermite(nu_paper, tau) / mpmath.hyp1f1(-nu_paper / 2, 0.5, tau ** 2)
            assert abs(ratio / h0 - 1) < 1e-40
        c1, c2 = -x2 / w, x1 / w  # fit to x0 = 0, v0 = 1
        assert max(abs(c1), abs(c2)) > 1e30
        fitted = [c1 * paper_basis(*args, t)[0] + c2 * paper_basis(*args, t)[2] for t in t_grid]
        assert max(abs(float(a) - b) for a, b in zip(fitted, x_ours)) > 1e-3

    ours = ClosedFormSolution(p)
    y1, e1, y2, e2 = ours.basis(0.0)
    with mpmath.workdps(50):
        w_ours = y1 * e2 - y2 * e1
        assert abs(w_ours - mpmath.sqrt(mpmath.mpf(0.3))) < 1e-35
        assert abs(w_ours) >= 1e-3 * (abs(y1 * e2) + abs(y2 * e1))
    assert_matches_dop853(p, np.linspace(0.0, 10.0, 81))


# -- 5. constant omega ------------------------------------------------------------------
def test_undamped_constant_omega_is_sin():
    """Transient V, A = 0: K = k2/m - omega0^2 = 1, so x = sin t, x' = cos t (1e-15)."""
    p = load_scenario('transient_v', damping=0.0).params
    t = np.linspace(0.0, 10.0, 101)
    x, v = closed_form(p, t)
    assert np.max(np.abs(x - np.sin(t))) <= 1e-15
    assert np.max(np.abs(v - np.cos(t))) <= 1e-15


def test_critically_damped():
    """Transient V, A = 2: Omega = 0 exactly, x = e^{-t} (x0 + (v0 + x0) t) (1e-14)."""
    p = load_scenario('transient_v', damping=2.0, x0=0.5, v0=1.0).params
    t = np.linspace(0.0, 10.0, 101)
    x, v = closed_form(p, t)
    c = p.v0 + p.x0
    assert relative_error(x, np.exp(-t) * (p.x0 + c * t)) <= 1e-14
    assert relative_error(v, np.exp(-t) * (p.v0 - c * t)) <= 1e-14


def test_near_critical_damping_is_smooth():
    """A = 2 (1 + d): (x - x_crit)/d converges as d -> 0 (no cancellation), d = +-1e-7, 1e-10.

    The two difference quotients agree to 1e-3 and to the DOP853 quotient with
    d = 1e-4 to 1e-3 of their size.
    """
    t = np.linspace(0.0, 10.0, 41)
    base = dict(damping=2.0, x0=0.5, v0=1.0)
    x_crit = closed_form(load_scenario('transient_v', **base).params, t)[0]
    quotients = {}
    for d in (1e-7, -1e-7, 1e-10):
        p = load_scenario('transient_v', **{**base, 'damping': 2.0 * (1 + d)}).params
        quotients[d] = (closed_form(p, t)[0] - x_crit) / d
    scale = np.max(np.abs(quotients[1e-7]))
    assert scale > 0.1
    assert np.max(np.abs(quotients[1e-7] - quotients[1e-10])) <= 1e-3 * scale
    assert np.max(np.abs(quotients[1e-7] - quotients[-1e-7])) <= 1e-3 * scale
    d = 1e-4
    p_plus = load_scenario('transient_v', **{**base, 'damping': 2.0 * (1 + d)}).params
    p_minus = load_scenario('transient_v', **{**base, 'damping': 2.0 * (1 - d)}).params
    fd = (dop853(p_plus, t)[0] - dop853(p_minus, t)[0]) / (2 * d)
    assert np.max(np.abs(quotients[1e-7] - fd)) <= 1e-3 * scale


def test_overdamped():
    """A = 3, K = 1: x = c+ e^{l+ t} + c- e^{l- t}, l+- = -A/2 +- sqrt(A^2/4 - K) (1e-13)."""
    p = load_scenario('transient_v', damping=3.0, x0=0.3, v0=-1.0).params
    t = np.linspace(0.0, 10.0, 101)
    x, v = closed_form(p, t)
    K = p.k2 / p.mass - p.omega0 ** 2
    root = math.sqrt(p.damping_rate ** 2 / 4 - K)
    lp, lm = -p.damping_rate / 2 + root, -p.damping_rate / 2 - root
    cp = (p.v0 - lm * p.x0) / (lp - lm)
    cm = (lp * p.x0 - p.v0) / (lp - lm)
    assert relative_error(x, cp * np.exp(lp * t) + cm * np.exp(lm * t)) <= 1e-13
    assert relative_error(v, cp * lp * np.exp(lp * t) + cm * lm * np.exp(lm * t)) <= 1e-13


@pytest.mark.parametrize('damping', [0.0, 0.7])
def test_zero_stiffness_forced(damping):
    """k2/m = omega0^2 (K = 0) with f = 1.3: x = x0 + f t/A + (v0 - f/A)(1 - e^{-At})/A,
    or x0 + v0 t + f t^2/2 for A = 0 (1e-14); and K = 1e-9 stays within 1e-8 of DOP853.
    (Not A = f = 1, where f/A, f/A^2 and 1/A coincide.)"""
    p = load_scenario('transient_v', k2=9.0, damping=damping, axial_force=1.3,
                      x0=0.2, v0=0.5).params
    t = np.linspace(0.0, 10.0, 101)
    x, v = closed_form(p, t)
    A, f = p.damping_rate, p.axial_accel
    if A > 0:
        x_exact = p.x0 + f * t / A + (p.v0 - f / A) * -np.expm1(-A * t) / A
        v_exact = f / A + (p.v0 - f / A) * np.exp(-A * t)
    else:
        x_exact, v_exact = p.x0 + p.v0 * t + f * t * t / 2, p.v0 + f * t
    assert relative_error(x, x_exact) <= 1e-14
    assert relative_error(v, v_exact) <= 1e-14
    assert_matches_dop853(p.replace(k2=9.0 + 1e-9), t)


# -- 6. forced case: quadrature versus the paper's Fourier-Bessel route -------------------
def integral_j0(x):
    """Integral of J0 over [0, x] (x >= 0) via Struve functions, ~1e-12 absolute.

    Not scipy.special.itj0y0: that is off by up to 2e-10 near x = 18.
    """
    x = np.asarray(x, dtype=float)
    return x * special.j0(x) + np.pi * x / 2 * (special.j1(x) * special.struve(0, x)
                                                  - special.j0(x) * special.struve(1, x))


def test_forced_fourier_bessel_is_far_worse_than_quadrature():
    """Forced case (A = 1). The paper expands fhat(t) = -(nu/sqrt a) e^{At} x2(t)/W0
    (ERRATA #20) as sum B_k J0(alpha_k t/tbar), tbar = 10.5031342589 (ERRATA #19) and
    integrates termwise (ERRATA #10) to get c1(t) = integral of fhat over [0, t].

    Against a 30-digit mpmath.quad of fhat itself, on [0, 10], relative to the max:
    fhat: N = 30 gives ~8e-3 and N = 120 ~1e-4 (ERRATA #18: asserted in [2e-3, 3e-2] and
    [3e-5, 5e-4]); c1 by Fourier-Bessel: error > 1e-6 for both N; c1 from the module's
    quadrature (forcing_integrals): < 1e-20 (measured 6e-26).
    """
    p = load_scenario('forced').params
    args = A, q, omega0, _ = paper_args(p)
    with mpmath.workdps(30):
        x1, d1, x2, d2, nu = paper_basis(*args, 0)
        w0 = x1 * d2 - x2 * d1
        sqrt_a = abs(q) * omega0

        def fhat(t):
            x2_t = paper_basis(*args, t, value_only=True)
            return -(nu / sqrt_a) * mpmath.exp(A * t) * x2_t / w0

        tbar = mpmath.findroot(fhat, 10.5)
        assert abs(tbar - mpmath.mpf('10.5031342589')) < 1e-9
        assert fhat(10) * fhat(tbar - mpmath.mpf('0.01')) > 0  # no zero between 10 and tbar
        tbar = float(tbar)
        grid = np.linspace(0.0, 10.0, 41)
        # Reference c1 on the grid: quadrature of fhat, written here.
        c1_ref, total = [0.0], mpmath.mpf(0)
        for a, b in zip(grid[:-1], grid[1:]):
            total += mpmath.quad(fhat, [a, b])
            c1_ref.append(total)
        # The module's c1: fhat = (constant) e^{At/2} y1(tau), its J1 integrand, and
        # x2_paper = e^{omega0/(2|q|)} x1_ours (ERRATA #13).
        ours = ClosedFormSolution(p)
        to_c1 = -(nu / sqrt_a) * mpmath.exp(omega0 / (2 * abs(q))) / w0
        c1_ours = [to_c1 * ours.forcing_integrals(t)[0] for t in grid]
        ours_error = max(abs(a - b) for a, b in zip(c1_ours, c1_ref)) / max(map(abs, c1_ref))
        assert ours_error < 1e-20, ours_error
        c1_ref = np.array([float(v) for v in c1_ref])
        with mpmath.workdps(20):
            nodes, weights = np.polynomial.legendre.leggauss(800)
            tq, wq = (nodes + 1) * tbar / 2, weights * tbar / 2
            fq = np.array([float(fhat(s)) for s in tq])
            t_fine = np.linspace(0.0, 10.0, 2001)
            f_fine = np.array([float(fhat(s)) for s in t_fine])
    # ERRATA #10: the integral of J0 over [0, x] is x 1F2(1/2; 1, 3/2; -x^2/4); the
    # Struve form is as good and much faster.
    for x in (0.7, 18.0, 140.0):
        assert abs(integral_j0(x) - float(x * mpmath.hyp1f2(0.5, 1, 1.5, -x ** 2 / 4))) < 1e-11
    errors = {}
    for n_terms in (30, 120):
        zeros = special.jn_zeros(0, n_terms)
        coefficients = np.array([
            2 / (tbar ** 2 * special.j1(z) ** 2) * np.sum(wq * tq * fq * special.j0(z * tq / tbar))
            for z in zeros])
        f_series = special.j0(np.outer(t_fine, zeros) / tbar) @ coefficients
        c1_series = integral_j0(np.outer(grid, zeros) / tbar) @ (coefficients * tbar / zeros)
        errors[n_terms] = (relative_error(f_series, f_fine), relative_error(c1_series, c1_ref))
    print('Fourier-Bessel relative errors {N: (fhat, c1)}:', errors, 'quadrature:', ours_error)
    assert 2e-3 < errors[30][0] < 3e-2, errors
    assert 3e-5 < errors[120][0] < 5e-4, errors
    assert errors[30][1] > 1e-6 and errors[120][1] > 1e-6, errors


# -- 7. the paper's summary, corrected ------------------------------------------------------
def first_crossing(p, level, t_end, points=201):
    """First t in [0, t_end] with |x(t)| = level: grid bracket, then mpmath.findroot."""
    t = np.linspace(0.0, t_end, points)
    x = closed_form(p, t)[0]
    above = np.nonzero(np.abs(x) > level)[0]
    if above.size == 0:
        return None
    i = above[0]
    sign = math.copysign(1.0, x[i])
    solution = ClosedFormSolution(p, dps=20)
    with mpmath.workdps(20):
        root = mpmath.findroot(lambda s: solution.state(s)[0] - sign * level,
                               (t[i - 1], t[i]), solver='anderson')
    return float(root)


def test_transient_iii_instability_and_exit():
    """ERRATA #22: omega^2 passes k2/m at t* = (sqrt(k2/m)/omega0 - 1)/|q| = 8.257 s;
    |x| > L = 1 within [0, 10] only for A = 0, first at 9.274 s (to 1e-3 s); for
    A >= 0.5, max |x| < 1 on a 201-point grid and |x(10)| < 0.3605 (0.3604 at A = 0.5:
    the errata's "<= 0.36" is rounded)."""
    p = load_scenario('transient_iii', damping=0.0).params
    t_star = (math.sqrt(p.k2 / p.mass) / p.omega0 - 1) / abs(p.q)
    assert abs(t_star - 8.257) < 1e-3
    assert abs(omega_law(p, t_star) ** 2 - p.k2 / p.mass) < 1e-9
    assert abs(first_crossing(p, p.half_length, 10.0) - 9.274) < 1e-3
    for damping in (0.5, 1.0, 2.0):
        q = p.replace(damping=damping)
        assert first_crossing(q, q.half_length, 10.0) is None
        assert abs(closed_form(q, 10.0)[0]) < 0.3605  # 0.3604 at A = 0.5: "0.36" is rounded


def dop853_exit(p, t_end):
    """The first t with |x| = L, by a DOP853 event on the right-hand side written here."""
    def rhs(t, s):
        w = omega_law(p, t)
        return [s[1], p.axial_force / p.mass - p.damping / p.mass * s[1]
                - (p.k2 / p.mass - w * w) * s[0]]

    def at_the_end(t, s):
        return abs(s[0]) - p.half_length
    at_the_end.terminal = True
    sol = solve_ivp(rhs, (0.0, t_end), [p.x0, p.v0], method='DOP853', rtol=1e-13, atol=1e-15,
                    events=at_the_end)
    return float(sol.t_events[0][0])


# The README's exit times of transient IV (Physics: What the tests show), s.
README_IV_EXITS = {0.0: 0.825, 0.5: 0.958, 1.0: 1.125, 2.0: 1.538}


@pytest.mark.parametrize('damping', DAMPINGS)
def test_transient_iv_leaves_rod_monotonically(damping):
    """ERRATA #21: with (x0, v0) = (0, 1), |x| reaches L = 1 within 0.83-1.54 s, at
    the closed form's crossing (to 1e-9 s of a DOP853 event) and at the time the
    README gives for this damping (to its 1 ms), and x grows monotonically (x' > 0
    on a 41-point grid) up to then."""
    p = load_scenario('transient_iv', damping=damping).params
    t_exit = first_crossing(p, p.half_length, 3.0)
    assert abs(t_exit - dop853_exit(p, 3.0)) <= 1e-9
    assert abs(t_exit - README_IV_EXITS[damping]) <= 1e-3
    v = closed_form(p, np.linspace(0.0, t_exit, 41))[1]
    assert np.all(v > 0)
