"""The safety monitor's logic (blade_osc.safety), without ROS.

Forecasts are checked against simulate() at dt = 1 ms with its own exit
location. Both step RigIntegrator (the same RK4 stages, omega laws and
reactions), so those tests check the forecast's step, horizon and crossing
location, not the model: simulate() is checked against an independent DOP853
reference in test_integrator.py, and the forecast itself once below
(test_forecast_exit_time_against_an_independent_integrator).
"""
import math
import random

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from blade_osc import load_scenario, RigParams
from blade_osc.emulator import Emulator, Limits
from blade_osc.omega_law import setpoint_law, torque_law
from blade_osc.safety import (ECHO_WINDOW, ERROR, OK, STALE, STATUS_NAMES, WARN, MonitorConfig,
                              RigState, SafetyMonitor, forecast, freshness_level, OWN_PARAMETERS,
                              parameter_problem, position_level, reaction_level)
from blade_osc.scenarios import config_dir, read_ros_parameters
from blade_osc.simulate import simulate

IV = load_scenario('transient_iv').params  # omega rising; the bead leaves the rod at ~1.1254 s
T_EXIT_IV = simulate(IV, 3.0).t_exit


def start_state(params: RigParams, t: float = 0.0) -> RigState:
    return RigState(t, 0.0, params.x0, params.v0, params.z0, params.zdot0, params.omega0)


def state_of(trajectory, i: int) -> RigState:
    tr = trajectory
    return RigState(float(tr.t[i]), float(tr.theta[i]), float(tr.x[i]), float(tr.xdot[i]),
                    float(tr.z[i]), float(tr.zdot[i]), float(tr.omega[i]))


# -- levels ---------------------------------------------------------------------

@pytest.mark.parametrize('x, level', [(0.0, OK), (0.899, OK), (-0.899, OK), (0.9, WARN),
                                      (-0.95, WARN), (0.99999, WARN), (1.0, ERROR),
                                      (-1.0, ERROR), (1.5, ERROR), (math.nan, ERROR),
                                      (-math.inf, ERROR)])
def test_position_level(x, level):
    assert position_level(x, 1.0, 0.9) == level


@pytest.mark.parametrize('field', RigState._fields)
def test_a_state_that_is_not_finite_latches(field):
    """Not from the sim (it never publishes NaN), but from a driver, a bag or a
    bridge: any field not finite means the state is unknown."""
    monitor = fed(SafetyMonitor(MonitorConfig()), 0.0)
    monitor.update_forecast()
    assert monitor.assess(0.0).safe
    state = RigState(0.01, 0.0, 0.1, 0.0, 0.0, 0.0, 3.0)
    monitor.on_joint_state(0.01, state._replace(**{field: math.inf if field == 't' else math.nan}))
    assert monitor.update_forecast() is None
    assessment = monitor.assess(0.01)
    assert assessment.tripped and not assessment.safe and assessment.levels[0] == ERROR
    assert 'not finite' in monitor.interlock.reason
    assert 'not finite' in assessment.statuses[0].message


@pytest.mark.parametrize('r_y, level', [(0.0, OK), (-8.99, OK), (9.0, WARN), (-10.0, WARN),
                                        (10.0001, ERROR), (-11.0, ERROR), (math.nan, ERROR),
                                        (math.inf, ERROR)])
def test_reaction_level(r_y, level):
    assert reaction_level(r_y, 10.0, 0.9) == level


def test_freshness_level():
    assert freshness_level([0.1, 0.49], 0.5) == OK
    assert freshness_level([0.1, 0.51], 0.5) == STALE
    assert freshness_level([None, None], 0.5) == STALE


# -- configuration ------------------------------------------------------------------

def test_defaults_match_config_rig_yaml():
    """The dataclass defaults are the file's, so scripts and tests see the same rig."""
    values = read_ros_parameters(config_dir() / 'rig.yaml', node_name='blade_monitor')
    config = MonitorConfig()
    for name, (default, *_rest) in OWN_PARAMETERS.items():
        assert values[name] == default == getattr(config, name), name
    assert MonitorConfig.from_values(
        {k: v for k, v in values.items() if k in OWN_PARAMETERS or k in vars(RigParams())}
    ) == config.replace(**{k: values[k] for k in vars(RigParams())})


@pytest.mark.parametrize('changes, words', [
    ({'warn_fraction': 1.5}, ['warn_fraction', '[0.01, 1]']),
    ({'warn_fraction': 0.0}, ['warn_fraction']),
    ({'ry_limit': -1.0}, ['ry_limit', 'N']),
    ({'ry_limit': math.nan}, ['ry_limit', 'finite']),
    ({'stale_timeout': True}, ['stale_timeout', 'real number']),
    ({'interlock': 'maybe'}, ['interlock', 'none, brake']),
    ({'forecast_horizon': 100.0}, ['forecast_horizon']),
    ({'max_brake_torque': 0.0}, ['max_brake_torque']),
    ({'x0': 1.5}, ['x0', 'half_length']),
    ({'mass': 'heavy'}, ['mass']),
    ({'bogus_gain': 1.0}, ['bogus_gain']),
    ({'brake_torque': -12.0}, ['brake_torque = -12', 'max_brake_torque = 10']),
    ({'max_brake_torque': 0.2}, ['brake_torque = 0.3', 'max_brake_torque = 0.2']),
    ({'omega0': 120.0}, ['omega0 = 120', 'max_omega = 100']),
    # Shorter than two publish periods: stale between samples, latched for good.
    ({'publish_rate': 1, 'stale_timeout': 0.5}, ['stale_timeout = 0.5', '2/publish_rate = 2']),
    ({'stale_timeout': 0.015}, ['stale_timeout = 0.015', '0.02 s']),
    # Modes the forecast's 5 ms RK4 steps would amplify (past 500 1/s): refused, not
    # forecast into noise.
    ({'k2': 1e6}, ['the bead at omega = 0 rad/s has an oscillation at 1000 1/s',
                   "the forecast's 5 ms steps", 'forecast_horizon 0']),
    ({'k1': 1e6}, ['the hub on k1', "the forecast's 5 ms steps"]),
    ({'max_omega': 600.0}, ['the bead at omega = 600 rad/s has a decay', 'max_omega']),
    ({'couple_shaft': True, 'max_omega': 300.0}, ['the bead on the coupled shaft at omega = 300']),
])
def test_bad_configuration_refused_with_reason(changes, words):
    with pytest.raises(ValueError) as error:
        MonitorConfig().replace(**changes)
    for word in words:
        assert word in str(error.value)


def test_a_rig_the_forecast_steps_do_not_amplify_is_accepted():
    """Up to 500 1/s at 5 ms: the hub's 316 1/s (k1 = 1e5 N/m), the rotation's decay at
    max_omega 480 rad/s; and anything without a forecast."""
    assert MonitorConfig().replace(k1=1e5).rig.k1 == 1e5
    assert MonitorConfig().replace(max_omega=480.0).max_omega == 480.0
    assert MonitorConfig().replace(couple_shaft=True).rig.couple_shaft  # sqrt(10 + 3e4) 1/s
    assert MonitorConfig().replace(forecast_horizon=0.0, k2=1e6).rig.k2 == 1e6


