"""The fast (double precision, scipy.special) closed form against the mpmath one.

Reference: closed_form(..., method='mpmath'), i.e. ClosedFormSolution at 40 digits, which
test_closed_form.py checks against DOP853, ODE residuals, Abel's identity and the paper.

Tolerances (FAST_RTOL = 1e-10):
* relative to the span: max|x_fast - x_ref| <= 1e-10 max|x_ref| and the same for x';
* pointwise: |x_fast - x_ref| <= 1e-10 |x_ref| wherever |x_ref| >= 1e-3 of the local
  state size max(|x|, |x'|/rate) (i.e. not near a zero of x), and the same for x';
* honesty of the estimate: at every point the actual error of the double-precision
  evaluation, relative to the state size, is <= its error_estimate.
Where a test needs the fast path to be used (the paper's scenarios), it also asserts that
nothing fell back, and where it needs the fallback, that the pure double values are off
by more than 1e-10 while method='auto' is not.
"""
import functools
import math

import mpmath
import numpy as np
import pytest
from scipy import special

from blade_osc.closed_form import closed_form
from blade_osc.closed_form_fast import FAST_RTOL, closed_form_fast
from blade_osc.params import RigParams
from blade_osc.scenarios import load_scenario
from rig_variants import heavier

SCENARIOS = ['transient_i', 'transient_ii', 'transient_iii', 'transient_iv', 'transient_v',
             'forced']
DAMPINGS = [0.0, 0.5, 1.0, 2.0]
POINTS = {'forced': 61}   # mpmath pays a quadrature per output interval


def rate(p):
    """The rate ClosedFormSolution and the fast path compare x' with x by."""
    return math.sqrt(p.k2 / p.mass + p.omega0 ** 2 + abs(p.angular_accel)
                     + p.damping_rate ** 2) or 1.0


@functools.lru_cache(maxsize=None)
def reference(p, t_end, points):
    t = np.linspace(0.0, t_end, points)
    x, v = closed_form(p, t)   # the default path is mpmath
    return t, x, v


def errors(p, t, x, v, x_ref, v_ref):
    """Span-relative errors of x and x', the worst pointwise one away from zeros of x
    (and x'), and the actual error relative to the state size at each point."""
    size = np.maximum(np.abs(x_ref), np.abs(v_ref) / rate(p))
    span = max(np.max(np.abs(x - x_ref)) / np.max(np.abs(x_ref)),
               np.max(np.abs(v - v_ref)) / np.max(np.abs(v_ref)))
    pointwise = 0.0
    for value, ref in ((x, x_ref), (v, v_ref)):
        away = np.abs(ref) >= 1e-3 * size * (rate(p) if ref is v_ref else 1.0)
        if np.any(away):
            pointwise = max(pointwise, np.max(np.abs(value - ref)[away] / np.abs(ref[away])))
    state = np.maximum(np.abs(x - x_ref), np.abs(v - v_ref) / rate(p)) / size
    return span, pointwise, state


def check(p, t_end, points, expect_fallback=None):
    """Fast ('auto' and pure double) against mpmath; returns (auto, fast) results."""
    t, x_ref, v_ref = reference(p, t_end, points)
    auto = closed_form_fast(p, t)
    fast = closed_form_fast(p, t, fallback=False)
    span, pointwise, _ = errors(p, t, auto.x, auto.xdot, x_ref, v_ref)
    assert span <= FAST_RTOL, span
    assert pointwise <= FAST_RTOL, pointwise
    # Wherever the estimate certified the double value, 'auto' returned that value.
    used = ~auto.fell_back
    assert np.array_equal(auto.x[used], fast.x[used])
    assert np.all(fast.error_estimate[used] <= FAST_RTOL)
    assert np.all(~(fast.error_estimate[auto.fell_back] <= FAST_RTOL))
    # The estimate does not understate the error of the double values.
    _, _, state = errors(p, t, fast.x, fast.xdot, x_ref, v_ref)
    finite = np.isfinite(fast.error_estimate)
    assert np.all(state[finite] <= np.maximum(fast.error_estimate[finite], 1e-15)), (
        np.max(state[finite] / fast.error_estimate[finite]))
    if expect_fallback is not None:
        assert auto.fell_back.any() == expect_fallback, auto.fallback_fraction
    return auto, fast


