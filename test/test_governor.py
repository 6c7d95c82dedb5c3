"""The governor: its control law, in a closed loop with the emulator (no ROS),
and the `governor` executable against a real simulator.

The test rig is transient I's (m = 1 kg, k2 = 10 N/m, J_z = 1 kg*m^2, omega0
= 3 rad/s) with the bead held at x = 0.8 m by an axial force of 0.8 N: its
equilibrium at 3 rad/s, x = F/(k2 - m omega0^2). Braking pulls it in, and
with a 5 N limit on |R_y| the hardest constant brake (10 N*m) breaks the
limit (9.05 N, checked with simulate() below) while the brakes gentle enough
to keep it (2.8 N*m at most) take 1.07 s or more to stop the shaft.
"""
from __future__ import annotations

import functools
import importlib.util
import math
import time

import numpy as np
import pytest
import ros_processes as rp

from blade_osc.emulator import Emulator
from blade_osc.governor import GovernorConfig, choose_torque, reaction_y
from blade_osc.scenarios import load_scenario
from blade_osc.simulate import simulate

RY_TARGET = 5.0  # N
MAX_TORQUE = 10.0  # N*m: the simulator's max_brake_torque
RIG_OVERRIDES = {'brake_torque': 0.0, 'axial_force': 0.8, 'x0': 0.8, 'v0': 0.0}
SAMPLE_STEPS = 10  # 1 kHz integration, 100 Hz control: the simulator's defaults
DT = 1e-3  # s


def rig():
    return load_scenario('transient_i', **RIG_OVERRIDES).params


def config(**changes):
    p = rig()
    values = dict(mass=p.mass, shaft_inertia=p.shaft_inertia, max_torque=MAX_TORQUE,
                  ry_target=RY_TARGET)
    values.update(changes)
    return GovernorConfig(**values)


def stop_time(trajectory) -> float:
    stopped = np.flatnonzero(trajectory.omega <= 0.0)
    return float(trajectory.t[stopped[0]]) if stopped.size else math.inf


@functools.cache
def fastest_constant_brake_stop() -> float:
    """The earliest stop of a constant brake (0.1 N*m steps) that keeps |R_y| <= target."""
    p = rig()
    stops = [stop_time(run) for run in (simulate(p.replace(brake_torque=torque), 3.0)
                                        for torque in np.arange(0.1, MAX_TORQUE + 0.05, 0.1))
             if np.max(np.abs(run.R_y)) <= RY_TARGET]
    return min(stops)


def test_constant_brakes_against_the_limit():
    """The premise, from simulate(): the hardest constant brake breaks the
    limit; those that keep it stop the shaft in 1 s at best."""
    p = rig()
    hardest = simulate(p.replace(brake_torque=MAX_TORQUE), 3.0)
    assert np.max(np.abs(hardest.R_y)) > 1.5 * RY_TARGET
    assert fastest_constant_brake_stop() == pytest.approx(1.07, abs=0.01)  # 2.8 N*m
    # At rest in its equilibrium: without a brake nothing moves.
    coasting = simulate(p, 1.0)
    assert np.max(np.abs(coasting.x - 0.8)) < 1e-9 and np.max(np.abs(coasting.R_y)) < 1e-9


def closed_loop(delay_samples: int, t_end: float = 3.0, params=None, **changes):
    """The governor driving the emulator: one command per 10 ms sample, applied
    `delay_samples` samples late (the ROS round trip), until the goal speed
    (then the node's final command, GovernorConfig.final_torque). Returns the peak |R_y|
    over every 1 ms step before the goal, the time the goal was reached, the
    torques and the emulator."""
    cfg = config(**changes)
    emulator = Emulator(params or rig(), DT)
    queue, torques, peak, t_goal = [], [], 0.0, math.inf
    while emulator.t < t_end:
        _, x, xdot, _, _ = emulator.state
        omega, _ = emulator.omega()
        if cfg.reached(omega) and t_goal == math.inf:
            t_goal = emulator.t
            if cfg.final_torque() is not None:
                assert emulator.command_brake_torque(cfg.final_torque()) is None
        if t_goal == math.inf:
            queue.append(choose_torque(cfg, omega, x, xdot, SAMPLE_STEPS * DT))
            if len(queue) > delay_samples:
                torque = queue.pop(0)
                torques.append(torque)
                assert emulator.command_brake_torque(float(torque)) is None
        for _ in range(SAMPLE_STEPS):
            assert emulator.advance(1)
            if t_goal == math.inf:
                peak = max(peak, abs(emulator.reactions()[0]))
    return peak, t_goal, torques, emulator