@pytest.mark.parametrize('rate, timeout', [(200.0, 0.01), (100.0, 0.02), (1.0, 2.0)])
def test_a_stale_timeout_of_exactly_two_publish_periods_is_accepted(rate, timeout):
    assert MonitorConfig().replace(publish_rate=rate, stale_timeout=timeout).stale_timeout == \
        timeout


def test_replace_routes_rig_fields_and_keeps_the_rest():
    config = MonitorConfig().replace(damping=0.5, ry_limit=8, interlock='none')
    assert config.rig.damping == 0.5 and config.rig.k2 == RigParams().k2
    assert config.ry_limit == 8.0 and isinstance(config.ry_limit, float)
    assert config.interlock == 'none'
    assert parameter_problem('ry_limit', 8.0) is None
    assert 'unknown' in parameter_problem('bogus', 1.0)


# -- forecast ------------------------------------------------------------------------

def test_forecast_predicts_the_exit_of_transient_iv_from_the_start():
    result = forecast(MonitorConfig(rig=IV), start_state(IV))
    assert result.limit == 'position'
    assert result.time_to_limit == pytest.approx(T_EXIT_IV, abs=1e-6)
    assert result.law == 'brake_torque -0.3 N*m'  # the parameters' torque: no command yet


def test_forecast_from_a_later_state_at_a_later_sim_time():
    """Started mid-run (and with sim time offset by 100 s, as after a long run),
    the forecast finds the same exit."""
    trajectory = simulate(IV, 3.0)
    i = int(np.searchsorted(trajectory.t, 0.6))
    state = state_of(trajectory, i)._replace(t=100.0 + float(trajectory.t[i]))
    result = forecast(MonitorConfig(rig=IV), state, ('brake_torque', IV.brake_torque))
    assert result.crossing_time == pytest.approx(100.0 + T_EXIT_IV, abs=1e-6)


def test_forecast_under_the_maximum_brake_sees_no_crossing():
    config = MonitorConfig(rig=IV)
    result = forecast(config, start_state(IV), ('brake_torque', config.max_brake_torque))
    assert result.limit is None and result.time_to_limit is None
    assert result.steps == 400  # the whole 2 s horizon at 5 ms


def test_forecast_of_an_omega_command():
    config = MonitorConfig(rig=IV, max_angular_accel=2.0, ry_limit=1e6)  # position only
    omega_law = setpoint_law(IV.omega0, 5.0, 2.0)
    expected = simulate(IV, 3.0, omega_law=omega_law).t_exit
    result = forecast(config, start_state(IV), ('omega_cmd', 5.0))
    assert result.limit == 'position' and result.law == 'omega_cmd 5 rad/s'
    assert result.time_to_limit == pytest.approx(expected, abs=1e-6)
    assert expected < T_EXIT_IV  # spinning up faster throws the bead out sooner


def test_forecast_of_the_reaction_limit():
    """|R_y| passes 6 N before the bead reaches the end: the forecast names it
    and its time lies in the 1 ms sample interval where simulate() sees it."""
    config = MonitorConfig(rig=IV, ry_limit=6.0)
    result = forecast(config, start_state(IV))
    trajectory = simulate(IV, 3.0)
    i = int(np.argmax(np.abs(trajectory.R_y) > 6.0))
    assert i > 0 and result.limit == 'reaction'
    assert trajectory.t[i - 1] - 1e-9 <= result.time_to_limit <= trajectory.t[i] + 1e-9


def test_forecast_horizon_and_a_state_already_at_the_limit():
    short = MonitorConfig(rig=IV, forecast_horizon=1.0)
    assert forecast(short, start_state(IV)).limit is None  # the exit is at 1.125 s
    at_stop = start_state(IV)._replace(x=1.0, xdot=0.0)
    result = forecast(short, at_stop)
    assert (result.limit, result.time_to_limit, result.steps) == ('position', 0.0, 0)


def test_a_horizon_off_the_step_grid_ends_at_the_horizon():
    """The forecast steps 5 ms: a horizon between two steps covers a crossing up to
    it (the last step is a whole one) and reports none beyond it."""
    near = start_state(IV)._replace(x=0.99, xdot=1.0)   # at L after ~0.01 s
    crossing = forecast(MonitorConfig(rig=IV, forecast_horizon=1.0), near).time_to_limit
    assert 0.0095 < crossing < 0.0105
    for horizon in (0.0072, crossing - 1e-4):
        result = forecast(MonitorConfig(rig=IV, forecast_horizon=horizon), near)
        assert result.limit is None, (horizon, result)
    early = start_state(IV)._replace(x=0.998, xdot=1.0)   # at L after ~0.002 s
    result = forecast(MonitorConfig(rig=IV, forecast_horizon=0.004), early)
    assert result.limit == 'position' and 0.0015 < result.time_to_limit < 0.0025


@settings(max_examples=25, deadline=None)
@given(x0=st.floats(-0.5, 0.5), v0=st.floats(-2.0, 2.0), torque=st.floats(-3.0, 3.0))
def test_forecast_agrees_with_simulate(x0, v0, torque):
    params = IV.replace(x0=x0, v0=v0)
    law = torque_law(params.omega0, torque, params.shaft_inertia)
    trajectory = simulate(params, 2.0, omega_law=law)
    config = MonitorConfig(rig=params, ry_limit=1e6)  # the position limit only
    result = forecast(config, start_state(params), ('brake_torque', torque))
    if trajectory.t_exit is None or trajectory.t_exit > 1.99:
        # Near the end of the horizon the two may disagree on "within".
        assert result.limit is None or result.time_to_limit > 1.98
    else:
        assert result.limit == 'position'
        assert result.time_to_limit == pytest.approx(trajectory.t_exit, abs=1e-5)


@pytest.mark.parametrize('damping', [0.0, 1.0, 2.0])
def test_forecast_exit_time_against_an_independent_integrator(damping):
    """Transient IV's time to |x| = L from the forecast against DOP853 on the
    x-equation written here: x'' = (axial_force - damping x' - (k2 - m omega^2) x)/m,
    omega = omega0 - (M_f/J_z) t (driven: no stop)."""
    from scipy.integrate import solve_ivp
    p = IV.replace(damping=damping)
    assert p.brake_torque < 0  # driven, so the law needs no stop

    def rhs(t, y):
        omega = p.omega0 - p.brake_torque / p.shaft_inertia * t
        return [y[1], (p.axial_force - p.damping * y[1] - (p.k2 - p.mass * omega ** 2) * y[0])
                / p.mass]

    def leaves(t, y):
        return abs(y[0]) - p.half_length
    leaves.terminal = True
    solution = solve_ivp(rhs, (0.0, 3.0), [p.x0, p.v0], method='DOP853', rtol=1e-12,
                         atol=1e-14, events=leaves)
    t_exit = float(solution.t_events[0][0])
    result = forecast(MonitorConfig(rig=p, ry_limit=1e6), start_state(p))  # position only
    assert result.limit == 'position'
    # The forecast steps 5 ms with RK4 and locates the crossing within its step.
    assert result.time_to_limit == pytest.approx(t_exit, abs=1e-5), (result.time_to_limit,
                                                                       t_exit)


