"""Reliability over real rclpy, with the package's executables in processes
of their own: the command timeout and the fault injection as published,
generated bad commands, a command flood and a saturated CPU core, refused
parameter files, and killing and restarting the sim and the monitor.

The ROS-free parts (the timeout's and the faults' exact behaviour, 10^5
generated commands through the Emulator, the static security check) are in
test_faults.py. Full-length figures: bench/reliability.py.

DDS stays on loopback (conftest sets the environment before rclpy loads;
every test checks the sockets of the processes it starts), every process is
stopped in a finally, and every wait has a deadline.
"""
from __future__ import annotations

import math
import random
import statistics
import subprocess
import sys
import time

import pytest

import conftest
from ros_processes import (REPO, STARTUP_TIMEOUT, TIMEOUT, NodeProcess, Probe, Processes,
                           call_service, stamp_s, wait_until)

# rclpy-based imports after conftest, which has set the loopback environment.
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Bool, Float64  # noqa: E402
from std_srvs.srv import SetBool, Trigger  # noqa: E402

from blade_osc.emulator import Emulator, Faults, Limits  # noqa: E402
from blade_osc.params import RigParams  # noqa: E402

SIM_STATUS = 'blade_sim: simulator'
FRESHNESS = 'blade_monitor: data freshness'
FORECAST = 'blade_monitor: forecast and interlock'


def level_of(value) -> int:
    return value[0] if isinstance(value, bytes) else value


OK, WARN, ERROR, STALE = (level_of(DiagnosticStatus.OK), level_of(DiagnosticStatus.WARN),
                          level_of(DiagnosticStatus.ERROR), level_of(DiagnosticStatus.STALE))
RIG = RigParams()  # config/rig.yaml is transient I: the defaults


class RigProbe(Probe):
    """ros_processes.Probe plus publishers, parameter and service calls, and
    the diagnostics decoded per status name."""

    def __init__(self, name: str):
        super().__init__(name)
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.brake_pub = self.node.create_publisher(Float64, '/brake_torque', reliable)
        self.omega_pub = self.node.create_publisher(Float64, '/omega_cmd', reliable)
        self.clients: dict = {}

    def call(self, srv_type, name: str, request, timeout: float = TIMEOUT,
             idempotent: bool = False):
        client = self.clients.get(name)
        if client is None:
            client = self.clients[name] = self.node.create_client(srv_type, name)
        return call_service(client, request, timeout, idempotent)

    def set_parameters(self, node: str, **values) -> None:
        request = SetParameters.Request(parameters=[
            Parameter(name, value=value).to_parameter_msg() for name, value in values.items()])
        results = self.call(SetParameters, f'/{node}/set_parameters', request,
                            idempotent=True).results
        for name, result in zip(values, results):
            assert result.successful, (name, result.reason)

    def statuses(self, name: str) -> list[tuple[int, str, dict]]:
        """(level, message, values) of every status `name` on /diagnostics so far."""
        return [(level_of(status.level), status.message,
                 {kv.key: kv.value for kv in status.values})
                for array in self.messages('/diagnostics') for status in array.status
                if status.name == name]

    def last_status(self, name: str):
        found = self.statuses(name)
        return found[-1] if found else (None, '', {})


@pytest.fixture
def probe():
    probe = RigProbe('reliability_probe')
    for msg_type, topic in ((JointState, '/joint_states'), (WrenchStamped, '/reaction_wrench'),
                            (Clock, '/clock'), (DiagnosticArray, '/diagnostics')):
        probe.watch(msg_type, topic)
    try:
        yield probe
    finally:
        probe.close()


@pytest.fixture
def light_probe():
    """joint_states and /diagnostics only: less for this process to keep up with at 1 kHz."""
    probe = RigProbe('reliability_probe')
    for msg_type, topic in ((JointState, '/joint_states'), (DiagnosticArray, '/diagnostics')):
        probe.watch(msg_type, topic)
    try:
        yield probe
    finally:
        probe.close()


@pytest.fixture
def processes():
    processes = Processes()
    try:
        yield processes
    finally:
        processes.stop_all()


def start_sim(processes: Processes, tmp_path, *ros_args: str, log: str = 'sim') -> NodeProcess:
    return processes.start(NodeProcess('sim_node', ['--ros-args', *ros_args],
                                       tmp_path / f'{log}.log'))


