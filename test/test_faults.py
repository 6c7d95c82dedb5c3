"""Reliability without ROS: the command timeout, the fault injection, 10^5
generated bad commands through the Emulator, and a static check that the
package never evaluates or shells out its input.

The ROS-level checks (the real sim process under bad input, floods, kills
and CPU stress) are in test_reliability.py. Parameter sets in and out of
range (accept iff in range) are covered by test_params.py
(test_accept_iff_in_range, test_in_range_combinations) and not repeated here.
"""
from __future__ import annotations

import math
import re
import statistics
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from blade_osc.emulator import Emulator, Faults, Limits
from blade_osc.params import RigParams
from blade_osc.scenarios import load_scenario

PACKAGE = Path(__file__).resolve().parents[1] / 'blade_osc'
DT = 1e-3


# -- command timeout ------------------------------------------------------------

def omega_rate(em: Emulator) -> float:
    return em.omega()[1]


def test_command_timeout_is_off_by_default():
    em = Emulator(RigParams(), DT)
    assert em.command_timeout == 0.0
    em.advance(3000)
    assert (em.mode, em.command, em.command_timeouts) == ('torque', 0.3, 0)


def test_command_timeout_brakes_with_max_brake_torque_in_sim_time():
    em = Emulator(RigParams(), DT, Limits(max_brake_torque=4.0))
    em.set_command_timeout(0.25)
    em.advance(249)
    assert not em.timed_out and omega_rate(em) == pytest.approx(-0.3)
    em.advance(1)  # t = 0.25 s: no command since the start
    assert em.timed_out and em.timed_out_at == pytest.approx(0.25, abs=1e-12)
    em.advance(1)
    assert (em.mode, em.command, em.command_timeouts) == ('timeout', 4.0, 1)
    assert omega_rate(em) == pytest.approx(-4.0)  # J_z = 1
    assert em.counters()['command_timeouts'] == 1
    em.advance(2000)  # counted once per silence, and the brake never reverses the shaft
    assert em.command_timeouts == 1 and em.omega()[0] == 0.0


def test_a_valid_command_rearms_the_timeout_and_a_refused_one_does_not():
    em = Emulator(RigParams(), DT)
    em.set_command_timeout(0.1)
    for _ in range(5):  # commands every 50 ms keep it from firing
        assert em.command_omega(3.0) is None
        em.advance(50)
    assert not em.timed_out and em.mode == 'omega'
    for _ in range(3):  # refused commands are no sign of a live controller
        assert em.command_brake_torque(math.nan) is not None
        em.advance(40)
    assert em.timed_out and em.command_timeouts == 1
    assert em.command_brake_torque(-0.5) is None  # a drive command takes over again
    assert not em.timed_out and em.mode == 'torque'
    em.advance(100)
    assert em.command_timeouts == 2
    em.reset()
    assert not em.timed_out and em.last_command_step == 0


@pytest.mark.parametrize('value', [-1.0, math.nan, math.inf])
def test_command_timeout_refuses_bad_values(value):
    with pytest.raises(ValueError, match='command_timeout'):
        Emulator(RigParams(), DT).set_command_timeout(value)


# -- fault injection ------------------------------------------------------------

TRUTH = (0.1, 0.2, -0.3, 3.0, 1.0, 0.0, 0.5, 9.81)
EFFORTS = (0.3, -2.0, 0.0)


def test_no_fault_publishes_the_truth():
    faults = Faults()
    assert faults.active() == 'none'
    assert faults.apply(TRUTH, EFFORTS) == (TRUTH, EFFORTS)


def test_freeze_repeats_the_last_published_values():
    faults = Faults(seed=1, noise_std=0.01)   # a fault on: the sim calls apply()
    first = faults.apply(TRUTH, EFFORTS)
    faults.configure(freeze=True, noise_std=0.0)
    assert faults.active() == 'freeze'
    for k in range(10):
        moved = tuple(v + k + 1 for v in TRUTH)
        assert faults.apply(moved, EFFORTS) == first
    assert faults.frozen_publications == 10
    faults.configure(freeze=False)
    assert faults.apply(TRUTH[::-1], EFFORTS) == (TRUTH[::-1], EFFORTS)