def test_a_timeout_brake_that_makes_r_y_jump_past_the_limit_is_the_crossing():
    """The timeout's brake changes omega' at once, and R_y = m (2 omega x' + omega' x)
    jumps with it (here by m * 10 rad/s^2 * x). A jump past ry_limit used to reach
    brentq with the same sign at both ends of the step: ValueError, and the monitor
    process exited, up to forecast_horizon before anything was wrong. The same state
    without the timeout crosses nothing in the horizon."""
    state = RigState(10.0, 0.5, 0.66, 0.83, 0.0, 0.0, 3.0)
    config = MonitorConfig(command_timeout=1.5)
    assert forecast(config, state, ('omega_cmd', 3.0)).limit is None
    result = forecast(config, state, ('omega_cmd', 3.0), brake_from=11.32)
    assert result.limit == 'reaction'
    assert result.time_to_limit == pytest.approx(1.32, abs=1e-9)
    # Through the monitor, as the node's tick calls it (the sequence that raised).
    monitor = SafetyMonitor(config)
    monitor.on_joint_state(0.0, RigState(9.82, 0.0, 0.6, 0.8, 0.0, 0.0, 3.0))
    monitor.on_command('omega_cmd', 3.0)
    monitor.on_joint_state(0.18, state)
    monitor.on_reaction(0.18, 4.98, 10.0)
    assert monitor.update_forecast().crossing_time == pytest.approx(11.32, abs=1e-9)


def test_forecasts_with_a_timeout_brake_never_raise():
    """Seeded states inside the limits, commands and brake times: before the fix
    above, 8 of these 600 forecasts raised."""
    config = MonitorConfig(command_timeout=0.5)
    rng = random.Random(7)
    for _ in range(600):
        state = RigState(10.0, 0.0, rng.uniform(-0.8, 0.8), rng.uniform(-2.0, 2.0), 0.0, 0.0,
                         rng.uniform(0.0, 6.0))
        command = (('omega_cmd', rng.uniform(0.0, 6.0)) if rng.random() < 0.5
                   else ('brake_torque', rng.uniform(-3.0, 3.0)))
        result = forecast(config, state, command, brake_from=10.0 + rng.uniform(0.0, 1.9))
        assert result.limit in (None, 'position', 'reaction')
        assert result.time_to_limit is None or 0.0 <= result.time_to_limit <= 2.0


@pytest.mark.parametrize('torque', [-2.0, -3.0, -5.0])
def test_forecast_of_a_coupled_shaft_follows_its_torque_and_reaction(torque):
    """With couple_shaft the drive's torque also works against the bead's
    reaction torque, so the shaft spins up slower than the uncoupled ramp and
    the bead leaves later: the forecast integrates that (simulate() is the
    reference), and R_y takes the coupled omega'."""
    params = IV.replace(couple_shaft=True, brake_torque=torque)
    trajectory = simulate(params, 3.0)
    config = MonitorConfig(rig=params, ry_limit=1e6)  # position only
    result = forecast(config, start_state(params))
    assert result.limit == 'position'
    assert result.time_to_limit == pytest.approx(trajectory.t_exit, abs=1e-6)
    uncoupled = simulate(params.replace(couple_shaft=False), 3.0).t_exit
    assert trajectory.t_exit - uncoupled > 0.1  # what the forecast assumed before


@pytest.mark.parametrize('torque', [-3.0, -5.0])
def test_forecast_of_a_coupled_shafts_reaction_limit(torque):
    """A limit halfway between |R_y| at the start (6 N) and its peak before
    the exit: the forecast's crossing lies in the 1 ms sample interval where
    simulate() passes it."""
    params = IV.replace(couple_shaft=True, brake_torque=torque)
    trajectory = simulate(params, 3.0)
    start, peak = abs(float(trajectory.R_y[0])), float(np.max(np.abs(trajectory.R_y)))
    assert peak > start + 1.0
    limit = 0.5 * (start + peak)
    i = int(np.argmax(np.abs(trajectory.R_y) > limit))
    result = forecast(MonitorConfig(rig=params, ry_limit=limit), start_state(params))
    assert result.limit == 'reaction'
    assert trajectory.t[i - 1] - 1e-9 <= result.time_to_limit <= trajectory.t[i] + 1e-9


@pytest.mark.parametrize('timeout', [0.3, 0.5, 0.6])
def test_forecast_under_the_sims_command_timeout(timeout):
    """The sim brakes with max_brake_torque once no command came for
    command_timeout: a drive that would throw the bead out at 0.720 s is
    braked in time at 0.3 s, later at 0.5 and 0.6 s. The forecast agrees with
    the emulator (the sim's core at its 1 ms steps) on whether and when."""
    emulator = Emulator(IV, 1e-3, Limits())
    emulator.set_command_timeout(timeout)
    assert emulator.command_brake_torque(-3.0) is None
    emulator.advance(2000)
    assert emulator.timed_out_at == pytest.approx(timeout)
    config = MonitorConfig(rig=IV, ry_limit=1e6, command_timeout=timeout)
    result = forecast(config, start_state(IV), ('brake_torque', -3.0), brake_from=timeout)
    assert result.law == (f'brake_torque -3 N*m, then brake_torque 10 N*m from t = '
                          f'{timeout:.3f} s (command timeout)')
    if emulator.t_end_stop is None:
        assert result.limit is None
    else:
        assert result.limit == 'position'
        assert result.time_to_limit == pytest.approx(emulator.t_end_stop, abs=1e-6)
    untimed = forecast(config, start_state(IV), ('brake_torque', -3.0)).time_to_limit
    drive = simulate(IV, 3.0, omega_law=torque_law(IV.omega0, -3.0, IV.shaft_inertia)).t_exit
    assert untimed == pytest.approx(drive, abs=1e-6) and (
        emulator.t_end_stop is None or emulator.t_end_stop - untimed > 0.009)