def wait_connected(probe: RigProbe, processes: Processes, subscribers: int = 1) -> None:
    """Matched both ways: this probe's command writers to `subscribers`
    readers (their own counts), and the sim's writers to this probe's readers
    (the sim's diagnostics count them)."""
    wait_until(lambda: (probe.brake_pub.get_subscription_count() >= subscribers
                        and probe.omega_pub.get_subscription_count() >= subscribers),
               'the sim connected', STARTUP_TIMEOUT, processes.assert_alive)
    probe.wait_for_sim_writers({topic: 1 for topic in ('/joint_states', '/reaction_wrench',
                                                       '/clock') if topic in probe.subscriptions},
                               alive=processes.assert_alive)


def joints(probe: RigProbe) -> list[tuple[int, tuple, tuple, tuple]]:
    """(stamp ns, position, velocity, effort) of every joint_states so far."""
    return [(m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec, tuple(m.position),
             tuple(m.velocity), tuple(m.effort)) for m in probe.messages('/joint_states')]


def clock_s(probe: RigProbe) -> float:
    clocks = probe.messages('/clock')
    return stamp_s(clocks[-1].clock) if clocks else -1.0


def all_finite(samples) -> bool:
    return all(math.isfinite(v) for _, *groups in samples for group in groups for v in group)


# ------------------------------------------------------------------------------