# -- 1. the paper's scenarios: all in double, <= 1e-10 -------------------------------------
@pytest.mark.parametrize('damping', DAMPINGS)
@pytest.mark.parametrize('name', SCENARIOS)
def test_scenarios_fast_without_fallback(name, damping):
    """Every scenario x damping on its span: <= 1e-10 (span and pointwise), every point
    certified by the double-precision path (no fallback), estimate <= 1e-10."""
    scenario = load_scenario(name, damping=damping)
    auto, fast = check(scenario.params, scenario.duration, POINTS.get(name, 101),
                       expect_fallback=False)
    assert np.max(fast.error_estimate) <= FAST_RTOL


@pytest.mark.parametrize('name', SCENARIOS)
def test_heavier_rig_fast_without_fallback(name):
    """The same at damping 0.5 with a 2.5 kg bead on a 2 kg m^2 shaft (heavier), through
    to 14 s, 4 s past the brake stop (at 10 s): every division by m or J_z counts."""
    scenario = load_scenario(name, damping=0.5)
    t_end = 14.0 if scenario.params.brake_torque > 0 else scenario.duration
    check(heavier(scenario.params), t_end, 57, expect_fallback=False)


@pytest.mark.parametrize('name,damping', [('transient_i', 0.0), ('transient_i', 1.0),
                                          ('forced', 1.0), ('forced', 0.5)])
def test_after_the_brake_stop(name, damping):
    """Through the stop at t_stop = 10 s to 14 s (omega = 0 afterwards, the stop state
    carried from the Weber segment), <= 1e-10, no fallback."""
    check(load_scenario(name, damping=damping).params, 14.0, 57, expect_fallback=False)


def test_closed_form_method_auto_and_default():
    """closed_form(method='auto') returns closed_form_fast's values; the default stays
    the mpmath path (bit for bit); unknown methods are refused; shape and order kept."""
    p = load_scenario('transient_ii').params
    t = np.array([[7.0, 0.0], [3.5, 9.0]])
    x_auto, v_auto = closed_form(p, t, method='auto')
    fast = closed_form_fast(p, t)
    assert x_auto.shape == v_auto.shape == (2, 2)
    assert np.array_equal(x_auto, fast.x) and np.array_equal(v_auto, fast.xdot)
    x_sorted = closed_form(p, np.sort(t.ravel()), method='auto')[0]
    assert np.array_equal(x_auto.ravel()[np.argsort(t.ravel())], x_sorted)
    x_ref, v_ref = closed_form(p, t)
    x_mp, v_mp = closed_form(p, t, method='mpmath')
    assert np.array_equal(x_ref, x_mp) and np.array_equal(v_ref, v_mp)
    assert np.max(np.abs(x_auto - x_ref)) <= FAST_RTOL * np.max(np.abs(x_ref))
    with pytest.raises(ValueError):
        closed_form(p, t, method='scipy')
    with pytest.raises(ValueError):
        closed_form(p, [-1.0], method='auto')
    assert closed_form_fast(p, []).x.shape == (0,)


@pytest.mark.parametrize('name', ['transient_i', 'transient_iv', 'transient_v', 'forced'])
def test_single_and_repeated_times(name):
    """Degenerate grids (t = 0 alone, repeated times, exactly the stop, past it, one time):
    the same 1e-10 (of each point's own |x| and |x'|), nothing falls back."""
    p = load_scenario(name).params
    for t in ([0.0], [0.0, 0.0], [10.0], [3.3], [12.0], [10.0, 10.0, 0.0], [5.0, 5.0]):
        fast = closed_form_fast(p, t)
        x_ref, v_ref = closed_form(p, t)
        assert not fast.fell_back.any(), t
        size = np.maximum(np.abs(x_ref), np.abs(v_ref) / rate(p))
        assert np.all(np.abs(fast.x - x_ref) <= FAST_RTOL * size), t
        assert np.all(np.abs(fast.xdot - v_ref) <= FAST_RTOL * rate(p) * size), t