def test_the_monitor_counts_the_command_timeout_from_the_last_command_or_reset():
    config = MonitorConfig(rig=IV, command_timeout=0.5)
    monitor = fed(SafetyMonitor(config), 0.0, t=0.2)
    assert monitor.update_forecast().law.endswith('then brake_torque 10 N*m from t = 0.500 s '
                                                  '(command timeout)')  # from the start
    assert monitor.on_command('omega_cmd', 4.0)
    assert monitor.update_forecast().law == ('omega_cmd 4 rad/s, then brake_torque 10 N*m from '
                                             't = 0.700 s (command timeout)')
    fed(monitor, 0.1, x=0.2, t=0.8)  # a new state (a repeated one counts as frozen)
    assert monitor.update_forecast().law == 'brake_torque 10 N*m (command timeout)'
    monitor.on_reaction(0.1, 11.0)  # trips: the interlock's brake, no timeout to add
    assert monitor.assess(0.1).tripped
    assert monitor.update_forecast().law == 'brake_torque 10 N*m'
    fed(monitor, 0.2, x=0.3, t=0.9)
    assert monitor.reset_interlock(0.2)[0]
    assert monitor.update_forecast().law == 'brake_torque 10 N*m'  # kept after the release
    assert monitor.on_joint_state(0.3, start_state(IV))  # the rig's reset: from t = 0
    assert monitor.update_forecast().law == ('brake_torque -0.3 N*m, then brake_torque 10 N*m '
                                             'from t = 0.500 s (command timeout)')


# -- the monitor and its interlock ----------------------------------------------------------

def fed(monitor: SafetyMonitor, now: float, x: float = 0.1, r_y: float = 1.0,
        t: float = 0.0) -> SafetyMonitor:
    monitor.on_joint_state(now, RigState(t, 0.0, x, 0.0, 0.0, 0.0, 3.0))
    monitor.on_reaction(now, r_y)
    return monitor


def test_before_any_data_unsafe_but_not_latched():
    """A monitor started before the rig does not brake a rig that is not there yet."""
    monitor = SafetyMonitor(MonitorConfig())
    assessment = monitor.assess(100.0)
    assert assessment.levels == (STALE, STALE, STALE, STALE)
    assert not assessment.safe and not assessment.tripped and not monitor.interlock.latched
    assert [s.name for s in assessment.statuses] == list(STATUS_NAMES)
    assert assessment.statuses[2].message == 'no data yet'


def test_position_error_latches_until_reset_and_reset_relatches_while_it_holds():
    monitor = fed(SafetyMonitor(MonitorConfig()), 0.0)
    monitor.update_forecast()
    assert monitor.assess(0.0).safe
    assert monitor.assess(0.0).levels[0] == OK
    fed(monitor, 0.1, x=0.95)
    assert monitor.assess(0.1).levels[0] == WARN and monitor.assess(0.1).safe
    fed(monitor, 0.2, x=1.0)
    first, second = monitor.assess(0.2), monitor.assess(0.2)
    assert first.tripped and not second.tripped  # the node brakes once on the trip...
    assert first.levels[0] == ERROR and first.levels[3] == ERROR and not first.safe
    assert 'bead position ERROR' in monitor.interlock.reason
    released, message = monitor.reset_interlock(0.2)
    assert not released and message.startswith('re-latched at once: bead position ERROR')
    fed(monitor, 0.3, x=0.2)  # back inside: still latched...
    assessment = monitor.assess(0.3)
    assert monitor.interlock.latched and not assessment.safe and assessment.levels[0] == OK
    assert monitor.reset_interlock(0.3) == (True, 'interlock released')  # ...until reset
    assert monitor.interlock.reason is None  # no old reason in a released latch's status
    assert monitor.assess(0.3).safe and monitor.interlock.trips == 2  # the re-latch counts
    assert monitor.reset_interlock(0.3) == (True, 'interlock was not latched')


def test_reaction_error_latches():
    monitor = fed(SafetyMonitor(MonitorConfig()), 0.0, r_y=-10.5)
    assessment = monitor.assess(0.0)
    assert assessment.tripped and assessment.levels[1] == ERROR
    assert 'reaction ERROR' in monitor.interlock.reason


def test_silence_is_stale_and_latches():
    monitor = fed(SafetyMonitor(MonitorConfig(stale_timeout=0.5)), 10.0)
    assert not monitor.assess(10.5).tripped  # exactly the timeout: not yet
    assessment = monitor.assess(10.51)
    assert assessment.tripped and assessment.levels[2] == STALE and not assessment.safe
    assert 'data STALE' in monitor.interlock.reason
    values = assessment.statuses[2].values
    assert float(values['age_joint_states']) == pytest.approx(0.51)
    released, message = monitor.reset_interlock(10.6)
    assert not released and 'STALE' in message
    fed(monitor, 10.7)  # the same stamp again: no new data
    assert not monitor.reset_interlock(10.7)[0]
    monitor.on_joint_state(10.8, RigState(0.01, 0.03, 0.1, 0.0, 0.0, 0.0, 3.0))  # the next one
    assert monitor.reset_interlock(10.8)[0]


def test_a_stream_that_never_arrives_counts_from_the_first_data():
    """The two streams start a few ms apart; one that never starts is STALE."""
    monitor = SafetyMonitor(MonitorConfig(stale_timeout=0.5))
    monitor.on_joint_state(0.0, RigState(0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 3.0))
    assert monitor.assess(0.01).levels[2] == OK and not monitor.interlock.latched
    assessment = monitor.assess(0.6)
    assert assessment.levels[2] == STALE and assessment.tripped
    assert 'reaction_wrench for 0.60 s (never arrived)' in assessment.statuses[2].message


def test_interlock_none_reports_but_never_latches():
    monitor = fed(SafetyMonitor(MonitorConfig(interlock='none')), 0.0, x=1.0)
    assessment = monitor.assess(5.0)
    assert assessment.levels[0] == ERROR and assessment.levels[2] == STALE
    assert not assessment.tripped and not monitor.interlock.latched and not assessment.safe
    # It commands no interlock, so its reset is refused and changes nothing (it used to
    # succeed, and the node then published a release of whatever the rig had latched).
    released, message = monitor.reset_interlock(5.0)
    assert not released and 'interlock is none' in message
    assert not monitor.interlock_decided and monitor.released_at is None


def test_a_latch_taken_over_before_any_data_is_not_released_by_a_reset():
    """A latch the rig reports, taken over before any sample arrived: nothing shows
    the rig is safe (its streams may not reach this monitor, or the sim halted), so
    a reset keeps it. It used to release it, and with no data the monitor could
    not go STALE after either. Once data arrives, the reset releases it."""
    monitor = SafetyMonitor(MonitorConfig())
    assert monitor.on_rig_interlock(True, now=5.0) and monitor.interlock.latched
    released, message = monitor.reset_interlock(6.0)
    assert not released and 'no joint_states received yet' in message
    assert monitor.interlock.latched
    # A reaction_wrench alone shows no state either.
    monitor.on_reaction(6.5, 1.0)
    assert not monitor.reset_interlock(6.5)[0] and monitor.interlock.latched
    # Nor when the rig reports a latch this monitor has not taken over yet.
    fresh = SafetyMonitor(MonitorConfig())
    fresh.interlock_decided = True
    assert not fresh.on_rig_interlock(True, now=1.0)  # within the echo window: not yet
    assert not fresh.reset_interlock(1.1)[0] and fresh.interlock.latched
    # Not latched and no data: nothing to release, nothing latched.
    assert SafetyMonitor(MonitorConfig()).reset_interlock(6.0) == (True,
                                                                   'interlock was not latched')
    fed(monitor, 7.0, x=0.2, t=7.0)
    assert monitor.reset_interlock(7.0) == (True, 'interlock released')