def test_command_timeout_and_fault_injection_as_published(probe, processes, tmp_path):
    """One sim: the timeout brakes at t = 0.3 s, a seeded drop pattern is exactly
    the Faults one, noise has its std around the (re-integrated) truth, and a
    frozen sensor repeats its values with new stamps; diagnostics say so."""
    timeout, drop, seed = 0.3, 0.25, 5
    sim = start_sim(processes, tmp_path, '-p', 'start_paused:=true',
                    '-p', f'command_timeout:={timeout}', '-p', f'fault_drop_fraction:={drop}',
                    '-p', f'fault_seed:={seed}', '-p', 'real_time_factor:=2.0')
    wait_connected(probe, processes)
    conftest.assert_loopback_only([sim.pid])
    probe.unpause_sim()
    wait_until(lambda: clock_s(probe) >= 3.0, '3 s of sim time', TIMEOUT, processes.assert_alive)

    # -- drops: exactly the seeded pattern, /clock untouched
    period_ns = 10 ** 7  # 100 Hz
    clock_stamps = sorted({round(stamp_s(c.clock) * 1e9) for c in probe.messages('/clock')})
    published = [k for k in range(len(clock_stamps)) if clock_stamps[k] == k * period_ns]
    assert len(published) == len(clock_stamps) >= 300, 'gaps in /clock'
    pattern = Faults(drop_fraction=drop, seed=seed)
    expected = [k * period_ns for k in published if pattern.apply((0.0,)) is not None]
    # Read after /clock: samples stamped past its last one are left out.
    received = [s for s, *_ in joints(probe) if s <= clock_stamps[-1]]
    assert received == expected[:len(received)] and len(received) >= len(expected) - 10
    fraction = 1 - len(received) / len(clock_stamps)
    print(f'\ndrop: {fraction:.3f} of {len(clock_stamps)} publications dropped '
          f'(fault_drop_fraction {drop}, seed {seed})')
    assert fraction == pytest.approx(drop, abs=0.08)
    wrench_stamps = [round(stamp_s(w.header.stamp) * 1e9) for w in
                     probe.messages('/reaction_wrench')]
    assert wrench_stamps[:len(received)] == received[:len(wrench_stamps)]

    # -- the timeout: J_z omega' = -0.3 N*m before 0.3 s, -max_brake_torque after
    samples = joints(probe)
    rotor_before = {round(e[0], 9) for s, _, _, e in samples if 0 < s < 0.29e9}
    rotor_after = {round(e[0], 9) for s, _, _, e in samples if 0.31e9 < s < 0.5e9}
    assert rotor_before == {-0.3} and rotor_after == {-10.0}, (rotor_before, rotor_after)
    wait_until(lambda: probe.last_status(SIM_STATUS)[2].get('timed_out')
               == 'true', 'the timeout in the diagnostics', TIMEOUT, processes.assert_alive)
    level, message, values = probe.last_status(SIM_STATUS)
    assert level == WARN and 'command timeout' in message, message
    assert (values['command_timeouts'], values['mode'], values['faults']) == \
        ('1', 'timeout', 'drop 0.25'), values
    assert 'no valid command for command_timeout = 0.3 s' in sim.output()
    # A later command_timeout changes the next timeout, not what this one says it was.
    probe.set_parameters('blade_sim', command_timeout=2.0)
    seen = len(probe.statuses(SIM_STATUS))
    wait_until(lambda: len(probe.statuses(SIM_STATUS)) >= seen + 2, 'two more statuses', TIMEOUT,
               processes.assert_alive)
    message = probe.last_status(SIM_STATUS)[1]
    assert 'no valid command came for 0.3 s' in message, message

    # -- noise: around the truth re-integrated here with the same code
    std = 0.01
    mark = len(probe.messages('/joint_states'))
    probe.set_parameters('blade_sim', fault_drop_fraction=0.0, fault_noise_std=std)
    t_mark = clock_s(probe)
    wait_until(lambda: clock_s(probe) >= t_mark + 2.0, '2 s more of sim time', TIMEOUT,
               processes.assert_alive)
    noisy = [j for j in joints(probe)[mark:] if j[0] > t_mark * 1e9 + 0.1e9]
    truth = Emulator(RIG, 1e-3, Limits())
    truth.set_command_timeout(timeout)
    errors = []
    for stamp, position, velocity, _ in noisy:
        truth.advance(stamp // 10 ** 6 - truth.step_count)
        theta, x, xdot, z, zdot = truth.state
        omega = truth.omega()[0]
        errors += [a - b for a, b in zip(position + velocity, (theta, x, z, omega, xdot, zdot))]
    observed = statistics.pstdev(errors)
    print(f'noise: std {observed:.5f} over {len(errors)} values (fault_noise_std {std})')
    assert len(errors) >= 600 and observed == pytest.approx(std, rel=0.15)
    assert abs(statistics.fmean(errors)) < 5 * std / math.sqrt(len(errors))

    # -- freeze: the same values again, with new stamps
    probe.set_parameters('blade_sim', fault_noise_std=0.0, fault_freeze=True)
    mark, t_mark = len(probe.messages('/joint_states')), clock_s(probe)
    wait_until(lambda: clock_s(probe) >= t_mark + 0.6, '0.6 s more', TIMEOUT,
               processes.assert_alive)
    # From 0.1 s of sim time after the probe's clock at the change, as for the
    # noise: samples published before it may still be in flight at `mark`.
    frozen = [j for j in joints(probe)[mark:] if j[0] > t_mark * 1e9 + 0.1e9]
    assert len(frozen) >= 30 and len({(p, v, e) for _, p, v, e in frozen}) == 1
    assert len({s for s, *_ in frozen}) == len(frozen)  # stamps keep advancing
    wait_until(lambda: probe.last_status(SIM_STATUS)[2]['faults'] == 'freeze', 'freeze in '
               'the diagnostics', TIMEOUT, processes.assert_alive)

    # -- a valid command ends the timeout; faults off gives a healthy sim again
    probe.set_parameters('blade_sim', fault_freeze=False)
    probe.omega_pub.publish(Float64(data=1.0))
    wait_until(lambda: probe.last_status(SIM_STATUS)[2]['timed_out'] == 'false'
               and probe.last_status(SIM_STATUS)[0] == OK,
               'timed_out false and OK', TIMEOUT, processes.assert_alive)
    assert all_finite(joints(probe))


BAD = [math.nan, -math.nan, math.inf, -math.inf, 5e-324, -5e-324, 1e308, -1e308, 1e16,
       10.000000000000002, -100.00000000000001]


def generated_commands(n: int, seed: int) -> list[tuple[str, float]]:
    rng = random.Random(seed)

    def value():
        kind = rng.random()
        if kind < 0.3:
            return rng.choice(BAD)
        if kind < 0.4:
            return math.ldexp(rng.random(), rng.randint(-1074, 1023)) * rng.choice((-1, 1))
        return rng.uniform(-15.0, 15.0) if kind < 0.7 else rng.uniform(-120.0, 120.0)
    return [(rng.choice(('brake_torque', 'omega_cmd')), value()) for _ in range(n)]


def test_generated_bad_commands_to_the_real_sim(probe, processes, tmp_path):
    commands = generated_commands(3000, seed=11)
    limits = Limits()
    refused = sum(1 for kind, v in commands if not (math.isfinite(v) and abs(v) <= (
        limits.max_brake_torque if kind == 'brake_torque' else limits.max_omega)))
    # The sim's command subscriptions keep the last 10, as a ROS controller
    # expects, so a burst of more than 10 while the sim is descheduled loses the
    # oldest (seen on a loaded CI machine). Bursts of 9, each sent only when the
    # diagnostics have counted the one before, can lose nothing.
    sim = start_sim(processes, tmp_path, '-p', 'end_stop:=bounce', '-p', 'diagnostics_rate:=100.0')
    wait_connected(probe, processes)
    publishers = {'brake_torque': probe.brake_pub, 'omega_cmd': probe.omega_pub}

    def counted(total):
        values = probe.last_status(SIM_STATUS)[2]
        return values and int(values['commands_accepted']) + int(values['commands_refused']) \
            >= total and values
    started = time.monotonic()
    for first in range(0, len(commands), 9):
        for kind, value in commands[first:first + 9]:
            publishers[kind].publish(Float64(data=value))
        values = wait_until(lambda: counted(min(first + 9, len(commands))),
                            f'commands {first}..{first + 8} counted', TIMEOUT,
                            processes.assert_alive)
    print(f'\nbad input: {len(commands)} commands in {time.monotonic() - started:.1f} s, '
          f'{refused} of them invalid')
    assert int(values['commands_refused']) == refused, values
    assert int(values['commands_accepted']) == len(commands) - refused, values
    sim.assert_alive()
    samples = joints(probe)
    assert len(samples) > 100 and all_finite(samples)
    assert all(abs(p[1]) <= RIG.half_length for _, p, _, _ in samples)
    wrenches = probe.messages('/reaction_wrench')
    assert all(math.isfinite(w.wrench.force.y) and math.isfinite(w.wrench.force.z)
               for w in wrenches)
    assert 'Traceback' not in sim.output()
    conftest.assert_loopback_only([sim.pid])


def stamps_contiguous(stamps: list[int], period_ns: int) -> list[tuple[int, int]]:
    """The pairs of consecutive stamps that are not one period apart."""
    return [(a, b) for a, b in zip(stamps, stamps[1:]) if b - a != period_ns]


def test_flood_and_a_saturated_core_keep_sim_time_exact(light_probe, processes, tmp_path):
    """1 kHz publishing: quiet, a 10 kHz command flood for 2 s, the other core
    saturated for 2 s. Stamps stay contiguous multiples of 1 ms throughout (catch
    up, never skip), the rate holds, and overruns are counted and reported."""
    probe = light_probe
    sim = start_sim(processes, tmp_path, '-p', 'publish_rate:=1000', '-p', 'start_paused:=true')
    wait_connected(probe, processes)
    probe.unpause_sim()
    start = time.monotonic()
    time.sleep(1.0)
    flooder = subprocess.Popen([sys.executable, str(REPO / 'bench' / 'reliability.py'),
                                'flood', '10000', '2'], stdout=subprocess.PIPE, text=True,
                               cwd=REPO)
    busy = None
    try:
        assert flooder.stdout.readline().strip() == 'ready'
        flood_from = time.monotonic()
        out, _ = flooder.communicate(timeout=60)
        flood_to = time.monotonic()
        sent = int(out.split('"sent": ')[1].split(',')[0])
        busy = subprocess.Popen([sys.executable, '-c', 'while True: pass'])
        busy_from = time.monotonic()
        time.sleep(2.0)
        busy_to = time.monotonic()
    finally:
        for process in (flooder, busy):
            if process is not None and process.poll() is None:
                process.kill()
                process.wait(timeout=30)
    # The newest command wins after a flood (keep-last 10): a distinct one
    # sent after it shows in the diagnostics.
    probe.brake_pub.publish(Float64(data=0.25))
    after_stress = busy_to - start + 0.5  # s of sim time (RTF 1), past the stress

    def settled():
        values = probe.last_status(SIM_STATUS)[2]
        return (values and float(values['sim_time']) >= after_stress
                and values['command'] == '0.25' and values['mode'] == 'torque' and values)
    status = wait_until(settled, 'diagnostics after the stress with the last command',
                        TIMEOUT, sim.assert_alive)
    # The probe has caught up with every sample up to that status.
    wait_until(lambda: probe.messages('/joint_states')[-1].header.stamp.sec
               >= int(float(status['sim_time'])), 'the samples up to the status', TIMEOUT)
    received = probe.messages('/joint_states')
    stamps = [m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec for m in received]
    gaps = stamps_contiguous(stamps, 10 ** 6)
    assert stamps[0] == 0 and not gaps, gaps[:10]
    print(f'\nflood: {sent} commands in {flood_to - flood_from:.2f} s '
          f'({sent / (flood_to - flood_from):.0f} Hz); cpu stress {busy_to - busy_from:.1f} s; '
          f'{len(stamps)} samples, 0 gaps, overruns {status["overruns"]}, '
          f'lag {float(status["lag_s"]) * 1e3:.1f} ms, '
          f'commands accepted {status["commands_accepted"]}')
    assert status['overruns'].isdigit() and status['catch_up_throttled'].isdigit()
    # The sim's own measure of sim time behind its steady-clock schedule.
    assert float(status['lag_s']) < 0.5, 'sim time fell behind the steady clock'
    assert int(status['commands_accepted']) > 0
    conftest.assert_loopback_only([sim.pid, flooder.pid] if flooder.poll() is None
                                  else [sim.pid])


def _start_refused(tmp_path, module: str, name: str, yaml_text: str):
    path = tmp_path / f'{name}.yaml'
    path.write_text(yaml_text)
    return subprocess.Popen([sys.executable, '-m', f'blade_osc.{module}', '--ros-args',
                             '--params-file', str(path)], stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)


# test_sim_node covers the sim's unknown key, wrong type and indivisible rates,
# test_monitor_node the monitor's unknown key and wrong type: these are the rest.
REFUSED_FILES = {
    'sim_out_of_range': ('sim_node', 'k2: -1.0', ['k2']),
    'sim_fault_out_of_range': ('sim_node', 'fault_drop_fraction: 1.5', ['fault_drop_fraction']),
    'sim_timeout_wrong_type': ('sim_node', 'command_timeout: soon', ['command_timeout',
                                                                    'wrong type']),
    'monitor_out_of_range': ('monitor_node', 'stale_timeout: -1.0', ['stale_timeout']),
    'monitor_rig_out_of_range': ('monitor_node', 'half_length: 0.0', ['half_length']),
}


def test_bad_parameter_files_refuse_to_start_with_exit_code_2(tmp_path):
    runs = {name: _start_refused(tmp_path, module, name, f'/**:\n  ros__parameters:\n    {line}\n')
            for name, (module, line, _) in REFUSED_FILES.items()}
    outputs = {}
    try:
        for name, process in runs.items():
            outputs[name] = process.communicate(timeout=STARTUP_TIMEOUT)[1]
    finally:
        for process in runs.values():
            if process.poll() is None:
                process.kill()
                process.wait()
    for name, (_, _, words) in REFUSED_FILES.items():
        assert runs[name].returncode == 2, (name, outputs[name][-2000:])
        for word in words:
            assert word in outputs[name], (name, word, outputs[name][-2000:])
        assert 'Traceback' not in outputs[name], (name, outputs[name][-2000:])


def test_sim_and_monitor_killed_and_restarted(probe, processes, tmp_path):
    safe: list[bool] = []
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    latched_qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
    probe.node.create_subscription(Bool, '/blade_monitor/safe',
                                   lambda m: safe.append(m.data), latched_qos)
    monitor = processes.start(NodeProcess('monitor_node', ['--ros-args'],
                                          tmp_path / 'monitor.log'))
    sim = start_sim(processes, tmp_path, '-p', 'end_stop:=bounce')
    wait_until(lambda: safe and safe[-1] is True, '~/safe true', STARTUP_TIMEOUT,
               processes.assert_alive)
    conftest.assert_loopback_only([sim.pid, monitor.pid])

    # -- SIGKILL the sim: STALE within 2 stale_timeouts, the interlock latched
    sim.proc.kill()
    sim.proc.wait(timeout=30)
    killed = time.monotonic()
    wait_until(lambda: probe.last_status(FRESHNESS)[0] == STALE, 'STALE', TIMEOUT,
               monitor.assert_alive)
    stale_delay = time.monotonic() - killed
    wait_until(lambda: probe.last_status(FORECAST)[2].get('interlock_latched') == 'true'
               and safe[-1] is False, 'latched, not safe', TIMEOUT, monitor.assert_alive)
    print(f'\nkill: STALE seen {stale_delay * 1e3:.0f} ms after SIGKILL of the sim '
          f'(stale_timeout 0.5 s)')
    assert stale_delay < 2 * 0.5 + 0.3  # + this probe's own polling and delivery

    # -- a new sim: fresh data, but still latched until the monitor's ~/reset
    sim2 = start_sim(processes, tmp_path, '-p', 'end_stop:=bounce', log='sim2')
    wait_until(lambda: probe.last_status(FRESHNESS)[0] != STALE, 'fresh data again',
               STARTUP_TIMEOUT, processes.items[-1].assert_alive)
    time.sleep(1.0)
    assert probe.last_status(FORECAST)[2]['interlock_latched'] == 'true' and safe[-1] is False

    def sim_value(name):
        return probe.last_status(SIM_STATUS)[2].get(name)
    # The new sim took the latch from ~/interlock (transient local): it brakes itself.
    wait_until(lambda: sim_value('interlocked') == 'true', 'the new sim interlocked', TIMEOUT,
               sim2.assert_alive)
    assert sim_value('interlock_publishers') == '1' and sim_value('mode') == 'interlock'
    # (Resent if unanswered: a second reset answers 'was not latched', success too.)
    response = probe.call(Trigger, '/blade_monitor/reset', Trigger.Request(), idempotent=True)
    assert response.success, response.message
    wait_until(lambda: safe[-1] is True and sim_value('interlocked') == 'false',
               '~/safe true after ~/reset, and the sim released', TIMEOUT, monitor.assert_alive)

    # -- latched again (a paused sim goes STALE); the sim runs on, still interlocked
    assert probe.call(SetBool, '/blade_sim/pause', SetBool.Request(data=True),
                      idempotent=True).success
    wait_until(lambda: sim_value('interlocked') == 'true', 'latched by STALE data', TIMEOUT,
               monitor.assert_alive)
    assert probe.call(SetBool, '/blade_sim/pause', SetBool.Request(data=False),
                      idempotent=True).success

    # -- SIGKILL the monitor: the sim runs on, and keeps the latch
    monitor.proc.kill()
    monitor.proc.wait(timeout=30)
    t_kill = clock_s(probe)
    wait_until(lambda: clock_s(probe) >= t_kill + 1.0, '1 s of sim time without the monitor',
               TIMEOUT, sim2.assert_alive)
    # Its liveliness lapsed after interlock_lease (1 s; its participant lives on in DDS
    # for 20 s): the sim latched on the loss as well as on the monitor's own latch.
    # Bounded well inside those 20 s, so that it is the lease that is seen lapsing.
    wait_until(lambda: sim_value('monitor_lost_latch') == 'true' and sim_value('monitor_lost')
               == 'true', 'the sim latched on the lost monitor', 8.0, sim2.assert_alive)
    # -- a restarted monitor takes over the latch the sim still obeys (the
    # sim's ~/interlocked), and releases it on its ~/reset; a late joiner is
    # served the current ~/safe
    diag_mark = len(probe.statuses(FORECAST))
    monitor2 = processes.start(NodeProcess('monitor_node', ['--ros-args'],
                                           tmp_path / 'monitor2.log'))
    wait_until(lambda: len(probe.statuses(FORECAST)) > diag_mark
               and probe.last_status(FORECAST)[2]['interlock_latched'] == 'true',
               'the restarted monitor reports the latch it took over', STARTUP_TIMEOUT,
               monitor2.assert_alive)
    forecast_level, forecast_message, _ = probe.last_status(FORECAST)
    assert forecast_level == ERROR and "previous monitor's latch" in forecast_message
    wait_until(lambda: probe.last_status(FRESHNESS)[0] == OK, 'fresh data', TIMEOUT,
               monitor2.assert_alive)
    time.sleep(1.5)  # the sim's 1 Hz diagnostics, and time for a wrong ~/safe true
    assert safe[-1] is False  # latched: not safe, although the data is fresh and inside
    # (The graph may still list the killed monitor's publisher: its lease has not run out.)
    assert sim_value('interlocked') == 'true' and int(sim_value('interlock_publishers')) >= 1
    assert probe.call(Trigger, '/blade_monitor/reset', Trigger.Request(),
                      idempotent=True).success
    wait_until(lambda: sim_value('interlocked') == 'false' and safe[-1] is True,
               "the sim released by the new monitor's ~/reset, and ~/safe true", TIMEOUT,
               monitor2.assert_alive)
    assert probe.last_status(FORECAST)[2]['interlock_latched'] == 'false'
    assert (sim_value('monitor_lost'), sim_value('monitor_lost_latch')) == ('false', 'false')
    late: list[bool] = []
    probe.node.create_subscription(Bool, '/blade_monitor/safe',
                                   lambda m: late.append(m.data), latched_qos)
    wait_until(lambda: late, 'the late joiner served', TIMEOUT, monitor2.assert_alive)
    assert late == [True]
    conftest.assert_loopback_only([sim2.pid, monitor2.pid])