# -- 2. hard cases ----------------------------------------------------------------------
@pytest.mark.parametrize('changes,t_end,points', [
    # q = 0.01 1/s: nu = 162, tau(0)^2 = 300 (far beyond hyp1f1's cheap regime)
    (dict(brake_torque=0.03), 20.0, 41),
    # nu even integers (the paper's pair degenerates there; ours does not)
    (dict(k2=9.9, damping=0.0), 10.0, 41),                     # nu = 16
    (dict(k2=8.95, damping=1.0), 10.0, 41),                    # nu = 14
    # driven: tau^2 from 0 (from rest) and up to 69 (omega0 = 5, k2 = 30)
    (dict(omega0=0.0, brake_torque=-0.3), 8.0, 41),
    (dict(omega0=5.0, brake_torque=-0.3, k2=30.0), 8.0, 41),
    # a braked shaft at rest stays at rest (constant omega = 0 from t = 0)
    (dict(omega0=0.0, brake_torque=0.3), 8.0, 41),
    # forced, with a stop at 5 s inside the span
    (dict(brake_torque=0.6, k2=3.0, x0=0.2, v0=-0.5, axial_force=0.5), 8.0, 41),
], ids=['q-small', 'nu-16', 'nu-14', 'rest-driven', 'driven-large-tau', 'rest-braked',
        'early-stop-forced'])
def test_hard_cases_in_double(changes, t_end, points):
    """<= 1e-10 and no fallback: the fast path certifies these itself."""
    check(RigParams(**changes), t_end, points, expect_fallback=False)


@pytest.mark.parametrize('damping,force', [
    (2.0, 0.0), (2.0 * (1 + 1e-10), 0.0), (2.0 * (1 - 1e-10), 0.0),
    (2.0 * (1 + 1e-7), 1.0), (2.0 * (1 - 1e-7), 1.0), (3.0, 1.0), (0.0, 1.0)])
def test_constant_omega_near_critical(damping, force):
    """Transient V (K = 1) at and around critical damping A = 2, forced or not, <= 1e-10
    with no fallback (stable e^{lambda+ u}, exprel forms; no cancellation at Omega = 0)."""
    p = load_scenario('transient_v', damping=damping, x0=0.5, v0=1.0, axial_force=force).params
    check(p, 10.0, 41, expect_fallback=False)


def test_constant_omega_exact_forms():
    """Elementary exact solutions: x = sin t (A = 0, K = 1) to 1e-15; critical damping
    x = e^{-t}(x0 + (v0 + x0) t) to 1e-14; zero stiffness K = 0 with f = 1 (and K = 1e-9,
    overdamped with lambda+ ~ -1e-9) to 1e-14 of the span (at A = 0.7 and f = 1.3, where
    f/A, f/A^2 and 1/A differ)."""
    t = np.linspace(0.0, 10.0, 101)
    x = closed_form_fast(load_scenario('transient_v', damping=0.0).params, t).x
    assert np.max(np.abs(x - np.sin(t))) <= 1e-15
    p = load_scenario('transient_v', damping=2.0, x0=0.5, v0=1.0).params
    x = closed_form_fast(p, t).x
    exact = np.exp(-t) * (p.x0 + (p.v0 + p.x0) * t)
    assert np.max(np.abs(x - exact)) <= 1e-14 * np.max(np.abs(exact))
    for k2 in (9.0, 9.0 + 1e-9):
        p = load_scenario('transient_v', k2=k2, damping=0.7, axial_force=1.3, x0=0.2,
                          v0=0.5).params
        fast = closed_form_fast(p, t)
        assert not fast.fell_back.any()
        x_ref = closed_form(p, t)[0]
        assert np.max(np.abs(fast.x - x_ref)) <= 1e-14 * np.max(np.abs(x_ref))
    A, f = p.damping_rate, p.axial_accel
    x_zero = p.x0 + f * t / A + (p.v0 - f / A) * -np.expm1(-A * t) / A
    assert (np.max(np.abs(closed_form_fast(p.replace(k2=9.0), t).x - x_zero))
            <= 1e-14 * np.max(np.abs(x_zero)))


def test_near_critical_difference_quotients():
    """(x(A = 2(1 + d)) - x(A = 2))/d from the fast path converges as d -> 0 like the
    mpmath one: d = 1e-7 and 1e-6 quotients agree to 1e-3 of their size (the fast path
    is accurate to ~1e-16 here, so d = 1e-10 would only show rounding)."""
    t = np.linspace(0.0, 10.0, 41)
    base = dict(x0=0.5, v0=1.0)
    x_crit = closed_form_fast(load_scenario('transient_v', damping=2.0, **base).params, t).x
    quotient = {}
    for d in (1e-6, 1e-7):
        p = load_scenario('transient_v', damping=2.0 * (1 + d), **base).params
        quotient[d] = (closed_form_fast(p, t).x - x_crit) / d
    scale = np.max(np.abs(quotient[1e-7]))
    assert scale > 0.1
    assert np.max(np.abs(quotient[1e-6] - quotient[1e-7])) <= 1e-3 * scale