def test_a_decided_monitor_leaves_another_monitors_latch_to_it():
    """Two monitors write the rig's interlock topic. After A's reset the rig is
    latched again by B (which re-publishes its latch): A must not take that over
    as the rig's own, or each would re-latch what the other released and the
    rig could never be released by resetting one after the other."""
    a = fed(SafetyMonitor(MonitorConfig()), 0.0)
    assert fed(a, 5.0, x=0.2, t=5.0).reset_interlock(5.0) == (True, 'interlock was not latched')
    a.on_rig_interlock(True, now=5.6, other_writers=True)
    assert not a.take_over_rig_latch(5.6 + 2 * ECHO_WINDOW, other_writers=True)
    assert not a.interlock.latched
    # Alone on the topic, the same report is the rig's own latch, taken over.
    assert a.take_over_rig_latch(5.6 + 2 * ECHO_WINDOW) and 'does not hold' in a.interlock.reason


def test_interlock_cannot_be_turned_off_while_latched():
    monitor = fed(SafetyMonitor(MonitorConfig()), 0.0, x=1.0)
    monitor.assess(0.0)
    off = monitor.config.replace(interlock='none')
    assert 'call ~/reset' in monitor.config_problem(off)
    with pytest.raises(ValueError):
        monitor.set_config(off)
    monitor.set_config(monitor.config.replace(ry_limit=20.0))  # other changes are fine
    assert monitor.config.ry_limit == 20.0


def test_a_latch_the_rig_reports_before_this_monitors_own_is_taken_over():
    """A monitor started after its predecessor latched learns the latch from
    the sim (~/interlocked): it reports it, forecasts the brake and releases
    it on ~/reset, like any latch of its own."""
    monitor = fed(SafetyMonitor(MonitorConfig(rig=IV)), 0.0, t=0.5)
    assert monitor.update_forecast().law == 'brake_torque -0.3 N*m'  # IV's own torque
    assert not monitor.on_rig_interlock(False)  # released: nothing to take over
    assert monitor.assess(0.0).safe
    assert monitor.on_rig_interlock(True)
    assert monitor.interlock.latched and "previous monitor's latch" in monitor.interlock.reason
    assessment = monitor.assess(0.0)
    assert not assessment.safe and assessment.levels[3] == ERROR
    assert assessment.statuses[3].values['interlock_latched'] == 'true'
    assert monitor.update_forecast().law == 'brake_torque 10 N*m'
    assert not monitor.on_command('omega_cmd', 8.0)  # refused by the sim meanwhile
    assert not monitor.on_rig_interlock(True)  # already latched
    assert monitor.reset_interlock(0.0) == (True, 'interlock released')
    assert monitor.assess(0.0).safe


@pytest.mark.parametrize('history', ['reset', 'tripped and reset'])
def test_after_its_own_latch_or_reset_the_rigs_report_latches_nothing(history):
    """Once this monitor has published the latch, the sim's is its own: a
    report of the sim's latch sent before a ~/reset and delivered after it
    must not latch again."""
    monitor = fed(SafetyMonitor(MonitorConfig()), 0.0)
    monitor.update_forecast()
    if history == 'tripped and reset':
        monitor.on_reaction(0.0, 11.0)
        assert monitor.assess(0.0).tripped
        monitor.on_reaction(0.0, 1.0)
    assert monitor.reset_interlock(0.0)[0]
    assert not monitor.on_rig_interlock(True)
    assert not monitor.interlock.latched and monitor.assess(0.0).safe


def test_interlock_none_takes_no_latch_over():
    monitor = fed(SafetyMonitor(MonitorConfig(interlock='none')), 0.0)
    assert not monitor.on_rig_interlock(True) and not monitor.interlock.latched


def test_a_bounce_on_the_end_stop_trips_though_no_sample_shows_it():
    """In bounce mode the bead leaves the stop within the step, so the samples
    (here every 10 ms, as the sim's default publish_rate) need never show
    |x| >= L: the sim's end-stop count trips the interlock."""
    params = RigParams(v0=3.0)  # transient I thrown hard: it hits +L at ~0.43 s
    rig = Emulator(params, 1e-3, Limits(end_stop='bounce'))
    watching = fed(SafetyMonitor(MonitorConfig(rig=params, ry_limit=100.0)), 0.0)
    counting = fed(SafetyMonitor(MonitorConfig(rig=params, ry_limit=100.0)), 0.0)
    counting.on_end_stop_hits(rig.end_stop_hits)  # the baseline, 0
    largest = 0.0
    for k in range(1, 201):  # 2 s
        rig.advance(10)
        theta, x, xdot, z, zdot = rig.state
        state = RigState(rig.t, theta, x, xdot, z, zdot, rig.omega()[0])
        largest = max(largest, abs(x))
        for monitor in (watching, counting):
            monitor.on_joint_state(k * 0.01, state)
            monitor.on_reaction(k * 0.01, rig.reactions()[0])
            monitor.assess(k * 0.01)
        counting.on_end_stop_hits(rig.end_stop_hits)
    assert rig.end_stop_hits >= 1 and largest < 1.0  # hit, and no sample on the stop
    assert not watching.interlock.latched  # the samples alone: nothing
    assert counting.interlock.latched and 'end stop hit' in counting.interlock.reason
    assert counting.reset_interlock(2.0) == (True, 'interlock released')  # an event, not a state


