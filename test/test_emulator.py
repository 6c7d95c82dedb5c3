"""Emulator (commands, end stops) and Pacer, without ROS.

End-stop times and rebounds are checked against an independent reference:
scipy's DOP853 (rtol 1e-13) on a right-hand side written here, with event
location for the impact.
"""
import dataclasses
import math
import random
import re

import numpy as np
import pytest
from hypothesis import given, HealthCheck, settings, strategies as st
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from blade_osc import load_scenario, RigParams
from blade_osc.emulator import Emulator, Limits
from blade_osc.pacing import Pacer
from blade_osc.simulate import simulate

DT = 1e-3


def scenario(name, **changes):
    return load_scenario(name, **changes).params


def rhs_for(p):
    m = p.mass

    def omega(t):
        w = p.omega0 - p.brake_torque / p.shaft_inertia * t
        return max(w, 0.0) if p.brake_torque > 0.0 else w

    def rhs(t, y):
        _, x, v, z, w = y
        om = omega(t)
        return [om, v, (p.axial_force - p.damping * v - (p.k2 - m * om * om) * x) / m,
                w, -p.k1 / m * z - p.gravity]
    return rhs


def reference_impact(p, t_end=10.0):
    """(t_hit, state at the hit) from DOP853 with a terminal event on |x| = L."""
    def leaves(t, y):
        return abs(y[1]) - p.half_length
    leaves.terminal, leaves.direction = True, 1.0
    sol = solve_ivp(rhs_for(p), (0.0, t_end), [0.0, p.x0, p.v0, p.z0, p.zdot0],
                    method='DOP853', rtol=1e-13, atol=1e-15, events=[leaves])
    assert sol.t_events[0].size, 'the reference never reaches the end stop'
    return float(sol.t_events[0][0]), sol.y_events[0][0]


def run(em, steps):
    """Advance step by step, returning (t, state) after each step."""
    out = []
    for _ in range(steps):
        assert em.advance(1)
        out.append((em.t, em.state))
    return out


# -- commands -------------------------------------------------------------------

BAD_VALUES = [math.nan, math.inf, -math.inf, 1, 0, '1.0', None, True, 1 + 0j,
              np.float32(1.0)]


