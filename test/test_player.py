"""The player: profiles (scenarios and CSV files) without ROS, the command
line, and the `player` executable driving a real simulator in sim time."""
from __future__ import annotations

import importlib.util
import math
import re
import subprocess
import sys
import time

import numpy as np
import pytest
import ros_processes as rp

from blade_osc.player import (Profile, check_profile, load_profile, scenario_profile, stamp_ns,
                              to_ns)
from blade_osc.scenarios import load_scenario, scenario_names

LIMITS = {'brake_torque': 10.0, 'omega_cmd': 100.0}  # config/rig.yaml
needs_rclpy = pytest.mark.skipif(importlib.util.find_spec('rclpy') is None,
                                 reason='rclpy not installed')


@pytest.mark.parametrize('name', scenario_names())
def test_scenario_profile_is_its_constant_brake(name):
    scenario = load_scenario(name)
    profile = scenario_profile(name)
    assert profile.topic == 'brake_torque'
    assert profile.times == (0.0,)
    assert profile.values == (scenario.params.brake_torque,)
    assert profile.end == scenario.duration


def test_shipped_profiles_load():
    steps = load_profile('omega_steps', 'omega_cmd')
    assert steps.times == (0.0, 3.0, 6.0, 9.0) and steps.values == (3.0, 1.5, 2.5, 0.0)
    assert steps.end == 9.0
    pulses = load_profile('brake_pulses.csv', 'brake_torque')
    assert pulses.values == (0.0, 1.0, -1.0, 0.0)


def test_profile_file_format(tmp_path):
    path = tmp_path / 'p.csv'
    path.write_text('# a comment\n\ntime_s,torque_Nm\n0, 0.5  # trailing comment\n'
                    '1.5,-0.25\n')
    profile = load_profile(str(path), 'brake_torque')
    assert profile == Profile('brake_torque', (0.0, 1.5), (0.5, -0.25), 1.5)
    assert [profile.due(to_ns(t)) for t in (-0.1, 0.0, 1.49, 1.5, 99.0)] == [-1, 0, 0, 1, 1]


@pytest.mark.parametrize('start, point', [(0.03, 0.01), (0.0, 1.61), (0.0, 1.743),
                                          (2.37, 0.42)])
def test_a_point_is_due_at_the_clock_sample_of_its_time(start, point):
    """Elapsed sim time in whole nanoseconds, from /clock stamps as the node
    reads them: a point is due at the sample of its time, not the next one
    (in float seconds 0.04 - 0.03 is 0.009999999999999998 < 0.01, and 1.61 or
    1.743 s from a start at 0 fell just short the same way)."""
    profile = Profile('brake_torque', (0.0, point), (0.0, 1.0), point)
    started = stamp_ns(*divmod(to_ns(start), 1_000_000_000))
    at_point = stamp_ns(*divmod(to_ns(start + point), 1_000_000_000))
    assert profile.due(at_point - started) == 1 and profile.ended(at_point - started)
    assert profile.due(at_point - started - 1) == 0


@pytest.mark.parametrize('text, problem', [
    ('0, 1\n0, 2\n', 'strictly increasing'),
    ('0, 1\n-1, 2\n', 'strictly increasing'),
    ('0, 11\n', '|value| <= 10'),
    ('0, nan\n', 'finite'),
    ('0, 1\nfoo, 2\n', 'expected "t, value"'),
    ('0, 1, 2\n', 'expected "t, value"'),
    ('# nothing\n', 'no (t, value) points'),
    ('O, 1\n2, 3\n', 'the first point is at t = 2.0 s: a profile starts at t = 0'),  # O for 0
])
def test_bad_profile_files_are_refused(tmp_path, text, problem):
    path = tmp_path / 'bad.csv'
    path.write_text(text)
    with pytest.raises(ValueError, match=re.escape(problem)):
        load_profile(str(path), 'brake_torque')


def test_profile_checks():
    with pytest.raises(ValueError, match='topic'):
        check_profile(Profile('cmd_vel', (0.0,), (1.0,), 1.0), LIMITS)
    with pytest.raises(ValueError, match='end'):
        check_profile(Profile('omega_cmd', (0.0, 2.0), (1.0, 2.0), 1.0), LIMITS)
    assert check_profile(Profile('omega_cmd', (0.0,), (50.0,), 5.0), LIMITS)