@pytest.mark.parametrize('delay_samples', [0, 1, 2])
def test_spin_down_stays_inside_the_limit(delay_samples):
    peak, t_stop, torques, emulator = closed_loop(delay_samples)
    assert peak <= RY_TARGET, f'peak |R_y| = {peak:.3f} N'
    assert emulator.omega() == (0.0, 0.0)  # and the shaft stays stopped
    # As fast as the limit allows: faster than any constant brake that keeps it.
    assert t_stop < 0.8 < fastest_constant_brake_stop()
    assert max(torques) == MAX_TORQUE and min(torques) >= -MAX_TORQUE


def test_without_margin_the_sample_hold_overshoots():
    """Why the margin: the law is exact at the sample instant only."""
    peak, _, _, _ = closed_loop(0, margin=0.0)
    assert RY_TARGET < peak < 1.05 * RY_TARGET


def test_law_puts_r_y_on_the_band_edge_or_saturates():
    cfg = config()
    band = (1 - cfg.margin) * cfg.ry_target
    # Bead at rest at x = 0.8 m: R_y = -m x tau / J_z, so tau = band J_z / (m x).
    torque = choose_torque(cfg, 3.0, 0.8, 0.0)
    assert torque == pytest.approx(band / 0.8)
    assert reaction_y(cfg, 3.0, 0.8, 0.0, torque) == pytest.approx(-band)
    # Bead near the hub: the brake cannot move R_y much, so full brake.
    assert choose_torque(cfg, 3.0, 0.01, 0.0) == MAX_TORQUE
    # Coriolis alone beyond the band (C = 2 m omega xdot = -6 N): only a drive
    # brings R_y back to the band's edge ...
    torque = choose_torque(cfg, 3.0, 0.5, -1.0)
    assert torque == pytest.approx(-3.0)
    assert reaction_y(cfg, 3.0, 0.5, -1.0, torque) == pytest.approx(-band)
    # ... and where even a full drive cannot, it is the least |R_y| there is.
    assert choose_torque(cfg, 3.0, 0.1, -1.0) == -MAX_TORQUE
    # Negative rotation: a brake then raises omega, so the sign of the slope flips.
    assert reaction_y(cfg, -3.0, 0.8, 0.0, choose_torque(cfg, -3.0, 0.8, 0.0)) == \
        pytest.approx(band)


@pytest.mark.parametrize('direction, goal', [('down', 0.0), ('up', 6.0)])
def test_the_chosen_torque_keeps_r_y_in_the_band_wherever_a_torque_can(direction, goal):
    """Both senses of rotation, the bead moving in and out: wherever some torque in
    [-max, max] puts |R_y| inside the band, the chosen one does (reaction_y is the
    model it inverts); where none can, the chosen one is the least |R_y| there is."""
    cfg = config(direction=direction, omega_goal=goal)
    band = (1 - cfg.margin) * cfg.ry_target
    torques = np.linspace(-MAX_TORQUE, MAX_TORQUE, 4001)
    checked = 0
    for omega in (-3.0, -1.0, 1.0, 3.0):
        for x in (-0.6, 0.3, 0.8):
            for xdot in (-1.0, -0.3, 0.4):
                torque = choose_torque(cfg, omega, x, xdot)
                assert -MAX_TORQUE <= torque <= MAX_TORQUE
                r_y = abs(reaction_y(cfg, omega, x, xdot, torque))
                possible = np.abs(reaction_y(cfg, omega, x, xdot, torques))
                if possible.min() <= band:
                    assert r_y <= band * (1 + 1e-12), (omega, x, xdot, torque, r_y)
                    checked += 1
                else:
                    assert r_y <= possible.min() + 1e-9, (omega, x, xdot, torque, r_y)
    assert checked >= 20