def test_end_stop_hits_start_from_a_baseline_and_every_new_count_is_an_impact():
    monitor = fed(SafetyMonitor(MonitorConfig()), 0.0)
    assert not monitor.on_end_stop_hits(3)  # before this monitor: history
    assert not monitor.on_end_stop_hits(3) and not monitor.interlock.latched
    assert monitor.on_end_stop_hits(4) and '4 impact(s) since the sim started; 3 before' in \
        monitor.interlock.reason
    assert monitor.reset_interlock(0.0)[0]
    assert not monitor.on_end_stop_hits(0)  # a new sim, no impact yet
    assert monitor.on_end_stop_hits(1) and monitor.interlock.latched
    assert monitor.assess(0.0).statuses[0].values['end_stop_hits'] == '1'
    # A new sim that hit a stop before this monitor heard from it (a reader keeps
    # only the latest count): fewer than before, but impacts all the same.
    restarted = fed(SafetyMonitor(MonitorConfig()), 0.0)
    restarted.on_end_stop_hits(3)
    assert restarted.on_end_stop_hits(2) and restarted.interlock.latched
    # Inactive (a lifecycle monitor): the count is kept, nothing trips.
    inactive = fed(SafetyMonitor(MonitorConfig()), 0.0)
    inactive.on_end_stop_hits(0)
    assert not inactive.on_end_stop_hits(1, trip=False) and not inactive.interlock.latched
    assert not inactive.on_end_stop_hits(1) and inactive.end_stop_hits == 1
    # The sim gone and a new one heard with the count the last one had: its own impacts.
    replaced = fed(SafetyMonitor(MonitorConfig()), 0.0)
    replaced.on_end_stop_hits(3)
    replaced.on_end_stop_source_gone()
    assert replaced.on_end_stop_hits(3) and replaced.interlock.latched
    quiet = fed(SafetyMonitor(MonitorConfig()), 0.0)
    quiet.on_end_stop_hits(3)
    quiet.on_end_stop_source_gone()
    assert not quiet.on_end_stop_hits(0) and not quiet.interlock.latched  # a new sim, no impact
    unheard = fed(SafetyMonitor(MonitorConfig()), 0.0)
    unheard.on_end_stop_source_gone()  # nothing heard yet: the first count stays a baseline
    assert not unheard.on_end_stop_hits(3) and not unheard.interlock.latched
    reporting = fed(SafetyMonitor(MonitorConfig(interlock='none')), 0.0)
    reporting.on_end_stop_hits(0)
    assert not reporting.on_end_stop_hits(1) and not reporting.interlock.latched


def test_a_latch_reported_while_the_mode_was_none_or_inactive_is_taken_over_later():
    """The sim reports its latch once (transient local): it is kept, and taken
    over when the monitor can, on activation or when interlock turns brake."""
    monitor = fed(SafetyMonitor(MonitorConfig(interlock='none')), 0.0)
    assert not monitor.on_rig_interlock(True) and not monitor.interlock.latched
    monitor.set_config(monitor.config.replace(interlock='brake'))
    assert monitor.take_over_rig_latch() and monitor.interlock.latched
    inactive = fed(SafetyMonitor(MonitorConfig()), 0.0)
    assert not inactive.on_rig_interlock(True, take_over=False)
    assert not inactive.interlock.latched and inactive.rig_interlocked is True
    assert inactive.take_over_rig_latch() and inactive.interlock.latched  # on activation
    released = fed(SafetyMonitor(MonitorConfig()), 0.0)
    released.on_rig_interlock(True, take_over=False)
    assert not released.on_rig_interlock(False, take_over=False)
    assert not released.take_over_rig_latch()  # the latest report counts


def test_a_decided_monitor_takes_over_a_latch_that_outlasts_the_echo_window():
    """After this monitor latched or was reset, a report of the rig's latch
    may be the echo of its own (sent before the release, delivered after it):
    not taken over while within ECHO_WINDOW of the later of the report's start
    and the release. One that holds longer is the sim's own (latched when it
    lost this monitor, hung or inactive): taken over, so that the monitor
    shows the latch and its ~/reset releases it."""
    # The echo: latched, report true, reset at 10 s; the tick 0.1 s later, then the
    # sim's release report.
    echo = fed(SafetyMonitor(MonitorConfig()), 0.0)
    echo._trip('test')
    assert not echo.on_rig_interlock(True, now=1.0)  # this monitor's own latch
    assert fed(echo, 10.0, x=0.2, t=10.0).reset_interlock(10.0)[0]
    assert not echo.take_over_rig_latch(10.1) and not echo.interlock.latched
    assert not echo.on_rig_interlock(False, now=10.12)
    assert not echo.take_over_rig_latch(20.0) and not echo.interlock.latched
    # The sim's own latch after a reset: a report true from 30 s on.
    lost = fed(SafetyMonitor(MonitorConfig()), 0.0)
    assert fed(lost, 5.0, x=0.2, t=5.0).reset_interlock(5.0) == (True, 'interlock was not latched')
    assert not lost.on_rig_interlock(True, now=30.0)
    # The sim re-publishes its state (at every configure): a repeated true is the
    # same latch, and the window still counts from its start.
    assert not lost.on_rig_interlock(True, now=30.0 + ECHO_WINDOW / 4)
    assert not lost.take_over_rig_latch(30.0 + ECHO_WINDOW / 2) and not lost.interlock.latched
    assert lost.take_over_rig_latch(30.0 + ECHO_WINDOW) and lost.interlock.latched
    assert 'does not hold' in lost.interlock.reason
    # Reported while inactive long ago, the monitor reset before: on activation at once.
    inactive = fed(SafetyMonitor(MonitorConfig()), 0.0)
    assert fed(inactive, 1.0, x=0.2, t=1.0).reset_interlock(1.0)[0]
    inactive.on_rig_interlock(True, take_over=False, now=2.0)
    assert inactive.take_over_rig_latch(9.0) and inactive.interlock.latched
    # In interlock none, nothing is taken over, however long it holds.
    none = fed(SafetyMonitor(MonitorConfig(interlock='none')), 0.0)
    assert not none.reset_interlock(1.0)[0]
    none.on_rig_interlock(True, now=2.0)
    assert not none.take_over_rig_latch(100.0) and not none.interlock.latched
    # Turned to brake, it takes the latch over at once (its refused reset decided
    # nothing), and only then can a reset release it.
    none.set_config(none.config.replace(interlock='brake'))
    assert none.take_over_rig_latch(101.0) and "previous monitor's" in none.interlock.reason
    fed(none, 102.0, x=0.2, t=102.0)
    assert none.reset_interlock(102.0) == (True, 'interlock released')


def test_commands_feed_the_forecast_and_refused_ones_are_ignored():
    monitor = SafetyMonitor(MonitorConfig(rig=IV))
    assert monitor.on_command('omega_cmd', 1.0)  # before any state: nothing to forecast from
    assert monitor.update_forecast() is None
    monitor.on_joint_state(0.0, start_state(IV))
    assert monitor.update_forecast().law == 'omega_cmd 1 rad/s'
    assert monitor.on_command('brake_torque', 10.0)
    assert monitor.update_forecast().limit is None
    assert not monitor.on_command('brake_torque', 10.5)  # the rig refuses it: above the max
    assert not monitor.on_command('omega_cmd', math.nan)
    assert monitor.command == ('brake_torque', 10.0)
    assert monitor.on_command('omega_cmd', 4.0)
    assert monitor.update_forecast().law == 'omega_cmd 4 rad/s'
    assert not monitor.on_command('omega_cmd', -100.5)  # the rig refuses it: above max_omega
    assert monitor.command == ('omega_cmd', 4.0)
    monitor.set_config(monitor.config.replace(max_omega=200.0))
    assert monitor.on_command('omega_cmd', -100.5)
    with pytest.raises(ValueError):
        monitor.on_command('thrust', 1.0)