@pytest.mark.parametrize('kind', ['brake_torque', 'omega_cmd'])
def test_refused_commands_are_counted_and_change_nothing(kind):
    limits = dict(max_brake_torque=10.0, max_omega=100.0)
    limit = limits['max_brake_torque' if kind == 'brake_torque' else 'max_omega']
    bad = BAD_VALUES + [math.nextafter(limit, math.inf), -math.nextafter(limit, math.inf),
                        1e308, -5 * limit]
    p = scenario('transient_i')
    a, b = Emulator(p, DT, Limits(**limits)), Emulator(p, DT, Limits(**limits))

    def command(em, value):
        return (em.command_brake_torque if kind == 'brake_torque' else em.command_omega)(value)

    good = [0.5, -limit, limit, 2.0]  # exactly at the limit is allowed
    for i, value in enumerate(bad):
        reason = command(a, value)
        assert isinstance(reason, str) and 'refused' in reason, value
        if i % 4 == 0:  # interleave accepted commands, the same on both
            g = good[(i // 4) % len(good)]
            assert command(a, g) is None and command(b, g) is None
        a.advance(7)
        b.advance(7)
        assert a.state == b.state and a.omega() == b.omega()
        assert (a.mode, a.command) == (b.mode, b.command)
    assert a.refused[kind] == len(bad)
    assert a.counters()['commands_refused'] == len(bad)
    assert a.accepted == b.accepted
    assert a.counters()['commands_accepted'] == b.counters()['commands_accepted'] > 0
    assert b.counters()['commands_refused'] == 0


@pytest.mark.parametrize('params, limits, words', [
    (RigParams(brake_torque=-4.5), Limits(max_brake_torque=4.0), 'brake_torque = -4.5'),
    (RigParams(omega0=21.0), Limits(max_omega=20.0), 'omega0 = 21'),
])
def test_a_starting_law_beyond_the_command_limits_is_refused(params, limits, words):
    """The parameters' brake_torque is the first command, at start and at
    every reset: a limit that binds the commands binds it too."""
    with pytest.raises(ValueError, match=words):
        Emulator(params, DT, limits)
    em = Emulator(params.replace(brake_torque=4.0, omega0=20.0), DT, limits)  # at the limits
    em.set_params(params)
    with pytest.raises(ValueError, match=words):
        em.reset()


def test_a_rig_faster_than_the_step_is_refused_at_start_and_as_a_change():
    """k2 = 1e7 N/m at 1 kHz: RK4 would amplify the spring's 3162 1/s oscillation into
    noise (integrator.step_problem); a max_omega of 3000 rad/s lets the rotation's decay
    of -3000 1/s in."""
    with pytest.raises(ValueError, match='has an oscillation at 3162 1/s.*raise integration_rate'):
        Emulator(RigParams(k2=1e7), DT)
    with pytest.raises(ValueError, match='the bead at omega = 3000 rad/s has a decay'):
        Emulator(RigParams(), DT, Limits(max_omega=3000.0))
    em = Emulator(RigParams(), DT)
    with pytest.raises(ValueError, match='k2 = 1e\\+07 N/m'):
        em.set_params(RigParams(k2=1e7))
    assert em.params == RigParams() and em.integrator.params == RigParams()  # kept
    em.set_params(RigParams(k2=1e5))  # 316 1/s: 0.32 of a radian a step
    assert em.integrator.coefficients.k2_rate == 1e5
    assert Emulator(RigParams(k2=1e7), DT / 10).params.k2 == 1e7  # a finer step follows it


def test_lower_limits_are_checked_against_the_command_in_force():
    """A limit lowered below the command in force would leave a command that
    is refused when sent integrated: command_problem names it; a command
    within the new limit clears it; the rig's own brake is not checked."""
    em = Emulator(RigParams(), DT)
    assert em.command_problem(Limits(max_brake_torque=0.3)) is None  # the starting 0.3 N*m
    assert em.command_omega(50.0) is None
    lower = Limits(max_omega=10.0)
    assert 'omega_cmd in force, 50.0 rad/s' in em.command_problem(lower)
    assert em.command_problem(Limits(max_omega=50.0)) is None
    assert em.command_omega(5.0) is None and em.command_problem(lower) is None
    assert em.command_brake_torque(-8.0) is None
    assert 'brake_torque in force, -8.0 N*m' in em.command_problem(Limits(max_brake_torque=1.0))
    assert em.command_problem(Limits(max_omega=1.0)) is None  # a torque is not an omega_cmd
    em.set_interlock(True)  # brakes with max_brake_torque, 10 N*m
    assert (em.mode, em.command) == ('interlock', 10.0)
    assert em.command_problem(Limits(max_brake_torque=1.0)) is None


def test_numpy_float64_is_a_float():
    em = Emulator(RigParams(), DT)
    assert em.command_brake_torque(np.float64(1.0)) is None
    assert em.command_omega(np.float64(2.0)) is None


def test_brake_command_decelerates_and_stops_without_reversing():
    p = RigParams(shaft_inertia=2.0, brake_torque=0.0, omega0=3.0)
    em = Emulator(p, DT)
    em.advance(100)
    assert em.omega() == (3.0, 0.0)
    assert em.command_brake_torque(1.0) is None  # omega' = -1/2 rad/s^2: stops 6 s later
    t_cmd = em.t
    omegas, omega_dots, times = [], [], []
    for _ in range(7000):
        em.advance(1)
        w, wd = em.omega()
        omegas.append(w)
        omega_dots.append(wd)
        times.append(em.t)
    omegas, omega_dots, times = map(np.array, (omegas, omega_dots, times))
    braking = times < t_cmd + 6.0 - 1e-9
    assert np.max(np.abs(omegas[braking] - (3.0 - 0.5 * (times[braking] - t_cmd)))) <= 1e-12
    assert np.all(omega_dots[braking] == -0.5)
    assert np.all(omegas >= 0.0)
    assert np.all(omegas[~braking] == 0.0) and np.all(omega_dots[~braking] == 0.0)
    assert em.efforts()[0] == 0.0  # J_z omega' once held


def test_the_interlock_brakes_refuses_every_other_command_and_survives_a_reset():
    p = RigParams(shaft_inertia=2.0, brake_torque=0.0, omega0=3.0)
    em = Emulator(p, DT, Limits(max_brake_torque=4.0))
    em.set_command_timeout(0.3)  # s: longer than the 0.1 s before the interlock, not the 0.5 in it
    assert em.command_omega(8.0) is None
    em.advance(100)
    omega_at = em.omega()[0]
    em.set_interlock(True)
    assert (em.mode, em.command) == ('interlock', 4.0)
    before = em.counters()
    assert 'interlock' in em.command_omega(9.0) and 'interlock' in em.command_brake_torque(-1.0)
    assert 'interlock' in em.command_brake_torque(0.0)  # a free shaft is an override too
    assert 'must be finite' in em.command_brake_torque(math.nan)  # bad input: counted as such
    # A brake, the monitor's own whatever its max_brake_torque, changes nothing.
    assert em.command_brake_torque(4.0) is None and em.command_brake_torque(0.5) is None
    assert (em.mode, em.command) == ('interlock', 4.0)
    after = em.counters()
    assert after['interlock_refused'] == before['interlock_refused'] + 3
    assert after['commands_refused'] == before['commands_refused'] + 1
    assert after['commands_accepted'] == before['commands_accepted'] + 2
    em.advance(500)  # 0.5 s at omega' = -4 / 2, and no command timeout takes over
    assert em.omega() == (pytest.approx(omega_at - 1.0, abs=1e-9), -2.0)
    assert (em.mode, em.timed_out) == ('interlock', False)
    em.reset()  # back to t = 0 and the brake law of the parameters (none): still braked
    assert (em.mode, em.command, em.omega()[1]) == ('interlock', 4.0, -2.0)
    em.advance(400)  # 0.4 s since the reset: longer than the timeout, which the latch holds off
    em.set_interlock(False)  # released: the brake holds until the next command
    assert (em.mode, em.command) == ('torque', 4.0)
    em.advance(290)  # the timeout counts from the release: not yet
    assert em.omega()[1] == -2.0 and (em.mode, em.timed_out) == ('torque', False)
    em.advance(20)
    assert (em.mode, em.timed_out) == ('timeout', True)  # 0.3 s after the release
    assert em.command_brake_torque(-1.0) is None
    em.advance(10)
    assert em.omega()[1] == 0.5 and em.mode == 'torque'


def test_a_timeout_before_the_interlock_is_rearmed_by_the_release():
    """A command timeout that fired before the interlock left timed_out set through
    it, so after the release the watchdog never ran again (README: the command
    timeout counts from the release)."""
    em = Emulator(RigParams(brake_torque=0.0, omega0=3.0), DT, Limits(max_brake_torque=4.0))
    em.set_command_timeout(0.5)
    em.advance(600)
    assert (em.mode, em.timed_out, em.command_timeouts) == ('timeout', True, 1)
    em.set_interlock(True)
    em.advance(100)
    em.set_interlock(False)
    assert (em.mode, em.timed_out) == ('torque', False)
    em.advance(490)   # 0.49 s after the release: not yet
    assert (em.mode, em.command_timeouts) == ('torque', 1)
    em.advance(20)
    assert (em.mode, em.timed_out, em.command_timeouts) == ('timeout', True, 2)
    assert em.timed_out_at == pytest.approx(0.7 + 0.5, abs=2 * DT)
    # What the diagnostics and the log quote: the timeout that fired, not a later setting.
    em.set_command_timeout(0.0)
    assert (em.timed_out, em.timed_out_after) == (True, 0.5)


@pytest.mark.parametrize('changes, words', [
    (dict(max_brake_torque=0.0), 'max_brake_torque = 0.0: must be a finite number > 0'),
    (dict(max_omega=-1.0), 'max_omega = -1.0: must be'),
    (dict(max_angular_accel=0.0), 'max_angular_accel = 0.0: must be'),
    (dict(max_brake_torque=math.inf), 'max_brake_torque = inf'),
    (dict(max_omega=math.nan), 'max_omega = nan'),
    (dict(end_stop='stick'), "end_stop = 'stick'"),
    (dict(restitution=1.5), 'restitution = 1.5: must be in [0, 1]'),
    (dict(restitution=-0.1), 'restitution = -0.1'),
])
def test_limits_refuse_what_the_sims_parameters_would(changes, words):
    """The core without ROS (scripts, simulate's users) gets the same ranges as the
    sim's parameters: a restitution above 1 would make each bounce gain energy."""
    with pytest.raises(ValueError, match=re.escape(words)):
        Limits(**changes)
    edge = {'max_brake_torque': 1e-9, 'restitution': 1.0}
    assert Limits(**edge).restitution == 1.0 and Limits(restitution=0.0).restitution == 0.0


def test_joint_efforts_are_the_forces_on_each_joint():
    """bead_joint: axial force - k2 x - c x' (N); lift_joint: -k1 z (N); rotor_joint:
    J_z omega' (N*m). Checked with every term non-zero and against a hand sum."""
    p = RigParams(k1=7.0, k2=3.0, damping=0.4, axial_force=0.25, x0=0.3, v0=-0.8,
                  shaft_inertia=2.0, brake_torque=0.5)
    em = Emulator(p, DT)
    em.reset()
    em.integrator.state[3], em.integrator.state[4] = 0.02, 0.1   # the hub off its rest
    rotor, bead, lift = em.efforts()
    assert rotor == pytest.approx(2.0 * -0.5 / 2.0)
    assert bead == pytest.approx(0.25 - 3.0 * 0.3 - 0.4 * -0.8) and bead > 0.25 - 0.9
    assert lift == pytest.approx(-7.0 * 0.02)


def test_couple_shaft_set_live_waits_for_the_reset():
    """README: couple_shaft applies at the next reset. Set live, the shaft is
    not coupled yet: same paper-model stepping and efforts as without it."""
    p = scenario('transient_i')
    plain, live = Emulator(p, DT), Emulator(p, DT)
    live.set_params(p.replace(couple_shaft=True))
    plain.advance(200)
    live.advance(200)
    assert live.integrator.richer is None and not live.integrator.coupled
    assert live.state == plain.state and live.efforts() == plain.efforts()
    live.reset()
    assert live.integrator.coupled and live.integrator.richer is not None


def test_negative_torque_drives():
    em = Emulator(RigParams(shaft_inertia=2.0, brake_torque=0.0), DT)
    assert em.command_brake_torque(-1.0) is None
    em.advance(10_000)
    omega, omega_dot = em.omega()
    assert omega == pytest.approx(3.0 + 0.5 * 10.0, abs=1e-9)
    assert omega_dot == 0.5
    assert em.efforts()[0] == pytest.approx(1.0)


@pytest.mark.parametrize('setpoint', [7.0, -4.0, 3.0])
def test_omega_command_ramps_and_holds(setpoint):
    accel = 2.0
    em = Emulator(RigParams(), DT, Limits(max_angular_accel=accel))
    em.advance(10)
    w0, _ = em.omega()
    assert em.command_omega(setpoint) is None and em.mode == 'omega'
    t_cmd, t_reach = em.t, em.t + abs(setpoint - w0) / accel
    previous = w0
    for _ in range(8000):
        em.advance(1)
        w, wd = em.omega()
        assert abs(w - previous) <= accel * DT * (1 + 1e-9)
        if em.t < t_reach - 1e-9:
            assert w == pytest.approx(w0 + math.copysign(accel, setpoint - w0) * (em.t - t_cmd),
                                      abs=1e-12)
        else:
            assert (w, wd) == (setpoint, 0.0)
        previous = w
    assert em.omega() == (setpoint, 0.0)


def test_mode_switches_keep_omega_continuous():
    rng = random.Random(7)
    limits = Limits(max_brake_torque=5.0, max_omega=20.0, max_angular_accel=3.0)
    p = RigParams()
    em = Emulator(p, DT, limits)
    bound = max(limits.max_angular_accel, limits.max_brake_torque / p.shaft_inertia) * DT
    previous = em.omega()[0]
    for i in range(300):
        before = em.omega()
        if i % 2:
            assert em.command_omega(rng.uniform(-20.0, 20.0)) is None
            assert em.mode == 'omega'
        else:
            assert em.command_brake_torque(rng.uniform(-5.0, 5.0)) is None
            assert em.mode == 'torque'
        assert em.omega()[0] == before[0]  # no jump at the switch
        for _ in range(rng.randint(1, 40)):
            em.advance(1)
            w = em.omega()[0]
            assert abs(w - previous) <= bound * (1 + 1e-9)
            previous = w


def test_set_max_angular_accel_replans_the_ramp():
    em = Emulator(RigParams(), DT, Limits(max_angular_accel=1.0))
    em.command_omega(10.0)
    em.advance(1000)
    w = em.omega()[0]
    em.set_max_angular_accel(4.0)
    assert em.omega()[0] == w
    em.advance(500)
    assert em.omega()[0] == pytest.approx(w + 2.0, abs=1e-9)


# -- end stops ------------------------------------------------------------------

@pytest.mark.parametrize('v0', [1.0, -1.0])
@pytest.mark.parametrize('damping', [0.0, 0.5, 1.0, 2.0])
def test_halt_latches_at_the_first_crossing(damping, v0):
    p = scenario('transient_iv', damping=damping, v0=v0)
    side = math.copysign(p.half_length, v0)
    em = Emulator(p, DT, Limits(end_stop='halt'))
    traj = simulate(p, 10.0, DT)
    t_ref, _ = reference_impact(p)
    rows = run(em, 3000)
    assert abs(em.t_end_stop - traj.t_exit) <= 1e-9
    assert abs(em.t_end_stop - t_ref) <= 1e-9
    assert em.end_stop_hits == 1
    for k, (t, (theta, x, xdot, z, zdot)) in enumerate(rows, start=1):
        if t < em.t_end_stop:
            # before the hit: the same steps as simulate()
            assert x == pytest.approx(traj.x[k], abs=1e-12)
            assert abs(x) < p.half_length
        else:
            assert (x, xdot) == (side, 0.0)
    # the bead stays latched whatever the shaft does
    em.command_brake_torque(10.0)
    em.advance(2000)
    assert em.state[1:3] == (side, 0.0)


@pytest.mark.parametrize('restitution', [0.25, 0.5, 1.0])
def test_bounce_rebounds_with_restitution(restitution):
    # Transient I (restoring spring) thrown hard at +L: it hits, rebounds, and swings back.
    p = scenario('transient_i', v0=3.0)
    em = Emulator(p, DT, Limits(end_stop='bounce', restitution=restitution))
    t_hit, y_hit = reference_impact(p)
    assert y_hit[1] == pytest.approx(1.0) and y_hit[2] > 0.5
    while em.end_stop_hits == 0:
        em.advance(1)
        assert abs(em.state[1]) <= p.half_length
    assert abs(em.t_end_stop - t_hit) <= 1e-9
    # reference after the impact: x = L, xdot = -e * impact speed, to the end of the step
    y_after = np.array(y_hit, dtype=float)
    y_after[1], y_after[2] = p.half_length, -restitution * y_hit[2]
    sol = solve_ivp(rhs_for(p), (t_hit, em.t), y_after, method='DOP853', rtol=1e-13,
                    atol=1e-15)
    expected = sol.y[:, -1]
    assert em.t - t_hit < DT
    assert np.max(np.abs(np.array(em.state) - expected)) <= 1e-9
    assert em.state[2] < 0.0 and em.latched_at == 0.0
    # and on for 10 s: never beyond the stops
    for _ in range(10_000):
        em.advance(1)
        assert abs(em.state[1]) <= p.half_length
    assert em.failure is None


def test_t_end_stop_stays_the_first_impact_of_many():
    """README: t_end_stop is the first impact since the start or reset. Transient IV
    (centrifugal, outward) bounces on +L again and again."""
    em = Emulator(scenario('transient_iv'), DT, Limits(end_stop='bounce', restitution=0.5))
    while em.end_stop_hits == 0:
        em.advance(1)
    first = em.t_end_stop
    em.advance(2000)
    assert em.end_stop_hits >= 3 and em.t_end_stop == first


def test_bounce_with_outward_push_never_passes_the_stop():
    p = scenario('transient_iv')  # centrifugal term wins: the bead keeps coming back to +L
    em = Emulator(p, DT, Limits(end_stop='bounce', restitution=0.8))
    for _ in range(5000):
        em.advance(1)
        assert abs(em.state[1]) <= p.half_length
    assert em.end_stop_hits > 3


@pytest.mark.parametrize('end_stop', ['halt', 'bounce'])
def test_coarse_steps_never_integrate_past_the_stop(end_stop):
    # 50 m/s at dt = 0.05 s would carry the bead 2.5 m past the stop in one step.
    # (max_omega 10 rad/s: at the default 100 the rotation's decay is too fast for 50 ms.)
    p = RigParams(v0=50.0, k2=1.0, omega0=0.0, brake_torque=0.0)
    em = Emulator(p, 0.05, Limits(end_stop=end_stop, restitution=1.0, max_omega=10.0))
    for _ in range(400):
        assert em.advance(1)
        assert abs(em.state[1]) <= p.half_length
        assert all(map(math.isfinite, em.state))


def test_bounce_rest_is_released_when_pulled_inward():
    p = scenario('transient_iv')
    em = Emulator(p, DT, Limits(end_stop='bounce', restitution=0.5))
    em.advance(5000)  # bounces die out against +L while the shaft speeds up
    assert em.state[1] == 1.0
    em.command_omega(0.0)  # stop the shaft: only the spring (k2 = 8 N/m) acts, inward
    em.advance(10_000)
    assert em.state[1] < 0.9


def test_a_halt_holds_until_reset_when_end_stop_becomes_bounce():
    """end_stop applies at the next hit: a bead halted on the stop stays
    there when end_stop is set to bounce meanwhile, with the pull inward
    (before, the halt turned into a bounce-mode rest and the bead left the
    stop without ~/reset); reset() frees it."""
    p = scenario('transient_iv')
    em = Emulator(p, DT, Limits(end_stop='halt'))
    em.advance(5000)
    assert em.state[1] == 1.0 and em.end_stop_hits == 1
    em.limits.end_stop = 'bounce'  # as the sim applies a live parameter
    em.command_omega(0.0)  # only the spring acts: inward
    em.advance(10_000)
    assert (em.state[1], em.state[2], em.end_stop_hits) == (1.0, 0.0, 1)
    em.reset()
    assert em.latched_at == 0.0 and not em.halted
    em.advance(100)
    assert abs(em.state[1]) < 1.0


def test_a_bounce_rest_is_still_released_when_end_stop_becomes_halt():
    """The other way round: a bead resting on the stop in bounce mode keeps
    that mode's release (end_stop halt applies at the next hit)."""
    p = scenario('transient_iv')
    em = Emulator(p, DT, Limits(end_stop='bounce', restitution=0.5))
    em.advance(5000)
    assert em.state[1] == 1.0
    em.limits.end_stop = 'halt'
    em.command_omega(0.0)
    em.advance(10_000)
    assert em.state[1] < 0.9


@pytest.mark.parametrize('max_angular_accel', [0.37, 0.5, 1.0, 2.0])
def test_bounce_rest_leaves_the_stop_when_the_pull_turns_inward(max_angular_accel):
    """A bead resting on +L leaves it at the instant inside a step where the
    pull turns inward, not at the step's end: no impact is counted on the way
    out, and the motion after it is the one that starts at that instant
    (DOP853 from the release time, found from the pull in closed form). Taken
    at the step's end, the release counted a hit at 3 of these 4 rates and was
    off by 1.5e-8 to 2.3e-7 m (RK4 at 1 ms is within 1e-12 here)."""
    p = scenario('transient_iv')
    em = Emulator(p, DT, Limits(end_stop='bounce', restitution=0.5,
                                max_angular_accel=max_angular_accel))
    em.advance(5000)
    assert em.state[1] == 1.0
    hits, t_command, (omega_command, _) = em.end_stop_hits, em.t, em.omega()
    em.command_omega(0.0)  # the shaft slows at max_angular_accel: the spring wins at sqrt(k2/m)

    def omega(t):
        return max(omega_command - max_angular_accel * (t - t_command), 0.0)

    def pull(t):  # outward axial acceleration at x = +L, xdot = 0
        return p.axial_force / p.mass - (p.k2 / p.mass - omega(t) ** 2) * p.half_length
    t_release = brentq(pull, t_command, t_command + omega_command / max_angular_accel,
                       xtol=1e-15)
    samples = np.array([(em.t, em.state[1]) for _ in range(6000) if em.advance(1)])
    assert not em.failure and len(samples) == 6000
    assert em.end_stop_hits == hits
    t, x = samples.T
    assert np.all(x[t <= t_release] == 1.0) and np.all(x[t > t_release] < 1.0)

    def rhs(t, y):
        return [y[1], (p.axial_force - p.damping * y[1] - (p.k2 - p.mass * omega(t) ** 2) * y[0])
                / p.mass]
    reference = solve_ivp(rhs, (t_release, t[-1]), [p.half_length, 0.0], method='DOP853',
                          rtol=1e-13, atol=1e-15, dense_output=True)
    after = t > t_release
    assert np.max(np.abs(reference.sol(t[after])[0] - x[after])) < 1e-11


@pytest.mark.parametrize('before_end', [1e-7, 2e-6, 0.0])
def test_a_release_at_the_end_of_a_step_is_no_impact(before_end):
    """A bead released within microseconds of a step's end (or at its end)
    moves less than the rounding of L in what is left of the step: it must
    still leave the stop, not be counted as hitting it (the monitor trips on
    the count). The slowing rate puts the release there."""
    p = scenario('transient_iv')
    limits = Limits(end_stop='bounce', restitution=0.5)
    em = Emulator(p, DT, limits)
    em.advance(5000)
    assert em.state[1] == 1.0
    hits, t_command, (omega_command, _) = em.end_stop_hits, em.t, em.omega()
    omega_release = math.sqrt(p.k2 / p.mass - p.axial_force / (p.mass * p.half_length))
    t_release = t_command + 1.5 + DT - before_end  # in the step ending at t_command + 1.501
    limits.max_angular_accel = (omega_command - omega_release) / (t_release - t_command)
    em.command_omega(0.0)
    assert em.advance(2000)
    assert em.end_stop_hits == hits
    assert em.latched_at == 0.0 and em.state[1] < 1.0 - 1e-9


# -- random command streams -----------------------------------------------------

values = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=True),
    st.floats(-12.0, 12.0),
    st.floats(-120.0, 120.0),
    st.sampled_from([0.0, -0.0, 5e-324, -5e-324, 1e308, -1e308, 10.0, -10.0, 100.0]),
    st.integers(-5, 5),
)
commands = st.lists(st.tuples(st.sampled_from(['brake_torque', 'omega_cmd']), values,
                              st.integers(0, 5)), min_size=200, max_size=200)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(stream=commands, end_stop=st.sampled_from(['halt', 'bounce']),
       restitution=st.floats(0.0, 1.0), dt=st.sampled_from([1e-3, 5e-3, 2e-2]),
       name=st.sampled_from(['transient_i', 'transient_iii', 'transient_iv', 'forced']))