def test_with_the_bead_on_the_shaft_axis_coriolis_alone_gets_the_full_torque():
    """At x = 0 the torque cannot move R_y = 2 m omega x': beyond the band the
    governor does what its direction asks, hardest (a brake down, a drive up)."""
    assert choose_torque(config(), 3.0, 0.0, 1.0) == MAX_TORQUE
    assert choose_torque(config(direction='up', omega_goal=5.0), 3.0, 0.0, 1.0) == -MAX_TORQUE


def test_spin_up_drives_hardest_and_stops_at_the_goal():
    cfg = config(direction='up', omega_goal=3.5)
    torque = choose_torque(cfg, 3.0, 0.8, 0.0)
    assert torque == pytest.approx(-(1 - cfg.margin) * RY_TARGET / 0.8)  # a drive
    # One 10 ms period from the goal: only the torque that lands on it.
    assert choose_torque(cfg, 3.49, 0.0, 0.0, period=0.01) == pytest.approx(-1.0)
    assert cfg.reached(3.5) and not cfg.reached(3.4)


def test_spin_up_stays_inside_the_limit():
    """Transient III's rig (k2 = 30 N/m) with the bead held at 0.2 m (axial
    force 4.2 N) driven from 3 to 5 rad/s with |R_y| <= 3 N: the bead moves
    out to its new equilibrium 0.84 m, and omega lands on the goal. Commands
    applied at once: one sample late, this rig's peak is 3.19 N, omega
    overshoots by 0.3 % (the last, capped torque comes too late) and the bead
    swings out to the end stop, which the governor does not watch."""
    params = load_scenario('transient_iii', brake_torque=0.0, axial_force=4.2, x0=0.2,
                           v0=0.0).params
    peak, t_goal, torques, emulator = closed_loop(0, 4.0, params, ry_target=3.0,
                                                  direction='up', omega_goal=5.0)
    assert peak <= 3.0, f'peak |R_y| = {peak:.3f} N'
    assert t_goal < 2.0 and min(torques) < 0.0  # it drove
    assert emulator.omega() == (5.0, 0.0)
    assert abs(emulator.state[1]) < params.half_length and emulator.end_stop_hits == 0


def test_a_spin_down_to_a_speed_holds_it():
    """Transient V's rig (no brake of its own) braked from 3 to 2 rad/s: at
    the goal the governor commands torque 0, and the shaft keeps the speed it
    reached (left braking, it ran on to rest: 0 rad/s at 6 s)."""
    params = load_scenario('transient_v').params
    cfg = config(omega_goal=2.0)
    assert cfg.final_torque() == 0.0 and config().final_torque() is None
    _, t_goal, torques, emulator = closed_loop(0, 6.0, params, omega_goal=2.0)
    assert t_goal < 1.0 and max(torques) > 0.0  # it braked
    omega, omega_dot = emulator.omega()
    assert omega_dot == 0.0 and 1.9 <= omega <= 2.0, omega


def test_config_is_validated():
    for changes in ({'margin': 1.0}, {'ry_target': 0.0}, {'direction': 'sideways'},
                    {'omega_goal': -1.0}, {'omega_goal': math.nan}, {'max_torque': math.nan},
                    {'direction': 'up', 'omega_goal': 0.0}):  # done before it starts
        with pytest.raises(ValueError):
            config(**changes)


# --------------------------------------------------------------------------
# The executable against a real simulator.

