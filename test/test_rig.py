"""The main job, `rig` (scripts/rig.sh): sim + monitor + record + player from
one command, with a live status line, a summary, a bag and its figure. Run
as a process, as the README's Quickstart runs it; its summary is checked
against simulate() and its bag against what the sim must have published."""
from __future__ import annotations

import os
import re
import subprocess
import sys
import time

import numpy as np
import pytest

import conftest
from blade_osc.scenarios import load_scenario
from blade_osc.simulate import simulate

pytest.importorskip('rclpy')

from blade_osc.record import read_bag  # noqa: E402

PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'


def run_rig(tmp_path, *args, timeout=120):
    run = tmp_path / 'run'
    rig = subprocess.Popen([sys.executable, '-m', 'blade_osc.rig', '-o', str(run), *args],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                           cwd=conftest.REPO, env=dict(os.environ, PYTHONUNBUFFERED='1'))
    try:
        # Once the bag exists every child is up: check their sockets while they run.
        deadline = time.monotonic() + 60
        while not (run / 'bag').exists() and rig.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)
        if rig.poll() is None:
            conftest.assert_loopback_only([rig.pid])
        output, _ = rig.communicate(timeout=timeout)
    finally:
        if rig.poll() is None:
            rig.kill()
            rig.wait()
    return rig.returncode, output, run


def test_rig_runs_transient_iv_records_it_and_draws_it(tmp_path):
    duration = 2.0
    code, output, run = run_rig(tmp_path, '--scenario', 'transient_iv',
                                '--duration', str(duration), '--real-time-factor', '4')
    assert code == 0, output[-4000:]
    params = load_scenario('transient_iv').params
    reference = simulate(params, duration, 1e-3)

    summary = re.search(r'summary: transient_iv, sim time ([\d.]+) s, bead reached the end stop '
                        r'at t = ([\d.]+), peak \|x\| = ([\d.]+) m, peak \|R_y\| = ([\d.]+) N '
                        r'\(([\d.]+) N up to the end stop\), worst monitor level (\w+)', output)
    assert summary, output[-4000:]
    sim_time, t_exit, peak_x, peak_r_y, peak_on_rod, level = summary.groups()
    assert float(sim_time) == pytest.approx(duration)
    # The sim locates the end stop inside the step, as simulate() does (6 decimals printed).
    assert float(t_exit) == pytest.approx(reference.t_exit, abs=2e-6)
    assert float(peak_x) == pytest.approx(params.half_length)
    # Before the exit R_y is the model's; after it the interlock brakes with
    # max_brake_torque = 10 N*m at x = L: R_y = m*omega'*x = -10 N.
    before_exit = reference.t <= reference.t_exit
    assert float(peak_r_y) >= np.max(np.abs(reference.R_y[before_exit])) - 1e-3
    assert float(peak_r_y) == pytest.approx(10.0, abs=1e-3)
    # The model's peak, on the rod, at the recorded 100 Hz samples (3 decimals printed).
    samples_on_rod = reference.t[::10] <= reference.t_exit
    assert float(peak_on_rod) == pytest.approx(
        np.max(np.abs(reference.R_y[::10][samples_on_rod])), abs=1e-3)
    assert level == 'ERROR'
    assert re.search(r't = +[\d.]+ s +x = [+-][\d.]+ m +R_y = +[+-][\d.]+ N', output)  # status

    assert f'bag: {run / "bag"}' in output and f'figure: {run / "figure.png"}' in output
    joints = [(stamp, msg) for topic, _, stamp, msg in read_bag(run / 'bag', ['/joint_states'])]
    samples = round(duration * 100) + 1  # publish_rate 100 Hz, t = 0 included
    assert len(joints) == samples
    stamps = [msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec for _, msg in joints]
    assert stamps == [k * 10**7 for k in range(samples)]
    recorded_x = np.array([msg.position[1] for _, msg in joints])
    on_rod = reference.t[::10] < reference.t_exit
    np.testing.assert_allclose(recorded_x[:len(on_rod)][on_rod], reference.x[::10][on_rod],
                               atol=1e-12)
    assert (run / 'figure.png').read_bytes()[:8] == PNG_SIGNATURE