def test_a_second_freeze_holds_the_values_of_its_own_moment():
    """The sim calls apply() only while a fault is on, so a freeze turned on again
    (after a reset, say) replayed the first freeze's values, from long before."""
    faults = Faults()
    faults.configure(freeze=True)
    old = faults.apply(TRUTH, EFFORTS)
    faults.configure(freeze=False)   # no fault on: the sim publishes without apply()
    later = tuple(v + 5.0 for v in TRUTH)
    faults.configure(freeze=True)
    assert faults.apply(later, EFFORTS) == (later, EFFORTS) != old
    assert faults.apply(TRUTH, EFFORTS) == (later, EFFORTS)   # frozen at that moment
    faults.configure(freeze=True)    # already on: still frozen where it was
    assert faults.apply(TRUTH, EFFORTS) == (later, EFFORTS)
    # Nor through another fault first: all off, then drops (which store nothing they
    # drop), then a freeze: its own moment again.
    faults.configure(freeze=False)
    faults.configure(drop_fraction=1.0)
    assert faults.apply(TRUTH, EFFORTS) is None
    faults.configure(freeze=True, drop_fraction=0.0)
    newest = tuple(v - 2.0 for v in TRUTH)
    assert faults.apply(newest, EFFORTS) == (newest, EFFORTS)


def test_drop_fraction_statistics_and_reproducibility():
    n, fraction = 20000, 0.3
    faults = Faults(drop_fraction=fraction, seed=42)
    pattern = [faults.apply(TRUTH) is None for _ in range(n)]
    observed = sum(pattern) / n
    sigma = math.sqrt(fraction * (1 - fraction) / n)
    assert abs(observed - fraction) < 5 * sigma, observed
    assert faults.dropped_publications == sum(pattern)
    again = Faults(drop_fraction=fraction, seed=42)
    assert [again.apply(TRUTH) is None for _ in range(n)] == pattern
    assert [Faults(drop_fraction=1.0).apply(TRUTH) for _ in range(5)] == [None] * 5


def test_noise_std_statistics_and_the_truth_is_untouched():
    n, std = 5000, 0.01
    faults = Faults(noise_std=std, seed=7)
    truth = list(TRUTH)
    errors = [[] for _ in TRUTH]
    for _ in range(n):
        noisy, exact = faults.apply(tuple(truth), EFFORTS)
        assert exact == EFFORTS  # efforts get no noise
        for i, value in enumerate(noisy):
            errors[i].append(value - truth[i])
    assert truth == list(TRUTH)
    for series in errors:
        assert abs(statistics.fmean(series)) < 5 * std / math.sqrt(n)
        assert statistics.stdev(series) == pytest.approx(std, rel=0.05)


@pytest.mark.parametrize('name, value', [('drop_fraction', 1.5), ('drop_fraction', -0.1),
                                         ('noise_std', -1.0), ('noise_std', math.nan),
                                         ('freeze', 1)])
def test_faults_refuse_bad_values(name, value):
    with pytest.raises(ValueError, match=name):
        Faults().configure(**{name: value})


# -- 10^5 generated commands ------------------------------------------------------

BAD = st.sampled_from([math.nan, -math.nan, math.inf, -math.inf, 5e-324, -5e-324,
                       2.2250738585072014e-308, 1e308, -1e308, 1e16, -1e16,
                       10.000000000000002, -100.00000000000001])
VALUES = st.one_of(BAD, st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=True),
                   st.floats(-12.0, 12.0), st.floats(-120.0, 120.0), st.integers(-3, 3))
STREAM_LENGTH = 200
EXAMPLES = 500  # 500 x 200 = 10^5 commands
STREAMS = st.lists(st.tuples(st.booleans(), VALUES, st.integers(0, 3)),
                   min_size=STREAM_LENGTH, max_size=STREAM_LENGTH)