def test_while_latched_the_forecast_assumes_the_interlocks_brake():
    """The rig brakes with max_brake_torque while the interlock holds (a sim
    that obeys ~/interlock refuses drives and setpoints), through a reset of
    the rig, and after the release until a new command."""
    monitor = fed(SafetyMonitor(MonitorConfig(rig=IV)), 0.0, t=0.5)
    assert monitor.on_command('omega_cmd', 8.0)
    assert monitor.update_forecast().law == 'omega_cmd 8 rad/s'
    monitor.on_reaction(0.0, 11.0)  # above ry_limit: trips
    assert monitor.assess(0.0).tripped
    assert monitor.update_forecast().law == 'brake_torque 10 N*m'
    assert not monitor.on_command('omega_cmd', 8.0)
    assert not monitor.on_command('brake_torque', -1.0)
    assert not monitor.on_command('brake_torque', 2.0)  # a brake the sim takes but does not apply
    assert monitor.update_forecast().law == 'brake_torque 10 N*m'
    weaker = monitor.config.replace(max_brake_torque=8.0)  # no weaker brake while latched
    assert 'call ~/reset before changing it' in monitor.config_problem(weaker)
    with pytest.raises(ValueError):
        monitor.set_config(weaker)
    assert monitor.on_joint_state(0.1, RigState(0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 3.0))  # reset
    assert monitor.update_forecast().law == 'brake_torque 10 N*m'
    assert not monitor.reset_interlock(0.1)[0]  # R_y still above the limit: re-latched
    assert monitor.update_forecast().law == 'brake_torque 10 N*m'
    monitor.on_reaction(0.1, 1.0)
    assert monitor.reset_interlock(0.1)[0]
    assert monitor.update_forecast().law == 'brake_torque 10 N*m'  # kept after the release
    assert monitor.on_command('omega_cmd', 8.0)
    assert monitor.update_forecast().law == 'omega_cmd 8 rad/s'
    # Released: a reset of the rig puts it back on the parameters' torque.
    assert not monitor.on_joint_state(0.2, RigState(0.3, 0.0, 0.1, 0.0, 0.0, 0.0, 3.0))
    assert monitor.on_joint_state(0.3, RigState(0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 3.0))
    assert monitor.command is None
    assert monitor.update_forecast().law == 'brake_torque -0.3 N*m'


def test_couple_shaft_set_live_reaches_the_forecast_at_the_rigs_reset():
    """The sim takes couple_shaft at its next ~/reset; so does the forecast."""
    drive = IV.replace(brake_torque=-3.0)
    monitor = SafetyMonitor(MonitorConfig(rig=drive, ry_limit=1e6))
    monitor.on_joint_state(0.0, start_state(drive, t=0.5))
    uncoupled = monitor.update_forecast().time_to_limit
    assert uncoupled == pytest.approx(simulate(drive, 3.0).t_exit, abs=1e-6)
    monitor.set_config(monitor.config.replace(couple_shaft=True))
    assert monitor.update_forecast().time_to_limit == uncoupled
    assert monitor.on_joint_state(0.1, start_state(drive))  # the rig's reset
    coupled = simulate(drive.replace(couple_shaft=True), 3.0).t_exit
    assert monitor.update_forecast().time_to_limit == pytest.approx(coupled, abs=1e-6)
    assert coupled - uncoupled > 0.1


def test_sim_time_going_back_is_a_reset_of_the_rig():
    """After the rig's ~/reset it runs its parameters' torque again, whatever was commanded."""
    monitor = SafetyMonitor(MonitorConfig(rig=IV))
    assert not monitor.on_joint_state(0.0, start_state(IV, t=0.5))
    monitor.on_command('brake_torque', 10.0)
    assert monitor.on_joint_state(0.1, start_state(IV, t=0.0))
    assert monitor.command is None
    assert monitor.update_forecast().law == 'brake_torque -0.3 N*m'


def test_forecast_status_and_values():
    monitor = fed(SafetyMonitor(MonitorConfig(rig=IV)), 0.0)
    monitor.on_joint_state(0.0, start_state(IV))
    assert monitor.assess(0.0).levels[3] == STALE  # no forecast run yet
    monitor.update_forecast()
    position, reaction, freshness, prediction = monitor.assess(0.0).statuses
    assert prediction.level == WARN and 'position limit predicted in 1.125 s' in prediction.message
    assert float(prediction.values['predicted_limit_sim_time']) == pytest.approx(T_EXIT_IV,
                                                                                  abs=1e-6)
    assert prediction.values['interlock_latched'] == 'false'
    assert {'x', 'abs_x_over_L', 'half_length', 'warn_at'} <= set(position.values)
    assert {'R_y', 'ry_limit', 'warn_at'} <= set(reaction.values)
    assert {'age_joint_states', 'age_reaction_wrench', 'stale_timeout'} <= set(freshness.values)
    monitor.set_config(monitor.config.replace(forecast_horizon=0.0))
    monitor.update_forecast()
    assert monitor.assess(0.0).statuses[3].message == 'forecast off'
    assert monitor.assess(0.0).levels[3] == OK


def test_a_frozen_sensor_goes_stale_and_latches():
    """New stamps, the same state, while the shaft turns: theta cannot stand
    still at omega != 0, so the repeats are no data and joint_states goes
    STALE after stale_timeout, as if silent (README: Fault injection)."""
    monitor = SafetyMonitor(MonitorConfig(stale_timeout=0.5))
    state = RigState(0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 3.0)
    for k in range(11):  # 100 Hz of changing samples: theta advances
        state = state._replace(t=0.01 * k, theta=0.03 * k)
        monitor.on_joint_state(0.01 * k, state)
        monitor.on_reaction(0.01 * k, 1.0)
    assert monitor.assess(0.1).levels[2] == OK and monitor.frozen_samples == 0
    for k in range(11, 71):  # frozen: only the stamp moves, for 0.6 s
        monitor.on_joint_state(0.01 * k, state._replace(t=0.01 * k))
        monitor.on_reaction(0.01 * k, 1.0)
        if k == 55:  # 0.45 s after the last changing sample: not yet
            assert monitor.assess(0.55).levels[2] == OK
    assessment = monitor.assess(0.70)
    assert monitor.frozen_samples == 60
    assert assessment.levels[2] == STALE and assessment.tripped
    assert 'frozen samples' in assessment.statuses[2].message
    assert 'frozen samples' in monitor.interlock.reason
    assert assessment.statuses[2].values['frozen_samples'] == '60'
    # Values moving again: fresh, and ~/reset releases the interlock.
    monitor.on_joint_state(0.71, state._replace(t=0.71, theta=state.theta + 0.01))
    assert monitor.frozen_samples == 0 and monitor.assess(0.71).levels[2] == OK
    assert monitor.reset_interlock(0.71)[0]