@pytest.mark.skipif(importlib.util.find_spec('rclpy') is None, reason='rclpy not installed')
def test_governor_node_keeps_r_y_inside_the_limit(tmp_path, assert_loopback_only):
    """governor + sim: the spin-down stays inside |R_y| <= 5 N, the shaft
    stops and the governor exits 0. Real time factor 0.5 so that a slow
    moment of this loaded machine costs fewer samples of delay."""
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import JointState
    overrides = [f'{name}:={value!r}' for name, value in RIG_OVERRIDES.items()]
    processes = rp.Processes()
    probe = rp.Probe('governor_test_probe')
    try:
        probe.watch(JointState, '/joint_states')
        probe.watch(WrenchStamped, '/reaction_wrench')
        sim = processes.start(rp.sim(tmp_path, 'transient_i', '-p', 'real_time_factor:=0.5',
                                     *sum((['-p', o] for o in overrides), [])))
        governor = processes.start(rp.NodeProcess(
            'governor_node', ['--ros-args', '-p', f'ry_target:={RY_TARGET}'],
            tmp_path / 'governor.log'))
        node = probe.node
        rp.wait_until(lambda: node.count_subscribers('/joint_states') >= 2
                      and node.count_publishers('/brake_torque') >= 1
                      and node.count_subscribers('/brake_torque') >= 1,
                      'the governor and the sim to connect', rp.STARTUP_TIMEOUT,
                      alive=processes.assert_alive)
        # The sim's writers matched to the governor's readers and this probe's.
        probe.wait_for_sim_writers({'/joint_states': 2, '/reaction_wrench': 2},
                                   alive=processes.assert_alive)
        assert assert_loopback_only([sim.pid, governor.pid]), 'no UDP socket bound'
        probe.unpause_sim()
        assert governor.wait(timeout=60) == 0, governor.output()
        assert 'done' in governor.output()
        joints = probe.messages('/joint_states')
        wrenches = probe.messages('/reaction_wrench')
        assert joints[-1].velocity[0] == 0.0  # stopped, and the brake holds it
        t_stop = next(rp.stamp_s(j.header.stamp) for j in joints if j.velocity[0] <= 0.0)
        peak = max(abs(w.wrench.force.y) for w in wrenches)
        assert peak <= RY_TARGET, f'peak |R_y| = {peak:.3f} N'
        # The fastest constant brake within the limit takes 1.07 s.
        assert t_stop < 1.0, f'stopped at t = {t_stop:.3f} s'
    finally:
        probe.close()
        processes.stop_all()


@pytest.mark.skipif(importlib.util.find_spec('rclpy') is None, reason='rclpy not installed')
def test_governor_node_started_near_the_goal_lands_on_it(tmp_path):
    """A spin-up from 3 to 3.02 rad/s (transient V: constant omega): the torque
    is capped so that one sample period lands on the goal. The first sample
    has no period yet; commanded uncapped there (10 N*m), the drive ran the
    shaft to 3.1 rad/s, five times the step. Every command is checked against
    the cap of the first period, J*(3.02 - 3)/10 ms = 2 N*m. How far omega runs
    past the goal also depends on how late the last command reaches the sim
    (the rig keeps a command until the next): a governor process the OS
    stalls for 40 ms of sim time runs it to 3.1 rad/s with capped commands
    (seen once under a full test run), so that is bounded only loosely."""
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64
    processes = rp.Processes()
    probe = rp.Probe('governor_goal_probe')
    try:
        probe.watch(JointState, '/joint_states')
        probe.watch(Float64, '/brake_torque')
        processes.start(rp.sim(tmp_path, 'transient_v', '-p', 'real_time_factor:=0.5'))
        governor = processes.start(rp.NodeProcess(
            'governor_node', ['--ros-args', '-p', 'direction:=up', '-p', 'omega_goal:=3.02'],
            tmp_path / 'governor.log'))
        node = probe.node
        # Subscribers: the governor's and this probe's on joint_states, the
        # sim's and this probe's on brake_torque.
        rp.wait_until(lambda: node.count_subscribers('/joint_states') >= 2
                      and node.count_subscribers('/brake_torque') >= 2
                      and probe.subscriptions['/brake_torque'].get_publisher_count() >= 1,
                      'the governor and the sim to connect', rp.STARTUP_TIMEOUT,
                      alive=processes.assert_alive)
        probe.wait_for_sim_writers({'/joint_states': 2}, alive=processes.assert_alive)
        # The probe's reader has matched the governor's writer, but the
        # writer matches it only when the governor's process hears of it,
        # and the run's few commands come within ~40 ms of the unpause: once
        # (a full CI run) the probe got none. The governor's MatchGate waits
        # for the readers its graph shows, but not for one it has not heard
        # of yet, and its writer's match cannot be seen from here: a second.
        time.sleep(1.0)
        probe.unpause_sim()
        assert governor.wait(timeout=60) == 0, governor.output()
        time.sleep(0.5)  # samples after the governor's last command
        omegas = [j.velocity[0] for j in probe.messages('/joint_states')]
        assert omegas[0] == 3.0 and 3.02 - 1e-9 <= omegas[-1], omegas[-5:]
        commands = [m.data for m in probe.messages('/brake_torque')]
        assert commands and commands[-1] == 0.0, commands  # the final: hold the speed
        assert all(-2.0 - 1e-9 <= torque <= 0.0 for torque in commands), commands
        assert max(omegas) <= 3.02 + 0.2, f'ran past the goal to {max(omegas):.4f} rad/s'
    finally:
        probe.close()
        processes.stop_all()