def test_play_until_ends_a_longer_profile():
    """--until (the rig's --duration): the points from then on dropped, the end
    moved there; a profile that ends sooner is kept as it is."""
    from blade_osc.player import played_until
    steps = load_profile('omega_steps', 'omega_cmd')
    cut = played_until(steps, 2.5)
    assert cut.end == 2.5 and cut.times == tuple(t for t in steps.times if t < 2.5)
    assert cut.values == steps.values[:len(cut.times)]
    assert played_until(steps, steps.end + 1.0) == steps
    scenario = scenario_profile('transient_iv')
    assert played_until(scenario, 3.0) == Profile('brake_torque', (0.0,),
                                                   scenario.values, 3.0)
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match='until'):
            played_until(steps, bad)


@needs_rclpy
@pytest.mark.parametrize('args, message', [
    ([], 'one of the arguments --scenario --profile is required'),
    (['--profile', 'omega_steps'], '--profile needs --topic'),
    (['--scenario', 'transient_i', '--topic', 'omega_cmd'], 'a scenario plays brake_torque'),
    (['--profile', 'no_such_file', '--topic', 'omega_cmd'], 'no such file'),
    (['--scenario', 'transient_i', '--until', '0'], 'until = 0.0 s: must be a finite time > 0'),
])
def test_command_line_errors(args, message, capsys):
    from blade_osc.player_node import parse_args
    with pytest.raises(SystemExit) as exit_info:
        parse_args(args)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_command_line_error_exits_2_before_ros():
    result = subprocess.run([sys.executable, '-m', 'blade_osc.player_node', '--profile',
                             'omega_steps', '--ros-args', '-p', 'use_sim_time:=true'],
                            capture_output=True, text=True, timeout=120, cwd=rp.REPO)
    assert result.returncode == 2, result.stderr
    assert '--profile needs --topic' in result.stderr and 'Traceback' not in result.stderr


@pytest.mark.parametrize('value, words', [('-1.0', 'resend_period'), ('.nan', 'resend_period'),
                                          ('1', 'wrong type')])
def test_a_bad_resend_period_refuses_to_start(value, words):
    """A negative or NaN resend_period would turn the resends off unseen, and a
    wrong type ended in a traceback: all exit 2, naming the key."""
    result = subprocess.run([sys.executable, '-m', 'blade_osc.player_node', '--scenario',
                             'transient_i', '--ros-args', '-p', f'resend_period:={value}'],
                            capture_output=True, text=True, timeout=120, cwd=rp.REPO)
    assert result.returncode == 2, result.stderr
    assert words in result.stderr and 'Traceback' not in result.stderr, result.stderr


@pytest.fixture
def in_process():
    """An rclpy context of its own for nodes made in this process, and the list
    they go in: destroyed, and the context shut down, after the test."""
    import rclpy
    from rclpy.context import Context
    context = Context()
    rclpy.init(context=context, args=[])
    nodes = []
    yield context, nodes
    for node in nodes:
        node.destroy_node()
    context.try_shutdown()


@needs_rclpy
def test_commands_wait_for_every_subscriber_to_match_but_not_forever(monkeypatch, capfd,
                                                                       in_process):
    """The graph can show the sim's reader while the player's writer has
    matched only another one (a recorder's): the commands are held, as the
    first would be lost to the sim, and the profile keeps its t = 0. Played
    here with a reader DDS never matches (a transient-local one, incompatible
    with the volatile writer), which is given up on after MATCH_GRACE, with a
    warning; the point in force goes out then."""
    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64

    from blade_osc import player_node
    monkeypatch.setattr(player_node, 'MATCH_GRACE', 0.3)
    context, nodes = in_process
    listener = rclpy.create_node('player_test_listener', context=context)
    nodes.append(listener)
    reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    listener.create_subscription(Float64, '/brake_torque', lambda msg: None, reliable)
    player = player_node.PlayerNode(scenario_profile('transient_i'), context=context)
    nodes.append(player)

    def tick(t_ns: int) -> None:
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(t_ns, 10 ** 9)
        player._on_clock(msg)
    rp.wait_until(lambda: player.publisher.get_subscription_count() == 1
                  and player.count_subscribers('/brake_torque') == 1, 'the match')
    tick(0)
    assert player.start == 0 and player.sent == 0  # all matched: plays at once

    player.start, player.sent = None, -1
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    listener.create_subscription(Float64, '/brake_torque', lambda msg: None, latched)
    rp.wait_until(lambda: player.count_subscribers('/brake_torque') == 2, 'the graph')
    tick(10 ** 7)
    assert player.start == 10 ** 7 and player.sent == -1  # 1 of 2 matched: held
    time.sleep(0.4)
    tick(2 * 10 ** 7)
    assert player.start == 10 ** 7 and player.sent == 0
    assert 'not matched after 0.3 s' in capfd.readouterr().err