@pytest.mark.parametrize('moving', [dict(xdot=-0.18), dict(zdot=-2.8)])
def test_a_frozen_sensor_at_omega_zero_is_seen_while_the_bead_or_hub_moves(moving):
    """Only omega != 0 counted: a sensor frozen after an interlock stop (omega 0, the
    bead and hub still moving, so x or z must change) stayed 'fresh'."""
    monitor = SafetyMonitor(MonitorConfig(stale_timeout=0.5))
    state = RigState(0.0, 1.0, 0.1, 0.0, 0.0, 0.0, 0.0)._replace(**moving)
    for k in range(71):
        monitor.on_joint_state(0.01 * k, state._replace(t=0.01 * k))
        monitor.on_reaction(0.01 * k, 0.0)
    assert monitor.frozen_samples == 70
    assessment = monitor.assess(0.70)
    assert assessment.levels[2] == STALE and 'frozen samples' in assessment.statuses[2].message


@pytest.mark.parametrize('changes', [
    dict(axial_force=0.8, damping=6.0, brake_torque=10.0, z0=-0.981, zdot0=0.0),
    dict(incline=0.3, damping=3.0, brake_torque=10.0, z0=-0.981, zdot0=0.0),
])
def test_a_bead_settled_to_rounding_is_not_a_frozen_sensor(changes):
    """A damped bead settles into a floating-point fixed point: x stops changing while
    x' stays ~1e-15 m/s, for good. Counting any x' != 0 as motion latched a healthy
    rig after ~13 s (a review's reproduction): the integrated rig, sampled at 100 Hz."""
    params = RigParams(**changes)
    emulator = Emulator(params, 1e-3)
    monitor = SafetyMonitor(MonitorConfig(rig=params))
    repeats = 0
    previous = None
    for k in range(3001):   # 30 s
        if k:
            emulator.advance(10)
        theta, x, xdot, z, zdot = emulator.state
        state = RigState(emulator.t, theta, x, xdot, z, zdot, emulator.omega()[0])
        repeats += previous is not None and state[1:] == previous[1:]
        previous = state
        monitor.on_joint_state(0.01 * k, state)
        monitor.on_reaction(0.01 * k, 0.0)
        assert monitor.frozen_samples == 0, (k, state)
    assert repeats > 500   # the case is there: the state really stands still (>= 7 s)
    assert not monitor.interlock.latched


def test_a_stopped_shaft_repeating_its_state_is_not_frozen():
    """At omega = 0 with the bead at rest nothing moves: equal samples are true."""
    monitor = SafetyMonitor(MonitorConfig(stale_timeout=0.5))
    for k in range(100):
        monitor.on_joint_state(0.01 * k, RigState(0.01 * k, 1.0, 0.2, 0.0, 0.0, 0.0, 0.0))
        monitor.on_reaction(0.01 * k, 0.0)
    assert monitor.frozen_samples == 0 and monitor.assess(0.99).levels[2] == OK


def test_missed_samples_are_counted_and_warn_for_stale_timeout():
    """joint_states stamps are k/publish_rate: a longer step between two
    received ones is samples this monitor never checked. They are counted and
    the freshness status is WARN for stale_timeout after the gap (safe: a
    lossy link is reported, the interlock trips on silence)."""
    monitor = SafetyMonitor(MonitorConfig(stale_timeout=0.5, forecast_horizon=0.0))  # 100 Hz

    def sample(now, t, theta):
        monitor.on_joint_state(now, RigState(t, theta, 0.1, 0.0, 0.0, 0.0, 3.0))
        monitor.on_reaction(now, 1.0, t)
    for k in range(3):
        sample(0.01 * k, 0.01 * k, 0.03 * k)
    assert monitor.assess(0.02).levels[2] == OK and monitor.missed_samples == 0
    sample(0.05, 0.05, 0.15)  # 0.03 and 0.04 never arrived
    assessment = monitor.assess(0.05)
    freshness = assessment.statuses[2]
    assert freshness.level == WARN and assessment.safe and not assessment.tripped
    assert freshness.message.startswith('fresh, but samples missed: 2 joint_states'), \
        freshness.message
    assert freshness.values['missed_samples'] == '2'
    sample(0.055, 0.055, 0.165)  # off the grid (a duration that ends there): no gap
    sample(0.06, 0.06, 0.18)
    assert monitor.missed_samples == 2
    assert monitor.assess(0.55).levels[2] == WARN
    sample(0.56, 0.07, 0.21)
    assert monitor.assess(0.56).levels[2] == OK  # stale_timeout after the gap
    sample(0.57, 0.0, 0.0)  # a reset of the rig: back to t = 0, no gap
    sample(0.58, 0.01, 0.03)
    assert monitor.missed_samples == 2
    unchecked = SafetyMonitor(MonitorConfig(publish_rate=0))
    for now, t in ((0.0, 0.0), (0.01, 0.5)):
        unchecked.on_joint_state(now, RigState(t, t, 0.1, 0.0, 0.0, 0.0, 3.0))
    assert unchecked.missed_samples == 0


@pytest.mark.parametrize('stream', ['joint_states', 'reaction_wrench'])
def test_a_stream_stuck_on_one_stamp_goes_stale(stream):
    """Samples that repeat the previous stamp are no new data: the stream is
    silent since its last new stamp, goes STALE and trips the interlock,
    while the other stream stays fresh."""
    monitor = SafetyMonitor(MonitorConfig(stale_timeout=0.5))
    for k in range(100):
        now = 0.01 * k
        stuck = 0.0 if stream == 'joint_states' else now
        monitor.on_joint_state(now, RigState(stuck, 0.03 * k * (stuck > 0), 0.1, 0.0, 0.0, 0.0,
                                             3.0))
        monitor.on_reaction(now, 1.0, now if stream == 'joint_states' else 0.0)
    assessment = monitor.assess(0.99)
    assert assessment.tripped and assessment.levels[2] == STALE, assessment.statuses[2]
    assert f'no {stream} for more than 0.5 s' in monitor.interlock.reason
    assert assessment.statuses[2].values['repeated_samples'] == '99'


@pytest.mark.parametrize('integration_rate, publish_rate', [(1000, 100), (3000, 3000),
                                                            (30000, 3000), (70000, 7000)])
def test_missed_samples_are_counted_at_rates_off_the_nanosecond_grid(integration_rate,
                                                                     publish_rate):
    """The sim stamps a sample with its sim time truncated to whole
    nanoseconds (sim_node.stamp_parts, written out here): at 3000 Hz a period
    is 333 333.3 ns, so the stamps' steps are not whole periods. A seeded
    third of the samples dropped, single and in runs: each one is counted."""
    monitor = SafetyMonitor(MonitorConfig(publish_rate=publish_rate, forecast_horizon=0.0))
    steps_per_publish = integration_rate // publish_rate
    dropped = set(random.Random(7).sample(range(1, 2999), 1000))
    for k in range(3000):
        if k in dropped:
            continue
        sec, nanosec = divmod(k * steps_per_publish * 1_000_000_000 // integration_rate,
                              1_000_000_000)
        t = sec + 1e-9 * nanosec  # as monitor_node.sim_time_of reads a stamp
        monitor.on_joint_state(0.001 * k, RigState(t, 0.01 * k, 0.1, 0.0, 0.0, 0.0, 3.0))
    assert monitor.missed_samples == 1000