# -- 3. the automatic choice falls back where double precision is wrong -------------------
@pytest.mark.parametrize('changes,t_end,points', [
    # tau(0)^2 = 270: the solution is recessive at large |tau|, where the Kummer pair
    # cancels ~100 digits (mpmath raises its own precision there).
    (dict(omega0=9.0, brake_torque=0.3, damping=3.0), 35.0, 71),
    # driven and forced: the variation-of-constants kernel cancels beyond the turning
    # point.
    (dict(brake_torque=-0.3, axial_force=-2.0), 6.0, 31),
    # k2/m small against the brake: nu = 0.23, the whole span beyond the turning point.
    (dict(k2=0.5, damping=0.5), 10.0, 41),
], ids=['large-tau-recessive', 'driven-forced', 'weak-spring'])
def test_auto_falls_back_where_double_is_wrong(changes, t_end, points):
    """Pure double precision (fallback=False) is off by > 1e-10 of the span somewhere;
    method='auto' stays within 1e-10 (span and pointwise) because the estimate sent those
    points to mpmath, while it still keeps the double value at every point it certified."""
    p = RigParams(**changes)
    t, x_ref, v_ref = reference(p, t_end, points)
    fast = closed_form_fast(p, t, fallback=False)
    span_fast = errors(p, t, fast.x, fast.xdot, x_ref, v_ref)[0]
    assert span_fast > 1e-10, span_fast
    auto, _ = check(p, t_end, points, expect_fallback=True)
    x_auto, _ = closed_form(p, t, method='auto')
    assert np.array_equal(x_auto, auto.x)


def test_uv_pair_rescues_large_tau_points():
    """In the large-tau case the points far beyond the turning point (s = |tau| >= 9.3
    for nu = 12.4) are certified with pbdv/pbvv (U, V), which is a numerically
    satisfactory pair there; the others fall back (the Kummer pair's cell-to-cell checks
    cannot be resolved in double through the region where it cancels), and 'auto' is
    exact to 1e-10 at all of them."""
    p = RigParams(omega0=9.0, brake_torque=0.3, damping=3.0)
    t = np.linspace(0.0, 35.0, 71)
    auto = closed_form_fast(p, t)
    s = np.abs(p.omega0 + p.angular_accel * np.minimum(t, 30.0)) / math.sqrt(0.3)
    assert not auto.fell_back[s >= 9.5].any()
    assert auto.fell_back[s < 9.0].all()
    assert 0.3 < auto.fallback_fraction < 0.8


def test_a_time_exactly_at_the_stop_is_the_stop_state():
    """A time exactly at the stop gets the stop state (the last Weber point) whether later
    times are asked for or not, also where the (U, V) pair rescues points before it; its
    estimate without later times (the Weber one plus 2 eps of rounding) is not above the
    one with them, and the other points' are the same."""
    p = RigParams(omega0=9.0, brake_torque=0.3, damping=3.0)
    t_stop = p.omega0 * p.shaft_inertia / p.brake_torque
    t = np.linspace(0.0, t_stop, 31)
    alone = closed_form_fast(p, t, fallback=False)
    later = closed_form_fast(p, np.append(t, t_stop + 2.0), fallback=False)
    assert np.array_equal(alone.x, later.x[:-1])
    assert np.array_equal(alone.xdot, later.xdot[:-1])
    assert np.array_equal(alone.error_estimate[:-1], later.error_estimate[:-2])
    assert alone.error_estimate[-1] <= later.error_estimate[-2]
    assert (alone.error_estimate <= FAST_RTOL).any()   # the rescue did certify some


def test_outside_the_domain_everything_falls_back():
    """nu > 250 (|alpha| tiny against k2/m): no double evaluation is attempted; 'auto'
    returns mpmath's values exactly."""
    p = RigParams(brake_torque=0.018, omega0=0.5)   # nu = 270
    t = np.linspace(0.0, 2.0, 5)
    auto = closed_form_fast(p, t)
    assert auto.fell_back.all()
    x_ref, v_ref = closed_form(p, t)
    assert np.array_equal(auto.x, x_ref) and np.array_equal(auto.xdot, v_ref)