@needs_rclpy
def test_a_best_effort_clock_drives_the_player(in_process):
    """/clock as rosbag2's play --clock and most simulators publish it (rclcpp's
    ClockQoS: best effort). The player's reader used to be reliable, which DDS
    does not match with a best-effort writer: the player waited for /clock for good."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock

    from blade_osc import player_node
    context, nodes = in_process
    clock_node = rclpy.create_node('player_test_clock', context=context)
    nodes.append(clock_node)
    clock_pub = clock_node.create_publisher(
        Clock, '/clock', QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
    player = player_node.PlayerNode(scenario_profile('transient_i'), context=context)
    nodes.append(player)
    rp.wait_until(lambda: clock_pub.get_subscription_count() == 1,
                  "the player's /clock reader matched by a best-effort writer")
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(player)
    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = 2, 500_000_000
    deadline = time.monotonic() + 10.0
    while player.start is None and time.monotonic() < deadline:
        clock_pub.publish(msg)  # best effort: sent again until one arrives
        executor.spin_once(timeout_sec=0.05)
    assert player.start == 2_500_000_000, player.start  # t = 0 at that sample
    executor.shutdown()


# --------------------------------------------------------------------------
# The executable against a real simulator.

def play(tmp_path, player_args, real_time_factor: float, check_sockets=None,
         timeout: float = 60.0):
    """A paused transient-I sim and a player; unpause once they are connected,
    wait for the player to finish. Returns (the player's exit code, its log,
    the sim's joint_states, the commands)."""
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64
    topic = '/omega_cmd' if 'omega_cmd' in player_args else '/brake_torque'
    processes = rp.Processes()
    probe = rp.Probe('player_test_probe')
    try:
        probe.watch(JointState, '/joint_states')
        probe.watch(Float64, topic)
        probe.watch(DiagnosticArray, '/diagnostics')
        processes.start(rp.sim(tmp_path, 'transient_i', '-p', 'duration:=0.0',
                               '-p', f'real_time_factor:={real_time_factor}'))
        player = processes.start(rp.NodeProcess('player_node', player_args,
                                                tmp_path / 'player.log'))
        node = probe.node
        # This probe's reader matched to the player's writer (its own count),
        # so that it gets every command the player publishes.
        rp.wait_until(lambda: node.count_subscribers('/clock') >= 1
                      and probe.subscriptions[topic].get_publisher_count() >= 1
                      and node.count_subscribers(topic) >= 2,
                      'the player and the sim to connect', rp.STARTUP_TIMEOUT,
                      alive=processes.assert_alive)
        # The graph shows the endpoints as this process discovered them: the
        # sim's /clock writer must have matched the player's reader before
        # t = 0, and its joint_states writer this probe's (the sim's
        # diagnostics count its matched readers).
        probe.wait_for_sim_writers({'/clock': 1, '/joint_states': 1},
                                   alive=processes.assert_alive)
        if check_sockets is not None:
            assert check_sockets([p.pid for p in processes.items]), 'no UDP socket bound'
        probe.unpause_sim()
        code = player.wait(timeout)
        # Each change of value the player logs was acknowledged by every reader
        # before it exited: wait for this probe's executor to have taken them.
        logged = re.findall(r'(?:brake_torque|omega_cmd) = (\S+) at t = ', player.output())
        changes = [float(value) for value in logged]
        if code == 0:
            assert changes, player.output()
            rp.wait_until(lambda: distinct(m.data for m in probe.messages(topic)) == changes,
                          f'the changes of command the player logged: {changes}')
        return (code, player.output(), probe.messages('/joint_states'),
                [msg.data for msg in probe.messages(topic)])
    finally:
        probe.close()
        processes.stop_all()


def distinct(values) -> list:
    """values without repeats in a row."""
    values = list(values)
    return [v for i, v in enumerate(values) if i == 0 or v != values[i - 1]]


def torque_switches(joints):
    """(sim time, torque) each time the torque on the shaft changes. The
    rotor's effort is J_z omega_dot = -torque while omega > 0."""
    switches = []
    for joint in joints:
        torque = round(-joint.effort[0], 9)
        if not switches or switches[-1][1] != torque:
            switches.append((rp.stamp_s(joint.header.stamp), torque))
    return switches


@needs_rclpy
def test_player_plays_a_brake_profile_in_sim_time(tmp_path):
    code, log, joints, commands = play(
        tmp_path, ['--profile', 'brake_pulses', '--topic', 'brake_torque'], real_time_factor=2.0)
    assert code == 0, log
    assert 'done: profile played' in log
    switches = torque_switches(joints)
    # The sim's own brake (transient I: 0.3 N*m) until the first command arrives.
    assert [torque for _, torque in switches] == [0.3, 0.0, 1.0, -1.0, 0.0], switches
    # Each value once when due, then again every 0.1 s of sim time (resend_period).
    assert distinct(commands) == [0.0, 1.0, -1.0, 0.0], commands
    published = int(re.search(r'(\d+) commands published', log).group(1))
    assert 25 <= published <= 35 and len(commands) <= published, (published, commands)
    start = switches[1][0]
    for (t, _), planned in zip(switches[1:], (0.0, 1.0, 2.0, 3.0)):
        # Each command lands at its time in the profile, give or take the
        # round trip (0.5 s of sim time is 0.25 s of wall time here).
        assert planned <= t - start + 0.005 and t - start <= planned + 0.5, switches
    assert start < 1.0, 'the first command came late'


@needs_rclpy
def test_player_plays_a_scenario(tmp_path, assert_loopback_only):
    code, log, joints, _ = play(tmp_path, ['--scenario', 'transient_iv'], real_time_factor=5.0,
                                check_sockets=assert_loopback_only)
    assert code == 0, log
    switches = torque_switches(joints)
    assert [torque for _, torque in switches] == [0.3, -0.3], switches  # spin-up
    # Done after the scenario's 10 s of sim time, counted from the first /clock.
    played = re.search(r'done: profile played from t = (\S+) to (\S+) s', log)
    assert played, log
    began, ended = map(float, played.groups())
    assert began < 1.0 and 10.0 <= ended - began < 10.05


@needs_rclpy
def test_player_plays_omega_setpoints(tmp_path):
    profile = tmp_path / 'omega.csv'
    profile.write_text('t, omega\n0, 2.0\n1.5, 2.5\n')
    code, log, joints, _ = play(tmp_path, ['--profile', str(profile), '--topic', 'omega_cmd'],
                                real_time_factor=2.0)
    assert code == 0, log
    # The sim ramps to each setpoint at max_angular_accel = 1 rad/s^2: from
    # 3 down to 2 rad/s in 1 s, holds 2 until the second setpoint, then rises.
    t = np.array([rp.stamp_s(j.header.stamp) for j in joints])
    omega = np.array([j.velocity[0] for j in joints])
    # The rotor's effort is J_z omega_dot: -0.3 N*m under transient I's own
    # brake, -1 N*m once the first setpoint arrived and the ramp began.
    t0 = t[np.argmax([j.effort[0] == -1.0 for j in joints])] - 0.01
    ramp = (t > t0 + 0.1) & (t < t0 + 0.9)
    assert np.polyfit(t[ramp], omega[ramp], 1)[0] == pytest.approx(-1.0, abs=1e-6)
    hold = (t > t0 + 1.05) & (t < t0 + 1.25)
    assert hold.any() and np.all(omega[hold] == 2.0)
    assert 2.0 < omega[-1] <= 2.5