TOTALS = {'sent': 0, 'accepted': 0, 'refused': 0, 'timeouts': 0}
SCENARIOS = {name: load_scenario(name).params
             for name in ('transient_i', 'transient_iii', 'transient_iv', 'forced')}


def _valid(kind_is_brake: bool, value, limits: Limits) -> bool:
    limit = limits.max_brake_torque if kind_is_brake else limits.max_omega
    return isinstance(value, float) and math.isfinite(value) and abs(value) <= limit


@settings(max_examples=EXAMPLES, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(stream=STREAMS, name=st.sampled_from(sorted(SCENARIOS)),
       end_stop=st.sampled_from(['halt', 'bounce']),
       timeout=st.sampled_from([0.0, 0.0, 0.002, 0.05]))
def test_generated_command_streams(stream, name, end_stop, timeout):
    params = SCENARIOS[name]
    limits = Limits(end_stop=end_stop)
    em = Emulator(params, DT, limits)
    em.set_command_timeout(timeout)
    expected_refused = 0
    for is_brake, value, steps in stream:
        reason = (em.command_brake_torque if is_brake else em.command_omega)(value)
        valid = _valid(is_brake, value, limits)
        assert (reason is None) == valid, (is_brake, value, reason)
        expected_refused += not valid
        assert em.advance(steps), em.failure
        state = em.state
        assert all(map(math.isfinite, state + em.omega() + em.reactions() + em.efforts())), state
        assert abs(state[1]) <= params.half_length
    counters = em.counters()
    assert counters['commands_refused'] == expected_refused
    assert counters['commands_accepted'] + counters['commands_refused'] == len(stream)
    TOTALS['sent'] += len(stream)
    TOTALS['accepted'] += counters['commands_accepted']
    TOTALS['refused'] += counters['commands_refused']
    TOTALS['timeouts'] += counters['command_timeouts']


def test_generated_command_totals():
    """Runs after the streams (file order): 10^5 commands, every one accounted for."""
    if TOTALS['sent'] == 0:
        pytest.skip('run with test_generated_command_streams')
    print(f"\ngenerated commands: {TOTALS['sent']} sent, {TOTALS['accepted']} accepted, "
          f"{TOTALS['refused']} refused, {TOTALS['timeouts']} command timeouts, 0 crashes")
    assert TOTALS['sent'] >= 10 ** 5 * 0.99  # hypothesis may stop a few examples short
    assert TOTALS['accepted'] + TOTALS['refused'] == TOTALS['sent']
    assert TOTALS['accepted'] > 0 and TOTALS['refused'] > 0


# -- no eval, no shell, safe YAML -------------------------------------------------------

FORBIDDEN = [(r'\beval\(', 'eval('), (r'\bexec\(', 'exec('), (r'shell\s*=\s*True', 'shell=True'),
             (r'os\.system\(', 'os.system('), (r'os\.popen\(', 'os.popen('),
             (r'pickle\.loads?\(', 'pickle.load'),
             (r'yaml\.load\((?![^)]*SafeLoader)', 'yaml.load( without SafeLoader'),
             (r'yaml\.unsafe_load', 'yaml.unsafe_load'),
             (r'Loader\s*=\s*yaml\.(Full)?Loader\b', 'yaml.Loader')]


def test_the_package_never_evaluates_or_shells_out_its_input():
    sources = sorted(PACKAGE.rglob('*.py')) + sorted((PACKAGE.parent / 'launch').rglob('*.py'))
    assert len(sources) > 10
    found = []
    for path in sources:
        for number, line in enumerate(path.read_text().splitlines(), 1):
            code = line.split('#', 1)[0]
            for pattern, what in FORBIDDEN:
                if re.search(pattern, code):
                    found.append(f'{path.relative_to(PACKAGE.parent)}:{number}: {what}: {line}')
    assert not found, '\n'.join(found)