# -- 4. the estimate sees an error hyp1f1 could make ---------------------------------------
@pytest.mark.parametrize('cell', ['first', 'middle'])
@pytest.mark.parametrize('name', ['transient_i', 'transient_iii', 'transient_iv', 'forced'])
def test_the_estimate_covers_an_anchor_error_the_wronskian_cannot_see(name, cell, monkeypatch):
    """One cell's hyp1f1 anchors off by y1 += 1e-8 y2 (and y1' += 1e-8 y2'): still an exact
    basis with W = 1, so only the cell-to-cell mismatches can reveal it. The double values
    are then off by 6e-10 to 1e-8 of the state; the estimate is not below the actual error
    at any point (the mismatch carried by the computed basis in the oscillatory region,
    transient I, by the Gronwall bound beyond the turning point, transient IV), and
    'auto' sends every point it cannot certify to mpmath: <= 1e-10 of the state size."""
    from blade_osc import closed_form_fast as fast_module
    anchors = fast_module._kummer_direct

    def off_by_a_little(nu, s):
        out = anchors(nu, s)
        k = 1 if cell == 'first' else np.size(s) // 2   # cell 0 holds t = 0 (s0) here
        out[0, k] += 1e-8 * out[2, k]
        out[1, k] += 1e-8 * out[3, k]
        return out
    monkeypatch.setattr(fast_module, '_kummer_direct', off_by_a_little)
    scenario = load_scenario(name)
    t, x_ref, v_ref = reference(scenario.params, scenario.duration, POINTS.get(name, 101))
    fast = closed_form_fast(scenario.params, t, fallback=False)
    _, _, actual = errors(scenario.params, t, fast.x, fast.xdot, x_ref, v_ref)
    assert np.max(actual) > 3 * FAST_RTOL, np.max(actual)   # there to be seen, and to matter
    assert np.all(actual <= np.maximum(fast.error_estimate, 1e-15)), (
        np.max(actual / fast.error_estimate))
    auto = closed_form_fast(scenario.params, t)
    assert auto.fell_back.any()
    # What the estimate certifies: relative to the state size (a certified point near a
    # zero of x may be off by more than 1e-10 of |x| there, unlike the usual ~1e-14).
    span, _, state = errors(scenario.params, t, auto.x, auto.xdot, x_ref, v_ref)
    assert span <= FAST_RTOL and np.max(state) <= FAST_RTOL, (span, np.max(state))


@pytest.mark.parametrize('reach', [4.0, 4.5, 5.0])
@pytest.mark.parametrize('name', ['transient_i', 'transient_iii', 'transient_iv', 'forced'])
def test_the_estimate_covers_the_taylor_truncation_of_wider_cells(name, reach, monkeypatch):
    """Cells wider than the module's (_TAYLOR_REACH 3), so that the Taylor series' truncation
    shows (transient IV at reach 5: 2.5e-10 of the state): the estimate is not below the
    actual error anywhere, and 'auto' stays within 1e-10. Two guards stand behind it, each
    enough alone (so dropping one passes): cells whose majorant tail exceeds 1e-14 of the
    sum are not trusted (their points fall back), and the tail is part of the estimate.
    Without both, the estimate misses the truncation (tried)."""
    from blade_osc import closed_form_fast as fast_module
    monkeypatch.setattr(fast_module, '_TAYLOR_REACH', reach)
    scenario = load_scenario(name)
    t, x_ref, v_ref = reference(scenario.params, scenario.duration, 61)
    fast = closed_form_fast(scenario.params, t, fallback=False)
    _, _, actual = errors(scenario.params, t, fast.x, fast.xdot, x_ref, v_ref)
    assert np.all(actual <= np.maximum(fast.error_estimate, 1e-15)), (
        np.max(actual / fast.error_estimate))
    auto = closed_form_fast(scenario.params, t)
    span, _, state = errors(scenario.params, t, auto.x, auto.xdot, x_ref, v_ref)
    assert span <= FAST_RTOL and np.max(state) <= FAST_RTOL, (span, np.max(state))


def test_gauss_legendre_pieces_meet_their_stated_accuracy():
    """The forcing integrals' rule: _GL_NODES nodes on pieces of _GL_REACH / rate, for
    which the estimate allows _GL_ACCURACY of the integral of |integrand|. Checked on
    e^(lambda t) for every direction of lambda with |lambda| = rate (growth, decay and
    oscillation at the local rate), against the exact integral."""
    from blade_osc.closed_form_fast import _GL_ACCURACY, _GL_NODES, _GL_REACH
    nodes, weights = np.polynomial.legendre.leggauss(_GL_NODES)
    for angle in np.linspace(0.0, math.pi, 25):
        lam = _GL_REACH * complex(math.cos(angle), math.sin(angle))   # on [0, 1]
        quadrature = np.sum(weights / 2 * np.exp(lam * (nodes + 1) / 2))
        exact = complex(mpmath.expm1(lam) / lam)
        of_abs = math.expm1(lam.real) / lam.real if abs(lam.real) > 1e-12 else 1.0
        assert abs(quadrature - exact) <= _GL_ACCURACY * of_abs, (angle, quadrature - exact)