def test_bag_summary_gives_the_peaks_and_the_last_samples_time(tmp_path):
    """What the summary prints when recording: after a Ctrl-C the recorder drains
    while the sim runs on, so the bag ends later than the console's view, and the
    summary's sim time used to be the console's (7.66 s) beside the bag's peaks
    (to 8.75 s). It now takes the later of the two; the run above checks the line."""
    from blade_osc.record import BagWriter, qos, typestore
    from blade_osc.rig import bag_summary
    types = typestore()
    JointState = types.types['sensor_msgs/msg/JointState']
    Header, Time = types.types['std_msgs/msg/Header'], types.types['builtin_interfaces/msg/Time']
    Wrench = types.types['geometry_msgs/msg/WrenchStamped']
    vector = types.types['geometry_msgs/msg/Vector3']
    bag = BagWriter(tmp_path / 'bag')
    bag.add_topic('/joint_states', 'sensor_msgs/msg/JointState', [qos(True, False)])
    bag.add_topic('/reaction_wrench', 'geometry_msgs/msg/WrenchStamped', [qos(True, False)])
    for k, (x, r_y) in enumerate([(0.1, 2.0), (-0.7, -6.5), (0.3, 1.0)]):
        header = Header(stamp=Time(sec=8, nanosec=k * 370_000_000), frame_id='')
        joints = JointState(header=header, name=['rotor_joint', 'bead_joint', 'lift_joint'],
                            position=np.array([0.0, x, 0.0]), velocity=np.zeros(3),
                            effort=np.zeros(3))
        wrench = Wrench(header=header, wrench=types.types['geometry_msgs/msg/Wrench'](
            force=vector(x=0.0, y=r_y, z=0.0), torque=vector(x=0.0, y=0.0, z=0.0)))
        bag.write('/joint_states', k, types.serialize_cdr(joints, 'sensor_msgs/msg/JointState'))
        bag.write('/reaction_wrench', k,
                  types.serialize_cdr(wrench, 'geometry_msgs/msg/WrenchStamped'))
    bag.close()
    peak_x, peak_r_y, t_last, on_rod = bag_summary(tmp_path / 'bag')
    assert (peak_x, peak_r_y, on_rod) == (0.7, 6.5, 6.5)
    assert t_last == pytest.approx(8.74)
    # The peak up to an end stop at 8.2 s: the first sample's only.
    assert bag_summary(tmp_path / 'bag', t_end_stop=8.2)[3] == 2.0


def test_the_status_line_shows_x_and_r_y_of_one_instant():
    """joint_states and reaction_wrench arrive separately: the line shows the
    latest stamp both have reached (it used to put the last R_y received beside
    the last x, up to a sample apart, and print R_y twice at two times)."""
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import JointState
    from blade_osc.rig import Watcher

    class NoNode:
        def create_subscription(self, *args, **kwargs):
            return None

    def joints(t, x):
        msg = JointState(name=['rotor_joint', 'bead_joint', 'lift_joint'],
                         position=[0.0, x, 0.0], velocity=[3.0, 0.0, 0.0])
        msg.header.stamp.sec, msg.header.stamp.nanosec = int(t), round(t % 1 * 1e9)
        return msg

    def wrench(t, r_y):
        msg = WrenchStamped()
        msg.wrench.force.y = r_y
        msg.header.stamp.sec, msg.header.stamp.nanosec = int(t), round(t % 1 * 1e9)
        return msg
    watcher = Watcher(NoNode())
    watcher._on_wrench(wrench(0.99, -0.746))
    watcher._on_joints(joints(1.0, 0.4551))
    assert 'R_y =     +nan N' in watcher.status_line()   # no instant with both yet
    watcher._on_wrench(wrench(1.0, -0.805))
    watcher._on_joints(joints(1.01, 0.4500))
    line = watcher.status_line()
    assert 't =   1.000 s' in line and 'x = +0.4551 m' in line and 'R_y =   -0.805 N' in line
    assert watcher.t == pytest.approx(1.01) and watcher.peak_r_y == 0.805
    # The peak up to an end stop, without a bag (--no-record): of the samples seen.
    assert watcher.peak_r_y_until(0.995) == 0.746 and watcher.peak_r_y_until(1.0) == 0.805
    assert watcher.peak_r_y_until(0.5) == 0.0
    # reaction_wrench silent for more than 0.1 s of sim time: the latest state
    # without it, not a line frozen at its last instant.
    for k in range(102, 130):
        watcher._on_joints(joints(k / 100, 0.3))
    line = watcher.status_line()
    assert 't =   1.290 s' in line and 'x = +0.3000 m' in line and 'R_y =     +nan N' in line
    # A ~/reset sends sim time back: the new run shows at once (the dicts of
    # the old one held newer stamps and froze the line).
    for k in range(3):
        watcher._on_joints(joints(k / 100, 0.01 * k))
        watcher._on_wrench(wrench(k / 100, 0.1 * k))
    line = watcher.status_line()
    assert 't =   0.020 s' in line and 'x = +0.0200 m' in line and 'R_y =   +0.200 N' in line
    assert watcher.peak_r_y_until(1.0) == 0.2  # the new run's: t_end_stop is since the reset
    # Also where the old run's peak was at t = 0, as |R_y| = 2 m omega0 v0 is on the
    # default rig: a reset is sim time going back from the latest sample, not the peak.
    for t, r_y in ((0.0, 6.0), (0.01, 0.5), (0.02, 1.0),   # a run peaking at its start
                   (0.0, 0.0), (0.01, 0.5)):                   # reset: the next run
        watcher._on_wrench(wrench(t, r_y))
    assert watcher.peak_r_y_until(1.0) == 0.5
    # The monitor's STALE before it has data is start-up: 'waiting' until a
    # status has judged something, then its level (STALE included).
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

    def monitor_says(level):
        watcher._on_diagnostics(DiagnosticArray(status=[DiagnosticStatus(
            name='blade_monitor: data freshness', level=bytes([level]))]))
    monitor_says(3)
    assert watcher.status_line().endswith('monitor: waiting')
    monitor_says(0)
    assert watcher.status_line().endswith('monitor: OK')
    monitor_says(3)
    assert watcher.status_line().endswith('monitor: STALE')
    assert Watcher(NoNode(), no_monitor=True).status_line().endswith('monitor: none')