@pytest.mark.skipif(importlib.util.find_spec('rclpy') is None, reason='rclpy not installed')
def test_governor_refuses_bad_parameters_at_start(tmp_path):
    """Out of range (the declared range, and GovernorConfig's), a wrong choice,
    a misspelled key, or a spin-up with no goal: exit 2 with the reason,
    before any command."""
    import subprocess
    import sys
    cases = {'margin': (['-p', 'margin:=1.5'], 'margin'),
             'ry_target': (['-p', 'ry_target:=1e10'], 'ry_target'),   # the range alone
             'typo': (['-p', 'omega_gaol:=2.0'], 'unknown parameter(s) omega_gaol'),
             'direction': (['-p', 'direction:=sideways'], 'direction'),
             'up_to_zero': (['-p', 'direction:=up'], "direction 'up' needs omega_goal > 0")}
    runs = {name: subprocess.Popen(
        [sys.executable, '-m', 'blade_osc.governor_node', '--ros-args', *arguments],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        cwd=rp.REPO) for name, (arguments, _) in cases.items()}
    try:
        for name, process in runs.items():
            _, stderr = process.communicate(timeout=rp.STARTUP_TIMEOUT)
            assert process.returncode == 2, (name, stderr[-2000:])
            assert cases[name][1] in stderr and 'Traceback' not in stderr, (name, stderr[-2000:])
    finally:
        for process in runs.values():
            if process.poll() is None:
                process.kill()
                process.wait()


@pytest.mark.skipif(importlib.util.find_spec('rclpy') is None, reason='rclpy not installed')
def test_governor_parameters_are_read_only_and_a_goal_met_at_once_commands_nothing(tmp_path):
    """Its parameters are declared with ranges and read-only (a change was
    accepted and never applied); a goal the rig meets at the first sample
    (spin down to 5 rad/s at 3 rad/s) ends the run with no command, leaving
    the rig's brake law (before: a torque 0 that replaced it)."""
    from rcl_interfaces.srv import DescribeParameters, SetParameters
    from rclpy.parameter import Parameter
    from std_msgs.msg import Float64
    processes = rp.Processes()
    probe = rp.Probe('governor_params_probe')
    try:
        probe.watch(Float64, '/brake_torque')
        processes.start(rp.sim(tmp_path, 'transient_v', '-p', 'real_time_factor:=0.5'))
        governor = processes.start(rp.NodeProcess(
            'governor_node', ['--ros-args', '-p', 'omega_goal:=5.0'], tmp_path / 'governor.log'))
        node = probe.node
        rp.wait_until(lambda: node.count_subscribers('/joint_states') >= 1
                      and probe.subscriptions['/brake_torque'].get_publisher_count() >= 1,
                      'the governor up', rp.STARTUP_TIMEOUT, alive=processes.assert_alive)
        setter = node.create_client(SetParameters, '/blade_governor/set_parameters')
        result = rp.call_service(setter, SetParameters.Request(
            parameters=[Parameter('margin', value=0.2).to_parameter_msg()]),
            idempotent=True).results[0]
        assert not result.successful and 'read-only' in result.reason, result.reason
        describe = node.create_client(DescribeParameters, '/blade_governor/describe_parameters')
        margin, direction = rp.call_service(describe, DescribeParameters.Request(
            names=['margin', 'direction']), idempotent=True).descriptors
        assert margin.read_only and margin.floating_point_range
        assert 'up' in direction.additional_constraints
        probe.wait_for_sim_writers({'/joint_states': 1}, alive=processes.assert_alive)
        time.sleep(1.0)  # the governor's writer matched to this probe (see above)
        probe.unpause_sim()
        assert governor.wait(timeout=60) == 0, governor.output()
        assert 'done' in governor.output() and 'after 0 commands' in governor.output()
        time.sleep(0.5)
        assert probe.messages('/brake_torque') == []
    finally:
        probe.close()
        processes.stop_all()