# -- 5. random parameters: the estimate is honest ----------------------------------------
@pytest.mark.parametrize('seed', range(10))
def test_random_parameters(seed):
    """Random rig (k2 in [1, 40], damping in [0, 3], |brake| in [0.1, 0.5] N m (braking
    when forced, so the mpmath reference stays quick), omega0 in [0, 5], forced every
    other seed; then m and J_z scaled by [0.3, 3] each, heavier) over [0, 6] s: 'auto'
    <= 1e-10 (span and pointwise), and the estimate is never below the actual error of
    the double values."""
    rng = np.random.default_rng(seed)
    forced = seed % 2 == 1
    brake = float(rng.uniform(0.1, 0.5)) * (1 if forced or rng.random() < 0.5 else -1)
    p = RigParams(k2=float(rng.uniform(1, 40)), damping=float(rng.uniform(0, 3)),
                  brake_torque=brake, omega0=float(rng.uniform(0, 5)),
                  x0=float(rng.uniform(-0.5, 0.5)), v0=float(rng.uniform(-1, 1)),
                  axial_force=float(rng.uniform(-1, 1)) if forced else 0.0)
    # The same motion with another m and J_z (drawn after the rest, which stays as it was).
    check(heavier(p, float(rng.uniform(0.3, 3)), float(rng.uniform(0.3, 3))), 6.0, 25)


# -- 6. why not parabolic cylinder functions everywhere ------------------------------------
def test_pbdv_pbvv_lose_digits_where_they_are_not_trusted():
    """scipy's pbdv/pbvv against mpmath (D_nu = pcfd, V(a, .) = pcfv, a = -nu - 1/2):
    pbdv at negative arguments (nu = 15.75 and 2.7, x = -6) is off by > 1e-3 and > 1e-6,
    pbdv near x = 5.8 for nu = -0.9 by > 1e-9, and pbvv inside the oscillatory region
    (nu = 15.75, x = 7.8) by > 1e-3. The fast path never calls pbdv with a negative
    argument, its (U, V) bounds are inf where these values are wrong, and where the bounds
    are finite the actual errors are within them."""
    from importlib import import_module
    fast = import_module('blade_osc.closed_form_fast')

    def rel(value, ref):
        return abs(value - float(ref)) / abs(float(ref))

    with mpmath.workdps(30):
        assert rel(special.pbdv(15.75, -6.0)[0], mpmath.pcfd(15.75, -6.0)) > 1e-3
        assert rel(special.pbdv(2.7, -6.0)[0], mpmath.pcfd(2.7, -6.0)) > 1e-6
        assert rel(special.pbdv(-0.9, 5.8)[0], mpmath.pcfd(-0.9, 5.8)) > 1e-9
        assert rel(special.pbvv(15.75, 7.8)[0], mpmath.pcfv(-16.25, 7.8)) > 1e-3
        for nu, xi in ((15.75, 7.8), (-0.9, 5.8), (2.7, 6.0)):
            assert np.all(np.isinf(fast._weber_uv(nu, np.array([xi / math.sqrt(2)]))[1]))
        for nu, s in ((12.4, 10.0), (49.0, 15.0), (0.0, 8.0), (70.0, 20.0)):
            u, bound = fast._weber_uv(nu, np.array([s]))
            assert np.all(np.isfinite(bound))
            xi = mpmath.sqrt(2) * s
            a = -mpmath.mpf(nu) - mpmath.mpf(1) / 2
            ref = [mpmath.pcfd(nu, xi),
                   mpmath.sqrt(2) * mpmath.diff(lambda z: mpmath.pcfd(nu, z), xi),
                   mpmath.pcfv(a, xi),
                   mpmath.sqrt(2) * mpmath.diff(lambda z: mpmath.pcfv(a, z), xi)]
            for value, r, b in zip(u[:, 0], ref, bound[:, 0]):
                assert abs(value - float(r)) <= b