def test_random_command_streams(stream, end_stop, restitution, dt, name):
    p = scenario(name)
    em = Emulator(p, dt, Limits(end_stop=end_stop, restitution=restitution))
    sent = {'brake_torque': 0, 'omega_cmd': 0}
    for kind, value, steps in stream:
        (em.command_brake_torque if kind == 'brake_torque' else em.command_omega)(value)
        sent[kind] += 1
        assert em.advance(steps), em.failure
        state = em.state
        assert all(map(math.isfinite, state)), state
        assert abs(state[1]) <= p.half_length
        assert all(map(math.isfinite, em.omega()))
    for kind in sent:
        assert em.accepted[kind] + em.refused[kind] == sent[kind]
    c = em.counters()
    assert c['commands_accepted'] + c['commands_refused'] == len(stream)


# -- Pacer ----------------------------------------------------------------------

MS = 1_000_000  # ns


def test_pacer_follows_the_schedule():
    pacer = Pacer(1e-3, 1.0, period=0.01, max_catch_up=100)
    t0 = 1_234_567_890_123
    pacer.start(t0, 0)
    count = 0
    for k in range(1, 101):  # on-time wake-ups every 10 ms
        due = pacer.steps_due(t0 + k * 10 * MS, count)
        assert due == 10
        count += due
        pacer.work_done(t0 + k * 10 * MS, t0 + k * 10 * MS + MS, due, t0 + k * 10 * MS)
    assert count == pacer.target(t0 + 1000 * MS) == 1000
    assert pacer.overruns == pacer.throttled == pacer.work_overruns == 0
    # a wake-up in the middle of a step only counts the whole steps
    assert pacer.steps_due(t0 + 1000 * MS + MS // 2, count) == 0
    assert pacer.steps_due(t0 + 1000 * MS + 9 * MS // 10, count) == 0   # not rounded up
    assert pacer.steps_due(t0 + 1001 * MS, count) == 1
    # Behind the schedule the lag is positive (the sim reports it as lag_s), ahead 0 or less.
    assert pacer.lag(t0 + 1003 * MS, count) == pytest.approx(3e-3)
    assert pacer.lag(t0 + 1000 * MS, count + 2) == pytest.approx(-2e-3)


def test_pacer_throttles_only_beyond_max_catch_up():
    pacer = Pacer(1e-3, 1.0, period=0.01, max_catch_up=50)
    pacer.start(0, 0)
    assert pacer.steps_due(50 * MS, 0) == 50 and pacer.throttled == 0   # exactly the cap
    assert pacer.steps_due(51 * MS, 0) == 50 and pacer.throttled == 1


def test_the_first_wakeup_of_every_schedule_is_not_judged():
    """After a resume (start again) the first wake-up may come from a sleep begun
    for the schedule before: neither overrun counts it, the second one is judged."""
    pacer = Pacer(1e-3, 1.0, period=0.001, max_catch_up=100)
    for anchor in (0, 10**9):
        pacer.start(anchor, 0)
        pacer.work_done(anchor, anchor + 5 * MS, 1, anchor - 5 * MS)   # late and long
        assert (pacer.overruns, pacer.work_overruns) == (anchor // 10**9,) * 2
        pacer.work_done(anchor + MS, anchor + 6 * MS, 1, anchor - 4 * MS)
        assert (pacer.overruns, pacer.work_overruns) == (anchor // 10**9 + 1,) * 2


def test_pacer_real_time_factor_scales_the_schedule():
    pacer = Pacer(1e-3, 2.5, period=0.01, max_catch_up=1000)
    pacer.start(0, 500)
    assert pacer.target(10 * MS) == 525
    assert pacer.steps_due(100 * MS, 500) == 250


def test_pacer_catches_up_after_a_late_wakeup():
    pacer = Pacer(1e-3, 1.0, period=0.01, max_catch_up=100)
    pacer.start(0, 0)
    count = pacer.steps_due(10 * MS, 0)
    pacer.work_done(10 * MS, 11 * MS, count, 10 * MS)
    due = pacer.steps_due(65 * MS, count)  # 45 ms late for its 20 ms deadline
    assert due == 55 and pacer.throttled == 0
    pacer.work_done(65 * MS, 66 * MS, due, 20 * MS)
    assert pacer.overruns == 1 and pacer.work_overruns == 0
    count += due
    assert count == pacer.target(65 * MS)
    assert pacer.lag(65 * MS, count) == 0.0


def test_pacer_catch_up_is_bounded_but_never_skips():
    pacer = Pacer(1e-3, 1.0, period=0.01, max_catch_up=100)
    pacer.start(0, 0)
    count = 0
    now = 0
    throttled_expected = 0
    for k in range(200):
        now += (10 if k != 20 else 500) * MS  # one 500 ms stall
        backlog = pacer.target(now) - count
        due = pacer.steps_due(now, count)
        assert due == min(backlog, 100)
        throttled_expected += backlog > 100
        count += due
        assert count <= pacer.target(now)
    assert pacer.throttled == throttled_expected > 0
    # the stall is paid back 90 steps per wake-up; by the end nothing was skipped
    assert count == pacer.target(now)
    assert pacer.lag(now, count) == 0.0


def test_pacer_jittered_wakeups_sum_to_target():
    rng = random.Random(3)
    pacer = Pacer(2e-3, 1.0, period=0.01, max_catch_up=40)
    pacer.start(17, 0)
    now, count, throttled = 17, 0, 0
    for _ in range(2000):
        now += rng.choice([10 * MS, 10 * MS, 9 * MS, 11 * MS + 3, 37 * MS, 120 * MS])
        throttled += pacer.target(now) - count > 40
        count += pacer.steps_due(now, count)
    for _ in range(100):  # a quiet tail to pay off any backlog
        now += 10 * MS
        throttled += pacer.target(now) - count > 40
        count += pacer.steps_due(now, count)
    assert count == pacer.target(now) == (now - 17) // (2 * MS)
    assert pacer.throttled == throttled > 0


@pytest.mark.parametrize('factor', [0.5, 4.0, 1.0])
def test_a_new_real_time_factor_reanchors_without_a_jump(factor):
    pacer = Pacer(1e-3, 1.0, period=0.01, max_catch_up=1000)
    pacer.start(0, 0)
    now = 123 * MS + 456_789  # between two steps
    count = pacer.target(now)
    assert count == 123
    pacer.real_time_factor = factor  # as the node switches: new factor, new anchor
    pacer.start(now, count)
    assert pacer.target(now) == count  # no jump at the switch
    assert pacer.steps_due(now, count) == 0
    later = now + 200 * MS
    assert pacer.target(later) == count + int(200 * factor)
    # wake-ups every 10 ms after the switch get 10 * factor steps each
    for k in range(1, 21):
        due = pacer.steps_due(now + k * 10 * MS, count)
        assert due == int(10 * k * factor) - int(10 * (k - 1) * factor)
        count += due


def test_work_overruns_count_wakeups_whose_work_outlasts_the_period():
    # 10 steps of 1 ms per wake-up at RTF 2: a 5 ms wake-up period of wall time.
    pacer = Pacer(1e-3, 2.0, period=0.005, max_catch_up=1000)
    pacer.start(-10 * MS, 0)
    # The first wake-up of a schedule is not judged (it may end a sleep begun
    # for the schedule before): this one would be both kinds of overrun.
    pacer.work_done(-5 * MS, 10 * MS, 10, -10 * MS)
    assert pacer.work_overruns == pacer.overruns == 0
    pacer.work_done(0, 5 * MS - 1, 10, 0)  # within its steps' wall time and its period
    assert pacer.work_overruns == pacer.overruns == 0
    # Exactly its steps' wall time: kept up; but it ends on the next deadline,
    # which WakeupThread then skips (late // period = 1): an overrun.
    pacer.work_done(5 * MS, 10 * MS, 10, 5 * MS)
    assert pacer.work_overruns == 0 and pacer.overruns == 1
    pacer.work_done(10 * MS, 15 * MS + 1, 10, 10 * MS)  # longer: both
    assert pacer.work_overruns == 1 and pacer.overruns == 2
    # A late start (a whole period late) is an overrun, not a work overrun:
    # catching up its 20 steps in 6 ms is within their 10 ms of wall time.
    assert pacer.steps_due(25 * MS, 50) == 20
    pacer.work_done(25 * MS, 31 * MS, 20, 20 * MS)
    assert pacer.work_overruns == 1 and pacer.overruns == 3
    pacer.work_done(35 * MS, 45 * MS, 0, 35 * MS)  # nothing was due: no work sample
    assert pacer.work_overruns == 1 and pacer.work.total == 5


def test_a_wakeup_may_work_its_whole_period_when_it_stands_for_fewer_steps():
    """At RTF 1.4 a 1 ms period alternates 1 and 2 steps; the 1-step wake-up's
    step stands for 0.71 ms, but it has the whole period before the next."""
    pacer = Pacer(1e-3, 1.4, period=0.001, max_catch_up=1000)
    pacer.start(0, 0)
    pacer.work_done(0, 100_000, 1, 0)  # the first of the schedule
    pacer.work_done(MS, MS + 800_000, 1, MS)  # 0.8 ms: more than 0.71, less than 1
    assert pacer.work_overruns == 0
    pacer.work_done(2 * MS, 3 * MS - 1, 2, 2 * MS)  # 2 steps: 1.43 ms allowed
    assert pacer.work_overruns == 0 and pacer.overruns == 0
    pacer.work_done(3 * MS, 4 * MS + 500_000, 1, 3 * MS)  # 1.5 ms: longer than both
    assert pacer.work_overruns == 1 and pacer.overruns == 1


def test_overruns_are_missed_slots_in_time_whatever_the_steps_per_period():
    """At RTF 1.4 a 1 ms wake-up period holds 1.4 steps: punctual wake-ups
    find 1 and 2 steps in turn, which no count of steps due can tell from a
    wake-up a period late. None of them is an overrun; one that ends a whole
    period past its deadline is, and sim time stays on the schedule."""
    rng = random.Random(5)
    pacer = Pacer(1e-3, 1.4, period=0.001, max_catch_up=1000)
    pacer.start(0, 0)
    count, dues = 0, set()
    for k in range(1, 1001):
        deadline = k * MS
        woke = deadline + rng.randrange(0, 300_000)  # up to 0.3 ms late
        due = pacer.steps_due(woke, count)
        dues.add(due)
        count += due
        pacer.work_done(woke, woke + 100_000, due, deadline)
    assert dues == {1, 2} and pacer.overruns == 0 and pacer.work_overruns == 0
    assert count == pacer.target(woke)  # every step due, none skipped
    late = pacer.steps_due(1002 * MS + 10_000, count)  # woken for 1001 ms, 1.01 periods late
    pacer.work_done(1002 * MS + 10_000, 1002 * MS + 50_000, late, 1001 * MS)
    assert pacer.overruns == 1 and count + late == pacer.target(1002 * MS + 10_000)


def test_pacer_periodicity_statistics_in_10_us_bins():
    pacer = Pacer(1e-3, 1.0, period=0.001, max_catch_up=100)
    pacer.start(0, 0)
    assert pacer.periods.percentile(99) is None
    now = 0
    periods = [7_000_000] + [1_000_000] * 97 + [1_004_999, 2_500_000]  # ns, the longest first
    pacer.record_wakeup(now)  # the first wake-up has no period yet
    for period in periods:
        now += period
        pacer.record_wakeup(now)
    assert pacer.periods.total == 100
    # Upper bin edges: 1 ms lies in [1.00, 1.01) ms, 1.004999 ms too.
    assert pacer.periods.percentile(50) == pytest.approx(1.01e-3, abs=1e-12)
    assert pacer.periods.percentile(98) == pytest.approx(1.01e-3, abs=1e-12)
    assert pacer.periods.percentile(99) == pytest.approx(2.51e-3, abs=1e-12)
    assert pacer.periods.percentile(100) == pytest.approx(7.01e-3, abs=1e-12)
    assert pacer.periods.max_ns == 7_000_000
    pacer.start(now + 10**9, 1000)  # a resume: the pause is no period
    pacer.record_wakeup(now + 10**9)
    assert pacer.periods.percentile(99) is None and pacer.periods.max_ns == 0


def test_pacer_work_statistics_count_wakeups_with_steps_only():
    pacer = Pacer(1e-3, 1.0, period=0.001, max_catch_up=100)
    pacer.start(0, 0)
    pacer.work_done(100 * MS, 100 * MS + 3 * MS, 3, 98 * MS)  # a catch-up of 3 steps in 3 ms
    for k in range(99):   # (after the longest, so the maximum is not just the last)
        pacer.work_done(k * MS, k * MS + 150_000, 1, k * MS)  # 0.15 ms of work
    pacer.work_done(200 * MS, 200 * MS + 50 * MS, 0, 200 * MS)  # nothing due: no work sample
    assert pacer.work.total == 100 and pacer.work_overruns == 0
    assert pacer.work.percentile(50) == pytest.approx(0.16e-3, abs=1e-12)
    assert pacer.work.percentile(100) == pytest.approx(3.01e-3, abs=1e-12)
    assert pacer.work.max_ns == 3 * MS
    pacer.start(300 * MS, 100)
    assert pacer.work.percentile(50) is None and pacer.work.max_ns == 0


def _advance_step_by_step(em: Emulator, steps: int) -> bool:
    """Emulator.advance as it was before it went in runs: one _step() and one
    timeout check per step (the reference for the runs)."""
    for _ in range(steps):
        if em.failure:
            return False
        em._step()
        if em.command_timeout > 0.0 and not em.timed_out:
            em._check_command_timeout()
    return not em.failure


def _bits(values) -> list[str]:
    """Floats as their exact bits (float.hex tells -0.0 from 0.0)."""
    return [float(value).hex() for value in values]


# name, params changes, end stop, restitution, command timeout (s), commands per
# chunk, whether parameters change between chunks, what the case must reach.
RUN_CASES = {
    'halt': ('transient_iv', {}, 'halt', 0.5, 0.0, 0.05, False, {'hit', 'held'}),
    'timeout while held': ('transient_iv', {}, 'halt', 0.5, 1.5, 0.0, False,  # held from 1.13 s
                           {'hit', 'held', 'timeout while held'}),
    'bounce': ('transient_iv', {}, 'bounce', 0.5, 0.0, 0.05, False, {'hit'}),
    'rest on a bounce stop': ('transient_iv', {}, 'bounce', 0.0, 0.0, 0.05, False,
                              {'hit', 'held'}),
    'timeouts': ('transient_i', {}, 'halt', 0.5, 0.25, 0.05, False, {'timeout'}),
    'parameters change': ('transient_iii', {}, 'halt', 0.5, 0.7, 0.05, True, {'timeout'}),
    'forced bounce': ('forced', {}, 'bounce', 0.5, 0.0, 0.05, False, {'hit'}),
    'diverges': ('transient_i', {}, 'halt', 0.5, 0.0, 0.05, False, {'failure'}),
}
# A rig the emulator refuses (integrator.step_problem), put into its integrator past the
# check, so that the failure path still runs: the hub on k1 = 1e7 N/m at 1 kHz overflows.
PAST_THE_CHECK = {'diverges': {'k1': 1e7}}


@pytest.mark.parametrize('case', list(RUN_CASES))
def test_advance_in_runs_equals_step_by_step(case):
    """advance() in runs of integrator.run() gives bitwise the states, end-stop
    hits and timeouts of one _step() at a time, whatever the chunking, with
    commands (and, in one case, a new timeout or damping) between chunks."""
    name, changes, end_stop, restitution, timeout, command_rate, churn, expected = RUN_CASES[case]
    p = dataclasses.replace(load_scenario(name).params, **changes)
    fast, reference = (Emulator(p, DT, Limits(end_stop=end_stop, restitution=restitution))
                       for _ in range(2))
    for em in (fast, reference):
        em.set_command_timeout(timeout)
        if case in PAST_THE_CHECK:
            em.integrator.set_params(dataclasses.replace(p, **PAST_THE_CHECK[case]))
    rng = random.Random(3)
    reached = set()
    while fast.step_count < 15_000 and not fast.failure:
        chunk = rng.randint(1, 120)
        assert fast.advance(chunk) == _advance_step_by_step(reference, chunk)
        if rng.random() < command_rate:
            torque = rng.uniform(-0.5, 0.5)
            assert fast.command_brake_torque(torque) == reference.command_brake_torque(torque)
        elif rng.random() < 0.4 * command_rate:
            omega = rng.uniform(0.0, 4.0)
            assert fast.command_omega(omega) == reference.command_omega(omega)
        if churn and rng.random() < 0.05:
            seconds = rng.choice([0.0, DT, 2 * DT, 3 * DT - 1e-13, 0.3])
            new = dataclasses.replace(p, damping=rng.uniform(0.0, 2.0))
            for em in (fast, reference):
                em.set_command_timeout(seconds)
                em.set_params(new)
        assert _bits(fast.state) == _bits(reference.state)
        for field in ('step_count', 'end_stop_hits', 't_end_stop', 'latched_at', 'halted',
                      'command_timeouts', 'timed_out', 'timed_out_at', 'timed_out_after',
                      'last_command_step', 'mode', 'command', 'failure'):
            assert getattr(fast, field) == getattr(reference, field), field
        reached |= {'hit'} if fast.end_stop_hits else set()
        reached |= {'held'} if fast.latched_at else set()
        reached |= {'timeout'} if fast.command_timeouts else set()
        reached |= {'timeout while held'} if fast.timed_out and fast.latched_at else set()
        reached |= {'failure'} if fast.failure else set()
    assert expected <= reached, f'{case}: reached only {reached}'