def test_rig_refuses_an_existing_run_directory(tmp_path):
    (tmp_path / 'run').mkdir()
    code, output, _ = run_rig(tmp_path, '--duration', '1', timeout=60)
    assert code == 2 and 'exists already' in output


def test_a_profile_run_is_drawn_without_the_scenarios_closed_form(tmp_path):
    """With --profile the player drives the shaft, so the scenario's brake law
    is not what ran: the figure is given no model to draw the closed form of
    (figure_model None), and the run's label names the profile. The parsing
    and the choice only: the drawing is test_plot's, the full run the test above."""
    from blade_osc import rig
    plain = rig.parse_args(['-o', str(tmp_path / 'a')])
    driven = rig.parse_args(['--profile', 'omega_steps', '--topic', 'omega_cmd',
                             '-o', str(tmp_path / 'b')])
    assert rig.figure_model(plain) == plain.scenario
    assert rig.figure_model(driven) is None
    assert rig.run_label(driven) == f'{driven.scenario} with the profile omega_steps on omega_cmd'


def test_writers_matched_waits_for_the_sims_own_match_counts():
    """The rig un-pauses only once the sim's diagnostics say its writers have
    matched every expected subscription (the graph alone can run ahead)."""
    from blade_osc.rig import expected_subscribers, writers_matched
    expected = expected_subscribers(['sim', 'monitor', 'record'])  # 3, 3 and 1
    ready = {'subscribers_joint_states': '3', 'subscribers_reaction_wrench': '3',
             'subscribers_clock': '1'}
    assert writers_matched(ready, expected)
    assert not writers_matched({}, expected)  # no diagnostics from the sim yet
    for topic in ready:
        assert not writers_matched({**ready, topic: '2' if topic != 'subscribers_clock'
                                    else '0'}, expected), topic
    # publish_clock off: the sim reports no /clock writer, and it is not waited for.
    assert writers_matched({**ready, 'subscribers_clock': ''}, expected)


@pytest.mark.parametrize('answered', [True, False])
def test_start_when_connected_sends_the_unpause_again_when_its_reply_is_lost(
        monkeypatch, capsys, answered):
    """rmw_fastrtps drops a reply when the server has not yet matched the
    client's reply reader; the sim has still run the request. Here a stand-in
    sim takes the first ~/pause(false) and never answers it, and answers the
    second: the rig must not give up on the first. A sim that never answers
    fails the start, and says so."""
    import threading

    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import JointState
    from std_srvs.srv import SetBool

    from blade_osc import rig
    monkeypatch.setattr(rig, 'UNPAUSE_RESEND_AFTER', 0.5)
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    stop, taken, server = threading.Event(), [], None
    try:
        stand_in = rclpy.create_node('blade_sim', context=context)
        stand_in.create_publisher(JointState, '/joint_states', 10)
        # In no executor: the thread below takes its requests itself.
        pause = stand_in.create_service(SetBool, '/blade_sim/pause', lambda req, res: res)

        def serve():
            while not stop.is_set():
                with pause.handle:
                    request, header = pause.handle.service_take_request(SetBool.Request)
                if request is None:
                    time.sleep(0.01)
                    continue
                taken.append((time.monotonic(), request.data))
                if answered and len(taken) > 1:  # the first one's reply is "lost"
                    pause.send_response(SetBool.Response(success=True), header)
        server = threading.Thread(target=serve, daemon=True)
        server.start()
        node = rclpy.create_node('rig_under_test', context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        started = rig.start_when_connected(node, executor, {}, [], SetBool,
                                           timeout=20.0 if answered else 5.0)
        if answered:
            assert started and [data for _, data in taken] == [False, False]
            # Resent after the wait, not at once (less the stand-in's 10 ms polling).
            assert taken[1][0] - taken[0][0] >= 0.5 - 0.02
        else:
            assert not started and len(taken) >= 2 and not any(data for _, data in taken)
            assert 'did not answer ~/pause(false)' in capsys.readouterr().err
    finally:
        stop.set()
        if server is not None:
            server.join(timeout=5)
        context.try_shutdown()


def test_the_player_ends_with_a_shorter_run():
    """With --duration below the scenario's the player gets --until it: it ends
    its play there ("done", exit 0) instead of being interrupted by the rig's
    stop and saying so in a run that went well; --duration 0 plays it all."""
    from blade_osc.rig import node_commands, parse_args
    player = node_commands(parse_args(['--duration', '3', '--no-record']))['player']
    assert player[-2:] == ['--until', '3.0']
    player = node_commands(parse_args(['--duration', '0', '--no-record']))['player']
    assert '--until' not in player
    # Off the sim's 1 ms step grid: where the sim ends, or the player would never
    # see its --until and the console its duration.
    assert parse_args(['--duration', '2.5554', '--no-record']).duration == 2.555
