"""The safety monitor node `blade_monitor` over real rclpy.

The monitor and the simulator each run in a process of their own, started as
`ros2 run` would (`python -m blade_osc.<module> --ros-args ...`). A probe node
in this process collects /diagnostics, ~/safe and joint_states, publishes
commands, calls services and sets parameters; it is spun from the test thread
while a wait polls its predicate against a deadline (no fixed sleeps).

The sim runs transient IV (omega rising, the bead reaches the end stop at
t = 1.1254 s) at real_time_factor 0.5, so that 1 s of sim time is 2 s of wall
time: long enough for the timing to mean something on a loaded machine, short
enough for the whole file to take ~20 s. DDS stays on loopback: conftest has
set the environment before this module imports rclpy (checked below), the
child processes inherit it, and assert_loopback_only checks their sockets.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import conftest

# The hard rule: nothing in this process may start DDS without the loopback set-up.
assert os.environ.get('FASTRTPS_DEFAULT_PROFILES_FILE') == str(conftest.LOOPBACK_PROFILE)
assert os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') == 'SYSTEM_DEFAULT'

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rcl_interfaces.srv import DescribeParameters, SetParameters  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.signals import SignalHandlerOptions  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Bool, Float64, UInt32  # noqa: E402
from std_srvs.srv import SetBool, Trigger  # noqa: E402

from blade_osc.safety import ERROR, OK, STALE, STATUS_NAMES, WARN  # noqa: E402
from ros_processes import call_service  # noqa: E402

REPO = conftest.REPO
RIG_YAML = 'config/rig.yaml'
SCENARIO_YAML = 'config/scenarios/transient_iv.yaml'
POSITION, REACTION, FRESHNESS, FORECAST = STATUS_NAMES
REAL_TIME_FACTOR = 0.5
MAX_BRAKE_TORQUE = 10.0  # N*m, config/rig.yaml
SHAFT_INERTIA = 1.0  # kg*m^2
STALE_TIMEOUT = 0.5  # s
STARTUP_TIMEOUT = 60.0  # s: importing rclpy and scipy on a loaded machine
TIMEOUT = 15.0  # s: any other wait
SAFE_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def level_of(value) -> int:
    return value if isinstance(value, int) else ord(value)  # byte fields come as bytes


def stamp_s(stamp) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


# --------------------------------------------------------------------------
# Processes

class Process:
    """A node in a child process; output goes to a file, shown when a test fails."""

    def __init__(self, tmp_path: Path, name: str, module: str, *ros_args: str):
        self.log_path = tmp_path / f'{name}.log'
        self.name = name
        with open(self.log_path, 'wb') as log:
            self.popen = subprocess.Popen([sys.executable, '-m', module, '--ros-args', *ros_args],
                                          cwd=REPO, stdin=subprocess.DEVNULL, stdout=log,
                                          stderr=subprocess.STDOUT)

    @property
    def pid(self) -> int:
        return self.popen.pid

    def log(self) -> str:
        return f'--- {self.name} ---\n' + self.log_path.read_text(errors='replace')[-4000:]

    def stop(self, timeout: float = 10.0) -> int:
        """SIGINT, then SIGKILL if it does not exit in time; the exit code."""
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGINT)
            try:
                self.popen.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(timeout=timeout)
        return self.popen.returncode


def start_monitor(tmp_path, *extra) -> Process:
    return Process(tmp_path, 'monitor', 'blade_osc.monitor_node', '--params-file', RIG_YAML,
                   '--params-file', SCENARIO_YAML, *extra)


def start_sim(tmp_path) -> Process:
    # Paused, so that the run starts once everybody is connected; no duration
    # (the scenario's 10 s), as the sim's pause at `duration` would go STALE.
    return Process(tmp_path, 'sim', 'blade_osc.sim_node', '--params-file', RIG_YAML,
                   '--params-file', SCENARIO_YAML, '-p', f'real_time_factor:={REAL_TIME_FACTOR}',
                   '-p', 'start_paused:=true', '-p', 'duration:=0.0')


# --------------------------------------------------------------------------
# The probe

class Probe:
    def __init__(self):
        self.context = Context()
        # No signal handlers: Ctrl-C must still reach pytest.
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('blade_monitor_test_probe', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.monitor_diags = []  # (recv, {status name: (level, message, values)})
        self.sim_values = {}  # the sim's last diagnostics values
        self.sim_status = (None, '')  # and its level and message
        self.safe = []  # (recv, bool)
        self.joints = []  # (recv, sim time, omega, x, shaft torque J_z*omega_dot)
        self.clients = {}  # service name -> client
        deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, deep)
        self.node.create_subscription(JointState, '/joint_states', self._on_joint, deep)
        self.omega_pub = self.node.create_publisher(Float64, '/omega_cmd', 10)
        self.subscribe_safe(self.safe)

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=5)
        self.node.destroy_node()
        self.context.try_shutdown()

    def subscribe_safe(self, into: list):
        return self.node.create_subscription(
            Bool, '/blade_monitor/safe', lambda msg: into.append((time.monotonic(), msg.data)),
            SAFE_QOS)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        statuses = {}
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            if status.name == 'blade_sim: simulator':
                self.sim_values = values
                self.sim_status = (level_of(status.level), status.message)
            elif status.name.startswith('blade_monitor'):
                assert status.hardware_id == 'blade_rig', status
                statuses[status.name] = (level_of(status.level), status.message, values)
        if statuses:
            assert sorted(statuses) == sorted(STATUS_NAMES), statuses
            self.monitor_diags.append((time.monotonic(), statuses))

    def _on_joint(self, msg: JointState) -> None:
        self.joints.append((time.monotonic(), stamp_s(msg.header.stamp), msg.velocity[0],
                            msg.position[1], msg.effort[0]))

    # -- waiting -----------------------------------------------------------
    def wait_for(self, predicate, what: str, timeout: float = TIMEOUT, processes=()):
        """Spin until predicate() is truthy; return its value."""
        deadline = time.monotonic() + timeout
        while True:
            value = predicate()
            if value:
                return value
            for process in processes:
                assert process.popen.poll() is None, f'{process.name} exited\n{process.log()}'
            if time.monotonic() > deadline:
                logs = '\n'.join(process.log() for process in processes)
                raise AssertionError(f'timed out after {timeout:g} s waiting for {what}\n{logs}')
            self.executor.spin_once(timeout_sec=0.02)

    def call(self, srv_type, name: str, request, processes=(), idempotent: bool = False):
        # One client per service, kept. Only `idempotent` requests are resent
        # when their reply is lost (call_service).
        client = self.clients.get(name)
        if client is None:
            client = self.clients[name] = self.node.create_client(srv_type, name)
        self.wait_for(client.service_is_ready, f'service {name}', STARTUP_TIMEOUT, processes)
        return call_service(client, request, TIMEOUT, idempotent, spin=lambda future, seconds:
                            self.executor.spin_until_future_complete(future, seconds))

    def pause_sim(self, paused: bool, processes=()) -> None:
        assert self.call(SetBool, '/blade_sim/pause', SetBool.Request(data=paused), processes,
                         idempotent=True).success

    def set_parameter(self, name: str, value, processes=(), node: str = 'blade_monitor'):
        request = SetParameters.Request(parameters=[Parameter(name, value=value)
                                                    .to_parameter_msg()])
        return self.call(SetParameters, f'/{node}/set_parameters', request,
                         processes, idempotent=True).results[0]

    # -- reading -------------------------------------------------------------
    def last(self, name: str):
        """(level, message, values) of the monitor's last status `name`."""
        return self.monitor_diags[-1][1][name] if self.monitor_diags else (None, '', {})

    def timeline(self) -> str:
        """The monitor's diagnostics as received, one line each, for a failure report."""
        return '\n'.join(f'{at:.3f} ' + ' | '.join(f'{level} {message}' for level, message, _
                                                   in statuses.values())
                         for at, statuses in self.monitor_diags)

    def diags_since(self, recv: float):
        return [(at, statuses) for at, statuses in self.monitor_diags if at >= recv]


@pytest.fixture
def probe():
    probe = Probe()
    try:
        yield probe
    finally:
        probe.close()


def assert_alone_on_the_domain(probe, nodes=('blade_monitor', 'blade_sim')) -> None:
    """Fail clearly if nodes of another test session share our ROS_DOMAIN_ID
    (conftest picks one of 100 at random): their sim's samples and service
    calls (a service request reaches every server of that name) would
    otherwise show up here as baffling timing failures."""
    expected = {*nodes, probe.node.get_name()}

    def names():
        return sorted(name for name, _ in probe.node.get_node_names_and_namespaces())
    # Node names are discovered a little after the topics: wait for ours first.
    probe.wait_for(lambda: expected <= set(names()), f'nodes {sorted(expected)} in the graph')
    sims = 1 if 'blade_sim' in nodes else 0
    assert names() == sorted(expected) and probe.node.count_publishers('/joint_states') == sims, (
        f'ROS_DOMAIN_ID {os.environ["ROS_DOMAIN_ID"]} is shared with other nodes: {names()}; '
        'rerun (a new session picks another domain)')


def first(items, predicate):
    return next((item for item in items if predicate(item)), None)


def since_reset(joints):
    """The samples after the last time sim time went back (a ~/reset of the sim)."""
    start = max((i for i in range(1, len(joints)) if joints[i][1] < joints[i - 1][1]), default=None)
    return [] if start is None else joints[start:]


# --------------------------------------------------------------------------

def test_transient_iv_trips_brakes_resets_and_goes_stale(probe, tmp_path):
    monitor, sim = start_monitor(tmp_path), start_sim(tmp_path)
    both = (monitor, sim)
    try:
        # -- everybody connected while the sim is paused at t = 0
        probe.wait_for(lambda: probe.monitor_diags and probe.safe, "the monitor's diagnostics "
                       'and ~/safe', STARTUP_TIMEOUT, both)
        assert probe.safe[-1][1] is False  # no data yet: not safe, but nothing latched
        assert probe.last(FRESHNESS)[:2] == (STALE, 'no data yet')
        assert probe.last(FORECAST)[2]['interlock_latched'] == 'false'
        # The sim's writers have matched the readers (its diagnostics count
        # them; the graph can run ahead): the monitor gets the run from t = 0.
        probe.wait_for(lambda: (probe.node.count_publishers('/joint_states') >= 1
                                and probe.node.count_subscribers('/joint_states') >= 2
                                and probe.node.count_subscribers('/brake_torque') >= 2
                                and probe.sim_values.get('subscribers_joint_states') == '2'
                                and probe.sim_values.get('subscribers_reaction_wrench') == '1'),
                       'sim and monitor connected', STARTUP_TIMEOUT, both)
        sockets = conftest.assert_loopback_only([monitor.pid, sim.pid])
        assert {s.pid for s in sockets} >= {monitor.pid, sim.pid}, sockets
        assert_alone_on_the_domain(probe)

        # -- run: OK, then WARN, then ERROR, and the interlock latches
        probe.pause_sim(False, both)
        run_start = time.monotonic()
        probe.wait_for(lambda: probe.last(POSITION)[0] == ERROR, 'position ERROR', TIMEOUT, both)
        run = probe.diags_since(run_start)
        # STALE: a 1 Hz publication may fall before the first sample arrives.
        levels = [statuses[POSITION][0] for _, statuses in run if statuses[POSITION][0] != STALE]
        changes = [level for i, level in enumerate(levels) if i == 0 or level != levels[i - 1]]
        assert changes[:3] == [OK, WARN, ERROR], changes
        probe.wait_for(lambda: probe.safe[-1][1] is False and probe.sim_values.get('t_end_stop'),
                       'not safe, and the sim reporting its end-stop time', TIMEOUT, both)
        t_cross = float(probe.sim_values['t_end_stop'])
        assert t_cross == pytest.approx(1.1254, abs=1e-3)
        interlock = probe.last(FORECAST)
        assert interlock[0] == ERROR and interlock[2]['interlock_latched'] == 'true', interlock
        # The sample on the stop and the impact count come together (two topics).
        assert interlock[2]['latch_reason'].startswith(('bead position ERROR', 'end stop hit')), \
            interlock

        # -- the forecast warned first, early and accurately
        position_warn_at = first(run, lambda d: d[1][POSITION][0] >= WARN)[0]
        warned = first(run, lambda d: d[1][FORECAST][0] == WARN)
        assert warned is not None and warned[0] < position_warn_at, 'no forecast before WARN'
        forecasts = [statuses[FORECAST][2] for at, statuses in run
                     if at < position_warn_at and statuses[FORECAST][0] == WARN]
        for values in forecasts:
            assert float(values['predicted_limit_sim_time']) == pytest.approx(t_cross, abs=1e-3)
            assert values['predicted_limit'] == 'position'
        earliest = float(forecasts[0]['forecast_from_sim_time'])
        print(f'forecast: first warning from the state at t = {earliest:.3f} s, '
              f'predicted {forecasts[0]["predicted_limit_sim_time"]} s, crossing {t_cross:.6f} s')
        assert t_cross - earliest > 0.5, 'the forecast warned too late to be of use'

        # -- the sim's shaft falls under the maximum brake
        def braking():
            return [j for j in probe.joints if j[1] > t_cross and j[2] > 0.0
                    and j[4] == pytest.approx(-MAX_BRAKE_TORQUE, rel=1e-9)]
        probe.wait_for(lambda: len(braking()) >= 3, 'braking joint_states', TIMEOUT, both)
        (_, t1, omega1, _, _), *_, (_, t2, omega2, _, _) = braking()
        assert (omega2 - omega1) / (t2 - t1) == pytest.approx(-MAX_BRAKE_TORQUE / SHAFT_INERTIA,
                                                              rel=1e-6)
        latency = braking()[0][1] - t_cross
        print(f'brake: first braking sample {latency * 1e3:.0f} ms of sim time after the crossing')
        assert latency < 0.25, 'the brake came late'
        probe.wait_for(lambda: probe.joints[-1][2] == 0.0, 'the shaft stopped', TIMEOUT, both)

        # -- while latched: a controller cannot spin the shaft up, nor switch the interlock off
        result = probe.set_parameter('interlock', 'none', both)
        assert not result.successful and '~/reset' in result.reason, result
        # The sim obeys the monitor's ~/interlock itself: it refuses the command (counted),
        # so the shaft never moves, not even for the samples before the monitor re-brakes.
        probe.wait_for(lambda: probe.sim_values.get('interlocked') == 'true',
                       "the sim's diagnostics: interlocked", TIMEOUT, both)
        refused = int(probe.sim_values['interlock_refused'])
        command_sent = time.monotonic()
        probe.omega_pub.publish(Float64(data=8.0))
        probe.wait_for(lambda: int(probe.sim_values['interlock_refused']) == refused + 1,
                       'the sim refusing omega_cmd under the interlock', TIMEOUT, both)
        probe.wait_for(lambda: probe.joints[-1][0] > command_sent + 1.0, '1 s of joint_states',
                       TIMEOUT, both)
        after = [j for j in probe.joints if j[0] > command_sent]
        assert {j[2] for j in after} == {0.0}, 'omega_cmd overrode the interlock'
        assert probe.sim_values['mode'] == 'interlock', probe.sim_values
        # Nor weaken the brake it holds, on either node.
        result = probe.set_parameter('max_brake_torque', 1.0, both)
        assert not result.successful and '~/reset' in result.reason, result
        result = probe.set_parameter('max_brake_torque', 1.0, both, node='blade_sim')
        assert not result.successful and 'the interlock holds' in result.reason, result

        # -- ~/reset while the bead sits on the end stop: re-latched at once. The
        # first call to this server: resent if its reply is lost (call_service),
        # which re-latches again (one more trip) and answers the same.
        response = probe.call(Trigger, '/blade_monitor/reset', Trigger.Request(), both,
                              idempotent=True)
        assert not response.success and response.message.startswith('re-latched at once'), \
            response
        assert 'bead position ERROR' in response.message

        # -- reset the sim: the bead is back inside, still braked; then ~/reset releases
        # Resent if the reply is lost: a second reset (RESEND_AFTER later) puts the
        # same initial state back, and what follows reads the samples after the last.
        assert probe.call(Trigger, '/blade_sim/reset', Trigger.Request(), both,
                          idempotent=True).success
        probe.wait_for(lambda: [j for j in since_reset(probe.joints) if j[2] == 0.0],
                       'the shaft braked to rest after the sim reset', TIMEOUT, both)
        probe.wait_for(lambda: probe.last(POSITION)[0] == OK and probe.last(FORECAST)[2].get(
            'predicted_limit') == '', 'position OK and no limit forecast', TIMEOUT, both)
        assert max(abs(j[3]) for j in since_reset(probe.joints)) < 0.9
        response = probe.call(Trigger, '/blade_monitor/reset', Trigger.Request(), both)
        assert response.success and response.message == 'interlock released', response
        probe.wait_for(lambda: probe.safe[-1][1] is True, '~/safe true', TIMEOUT, both)

        # -- ~/safe is transient local: a late subscriber gets the current value
        late = []
        probe.subscribe_safe(late)
        probe.wait_for(lambda: late, 'the late subscriber served', TIMEOUT, both)
        assert late == [(late[0][0], True)]

        # -- the sim dies: STALE within 2 stale_timeouts, and the interlock latches
        sockets = conftest.assert_loopback_only([monitor.pid, sim.pid])
        assert {s.pid for s in sockets} >= {monitor.pid, sim.pid}, sockets
        sim.popen.kill()
        killed = time.monotonic()
        probe.wait_for(lambda: probe.last(FRESHNESS)[0] == STALE, 'STALE', TIMEOUT, (monitor,))
        stale_after = probe.diags_since(killed)
        delay = first(stale_after, lambda d: d[1][FRESHNESS][0] == STALE)[0] - killed
        print(f'stale: reported {delay * 1e3:.0f} ms after SIGKILL of the sim')
        assert delay < 2 * STALE_TIMEOUT
        probe.wait_for(lambda: probe.last(FORECAST)[2]['interlock_latched'] == 'true'
                       and probe.safe[-1][1] is False, 'latched and not safe', TIMEOUT, (monitor,))
        assert 'data STALE' in probe.last(FORECAST)[2]['latch_reason']
        assert monitor.stop() == 0, monitor.log()  # a clean exit on SIGINT
        # Paired with a sim the whole run: no "nobody subscribes" warning
        # (test_a_monitor_nobody_listens_to_says_so is the other side).
        assert 'nobody subscribes' not in monitor.log_path.read_text(errors='replace')
    finally:
        for process in both:
            process.stop()
        # Shown by pytest only if the test failed.
        print('\n'.join(process.log() for process in both))
        print(probe.timeline())


def test_a_bounce_on_the_end_stop_trips_the_interlock(probe, tmp_path):
    """end_stop bounce, transient I thrown at 3 m/s: the bead hits +L at
    ~0.43 s and leaves it within the step, so no sample shows |x| >= L (and
    R_y stays under a 100 N limit): the sim's ~/end_stop_hits trips it."""
    thrown = ('-p', 'v0:=3.0')
    monitor = Process(tmp_path, 'monitor', 'blade_osc.monitor_node', '--params-file', RIG_YAML,
                      *thrown, '-p', 'ry_limit:=100.0')
    sim = Process(tmp_path, 'sim', 'blade_osc.sim_node', '--params-file', RIG_YAML, *thrown,
                  '-p', 'end_stop:=bounce', '-p', 'start_paused:=true')
    both = (monitor, sim)
    hits = []
    probe.node.create_subscription(UInt32, '/blade_sim/end_stop_hits',
                                   lambda msg: hits.append(msg.data), SAFE_QOS)
    try:
        # The monitor has heard the count 0 (its baseline): heard first after
        # the impact, a 1 would be the baseline and trip nothing.
        probe.wait_for(lambda: hits == [0] and probe.node.count_subscribers(
            '/blade_sim/end_stop_hits') >= 2 and probe.last(POSITION)[2].get('end_stop_hits')
            == '0', 'the sim and the monitor on ~/end_stop_hits', STARTUP_TIMEOUT, both)
        probe.pause_sim(False, both)
        probe.wait_for(lambda: probe.last(FORECAST)[2].get('interlock_latched') == 'true',
                       'the interlock latched', TIMEOUT, both)
        reason = probe.last(FORECAST)[2]['latch_reason']
        assert reason.startswith('end stop hit'), reason
        probe.wait_for(lambda: hits[-1] >= 1, 'the impact on ~/end_stop_hits', TIMEOUT, both)
        until = probe.joints[-1][1]
        assert max(abs(x) for _, t, _, x, _ in probe.joints if t <= until) < 1.0
        assert probe.last(REACTION)[0] != ERROR
    finally:
        monitor.stop()
        sim.stop()


def unpause_once_matched(probe, processes) -> None:
    """Unpause the paused sim once its joint_states writer has matched the
    monitor's reader and this probe's (the sim's diagnostics count them)."""
    probe.wait_for(lambda: probe.node.count_subscribers('/joint_states') >= 2
                   and probe.sim_values.get('subscribers_joint_states') == '2',
                   'the monitor and the probe on joint_states', STARTUP_TIMEOUT, processes)
    probe.pause_sim(False, processes)


def wait_for_monitor_at(probe, sim_time: float, processes) -> dict:
    """Wait until the monitor's freshness status reports `sim_time`, the last
    sample the probe got: the monitor has taken every sample up to it. Its values."""
    def values():
        values = probe.last(FRESHNESS)[2]
        return values if float(values.get('sim_time') or 'nan') >= sim_time - 1e-6 else None
    return probe.wait_for(values, f'the monitor to report sim time {sim_time:.6f} s', TIMEOUT,
                          processes)


def test_samples_the_monitor_never_got_are_counted_and_warn(probe, tmp_path):
    """The sim drops a seeded quarter of its samples (fault_drop_fraction): the
    monitor counts exactly the stamps missing between those it received, the
    ones the probe sees missing too, and its freshness status says so (WARN)."""
    drop = ('-p', 'fault_drop_fraction:=0.25', '-p', 'fault_seed:=5')
    monitor = Process(tmp_path, 'monitor', 'blade_osc.monitor_node', '--params-file', RIG_YAML)
    sim = Process(tmp_path, 'sim', 'blade_osc.sim_node', '--params-file', RIG_YAML, *drop,
                  '-p', 'start_paused:=true')
    both = (monitor, sim)
    try:
        unpause_once_matched(probe, both)
        probe.wait_for(lambda: probe.joints and probe.joints[-1][1] >= 1.0, '1 s of sim time',
                       TIMEOUT, both)
        probe.pause_sim(True, both)
        time.sleep(0.3)  # the samples in flight
        periods = [round(t * 100) for _, t, *_ in probe.joints]  # publish_rate 100 Hz
        assert periods == sorted(set(periods)), 'the probe missed or reordered samples'
        missing = periods[-1] - periods[0] + 1 - len(periods)
        assert 10 <= missing <= 50, missing  # a quarter of ~100, seeded
        freshness = wait_for_monitor_at(probe, probe.joints[-1][1], both)
        assert freshness['missed_samples'] == str(missing), (missing, freshness)
        warned = [statuses[FRESHNESS] for _, statuses in probe.monitor_diags
                  if statuses[FRESHNESS][0] == WARN]
        assert warned and all('samples missed' in message for _, message, _ in warned), \
            probe.timeline()
        # The monitor exits: the sim, whose interlock it was, says it has none (WARN,
        # as the fault injection is already), at once when DDS hears of the exit, else
        # when the monitor's participant lease (Fast DDS's 20 s) runs out (seen once).
        assert 'monitor gone' not in probe.sim_status[1], probe.sim_status
        assert monitor.stop() == 0
        level, message = probe.wait_for(
            lambda: 'monitor gone' in probe.sim_status[1] and probe.sim_status,
            'the sim to report the monitor gone', 30.0, (sim,))
        assert level == WARN, message
    finally:
        monitor.stop()
        sim.stop()


def test_samples_queued_while_the_monitor_is_stalled_are_all_checked(probe, tmp_path):
    """SIGSTOP the monitor for 0.5 s, 50 samples at publish_rate 100 Hz: once
    SIGCONT it takes them all from its reader's history (depth 1000) and
    counts none missed. With depth 10 it lost the oldest ~40 (39 seen) and counted them
    missed, as in a full test run where the OS stalled it. stale_timeout 5 s
    and the lease's 1 s: the stall latches nothing."""
    monitor = Process(tmp_path, 'monitor', 'blade_osc.monitor_node', '--params-file', RIG_YAML,
                      '-p', 'stale_timeout:=5.0')
    sim = Process(tmp_path, 'sim', 'blade_osc.sim_node', '--params-file', RIG_YAML,
                  '-p', 'start_paused:=true')
    both = (monitor, sim)
    stopped = False
    try:
        unpause_once_matched(probe, both)
        probe.wait_for(lambda: probe.joints and probe.joints[-1][1] >= 0.3, '0.3 s of sim time',
                       TIMEOUT, both)
        os.kill(monitor.pid, signal.SIGSTOP)
        stopped, stopped_at = True, probe.joints[-1][1]
        time.sleep(0.5)
        os.kill(monitor.pid, signal.SIGCONT)
        stopped = False
        probe.wait_for(lambda: probe.joints[-1][1] >= stopped_at + 0.8, '0.8 s more',
                       TIMEOUT, both)
        probe.pause_sim(True, both)
        time.sleep(0.3)  # the samples in flight
        periods = [round(t * 100) for _, t, *_ in probe.joints]  # publish_rate 100 Hz
        assert periods == list(range(periods[0], periods[-1] + 1)), 'the probe missed samples'
        freshness = wait_for_monitor_at(probe, probe.joints[-1][1], both)
        assert freshness['missed_samples'] == '0', freshness
        assert probe.last(FORECAST)[2]['interlock_latched'] == 'false', probe.timeline()
        assert probe.sim_values['interlocked'] == 'false', probe.sim_values
    finally:
        if stopped:
            os.kill(monitor.pid, signal.SIGCONT)
        monitor.stop()
        sim.stop()


def test_a_hung_monitor_latches_the_sims_interlock(probe, tmp_path):
    """SIGSTOP the monitor: a hang that keeps its DDS participant and its lease
    alive (the Fast DDS threads would go on asserting an automatic
    liveliness). Its ~/interlock's manual liveliness lapses after
    interlock_lease (1 s, config/rig.yaml), and the sim latches its own
    interlock: it brakes with max_brake_torque and refuses an omega command.
    SIGCONT: the monitor is back, the latch holds, the monitor holds it too
    (it has been reset before, so the sim's report is no previous monitor's:
    it takes it over past the echo window; stale_timeout 5 s, so that the
    hang does not make it latch on STALE data instead), and its ~/reset
    releases it. Before the hang, a live monitor trips nothing for longer
    than the lease."""
    monitor = Process(tmp_path, 'monitor', 'blade_osc.monitor_node', '--params-file', RIG_YAML,
                      '-p', 'stale_timeout:=5.0')
    sim = Process(tmp_path, 'sim', 'blade_osc.sim_node', '--params-file', RIG_YAML)
    both = (monitor, sim)
    stopped = False
    try:
        probe.wait_for(lambda: probe.safe and probe.safe[-1][1] is True, '~/safe true',
                       STARTUP_TIMEOUT, both)
        alive_since = time.monotonic()
        # 2.5 leases and the sim's 1 Hz diagnostics: a live monitor latches nothing (a
        # loss's latch would still show, as only a ~/reset releases it).
        probe.wait_for(lambda: time.monotonic() - alive_since >= 2.5 and probe.sim_values,
                       "2.5 s, and the sim's diagnostics", TIMEOUT, both)
        values = probe.sim_values
        assert (values['interlocked'], values['monitor_lost'], values['monitor_lost_latch']) \
            == ('false', 'false', 'false'), values
        assert probe.safe[-1][1] is True
        conftest.assert_loopback_only([sim.pid, monitor.pid])
        # Reset once (nothing latched): from now on a latch the sim reports may be an
        # echo of this monitor's own, the harder case for taking it over.
        assert probe.call(Trigger, '/blade_monitor/reset', Trigger.Request(), both,
                          idempotent=True).success

        # (Before the hang: the omega command below must reach the sim.)
        probe.wait_for(lambda: probe.omega_pub.get_subscription_count() >= 2,
                       "the probe's omega_cmd matched to the sim and the monitor", TIMEOUT, both)
        os.kill(monitor.pid, signal.SIGSTOP)
        stopped, hung_at = True, time.monotonic()
        probe.wait_for(lambda: probe.sim_values.get('monitor_lost_latch') == 'true',
                       'the sim to latch on the hung monitor', TIMEOUT, both)
        delay = time.monotonic() - hung_at
        values = probe.sim_values
        assert values['interlocked'] == 'true' and values['mode'] == 'interlock', values
        assert float(values['command']) == MAX_BRAKE_TORQUE
        assert probe.sim_status[0] == WARN and 'monitor gone' in probe.sim_status[1]
        # The lease runs from the last assertion, at most a tick (0.1 s) before the stop;
        # the upper bound leaves 2 s for a loaded machine.
        assert 0.85 <= delay <= 3.0, delay
        print(f'\nhung monitor: the sim latched {delay * 1e3:.0f} ms after SIGSTOP '
              '(interlock_lease 1 s)')
        probe.wait_for(lambda: any(j[4] == pytest.approx(-MAX_BRAKE_TORQUE, rel=1e-9)
                                   for j in probe.joints[-5:]), 'the brake in the state',
                       TIMEOUT, (sim,))
        refused = int(probe.sim_values['interlock_refused'])
        probe.omega_pub.publish(Float64(data=5.0))
        probe.wait_for(lambda: int(probe.sim_values['interlock_refused']) == refused + 1,
                       'the omega command refused', TIMEOUT, (sim,))

        os.kill(monitor.pid, signal.SIGCONT)
        stopped = False
        probe.wait_for(lambda: probe.sim_values.get('monitor_lost') == 'false',
                       'the monitor back', TIMEOUT, both)
        back = time.monotonic()
        probe.wait_for(lambda: time.monotonic() - back >= 1.5, '1.5 s', TIMEOUT, both)
        assert probe.sim_values['interlocked'] == 'true', probe.sim_values  # latched: no release
        probe.wait_for(lambda: probe.last(FORECAST)[2].get('interlock_latched') == 'true',
                       'the monitor to hold the latch', TIMEOUT, both)
        assert 'does not hold' in probe.last(FORECAST)[1], probe.timeline()
        assert probe.safe[-1][1] is False, probe.timeline()
        # (Resent if unanswered: a second reset answers 'was not latched', success too.)
        response = probe.call(Trigger, '/blade_monitor/reset', Trigger.Request(), both,
                              idempotent=True)
        assert response.success, response.message
        probe.wait_for(lambda: probe.sim_values.get('interlocked') == 'false',
                       "the sim released by the monitor's ~/reset", TIMEOUT, both)
        assert probe.sim_values['monitor_lost_latch'] == 'false'
        probe.wait_for(lambda: probe.safe[-1][1] is True, '~/safe true again', TIMEOUT, both)
    finally:
        if stopped:
            os.kill(monitor.pid, signal.SIGCONT)
        monitor.stop()
        sim.stop()


def test_a_monitor_without_the_lease_is_flagged_by_the_sim(probe, tmp_path):
    """A monitor that offers no liveliness lease (interlock_lease 0) to a sim
    that asks for one is an incompatible QoS: DDS never matches them, so the
    sim would never hear its latch. The sim says so (WARN, naming the policy)
    and latches its interlock, as for a monitor lost."""
    monitor = Process(tmp_path, 'monitor', 'blade_osc.monitor_node', '--params-file', RIG_YAML,
                      '-p', 'interlock_lease:=0.0')
    sim = Process(tmp_path, 'sim', 'blade_osc.sim_node', '--params-file', RIG_YAML,
                  '-p', 'start_paused:=true')
    both = (monitor, sim)
    try:
        level, message = probe.wait_for(
            lambda: 'incompatible' in probe.sim_status[1] and probe.sim_status,
            'the sim to flag the monitor', STARTUP_TIMEOUT, both)
        assert level == WARN and 'LIVELINESS' in message, message
        # Never heard, so never lost; but a monitor it cannot hear latches it.
        values = probe.sim_values
        assert (values['monitor_lost'], values['monitor_lost_latch'], values['interlocked'],
                values['mode']) == ('false', 'true', 'true', 'interlock'), values
    finally:
        monitor.stop()
        sim.stop()


def test_a_new_sims_end_stop_count_is_compared_with_0_once_the_old_writer_is_gone(
        probe, tmp_path):
    """The probe plays two sims' ~/end_stop_hits: the first count heard (3) is
    the baseline; its writer destroyed, the monitor counts from 0, so a new
    writer's 3 (impacts the new sim made before it was heard) trips."""
    monitor = start_monitor(tmp_path)
    try:
        def hits():
            return probe.last(POSITION)[2].get('end_stop_hits')
        first = probe.node.create_publisher(UInt32, '/blade_sim/end_stop_hits', SAFE_QOS)
        first.publish(UInt32(data=3))
        probe.wait_for(lambda: hits() == '3', 'the baseline 3', STARTUP_TIMEOUT, (monitor,))
        assert probe.last(FORECAST)[2]['interlock_latched'] == 'false'
        probe.node.destroy_publisher(first)
        probe.wait_for(lambda: hits() == '0', 'the count from 0', TIMEOUT, (monitor,))
        second = probe.node.create_publisher(UInt32, '/blade_sim/end_stop_hits', SAFE_QOS)
        second.publish(UInt32(data=3))
        level, message, values = probe.wait_for(
            lambda: probe.last(FORECAST)[2].get('interlock_latched') == 'true'
            and probe.last(FORECAST), 'the trip', TIMEOUT, (monitor,))
        assert 'end stop hit' in message and '3 impact(s)' in message, message
    finally:
        monitor.stop()


def test_a_dead_sims_latch_report_is_not_taken_over(probe, tmp_path):
    """A monitor in interlock none keeps the sim's ~/interlocked report and
    takes the latch over when interlock turns brake, but only while a sim
    still publishes it: the reader keeps the last report of a sim that is
    gone (transient local), and that is no latch anybody holds. A stand-in
    publisher plays the sim."""
    monitor = start_monitor(tmp_path, '-p', 'interlock:=none')
    processes = (monitor,)

    def forecast(key):
        return probe.last(FORECAST)[2].get(key)
    try:
        dead = probe.node.create_publisher(Bool, '/blade_sim/interlocked', SAFE_QOS)
        dead.publish(Bool(data=True))
        probe.wait_for(lambda: forecast('rig_interlocked') == 'true',
                       "the monitor holding the stand-in's report", STARTUP_TIMEOUT, processes)
        # In interlock none it commands no interlock: its ~/reset is refused and
        # publishes nothing. It used to answer "nothing to release" and publish a
        # false on ~/interlock, which released the sim's latch unchecked.
        commanded = []
        listener = probe.node.create_subscription(
            Bool, '/blade_monitor/interlock', lambda msg: commanded.append(msg.data), SAFE_QOS)
        probe.wait_for(lambda: probe.node.count_publishers('/blade_monitor/interlock') >= 1,
                       "the monitor's ~/interlock writer", TIMEOUT, processes)
        response = probe.call(Trigger, '/blade_monitor/reset', Trigger.Request(), processes)
        assert not response.success and 'interlock is none' in response.message, response
        deadline = time.monotonic() + 1.0  # a publish would arrive within DDS latency
        while time.monotonic() < deadline:
            probe.executor.spin_once(timeout_sec=0.05)
        assert commanded == [], commanded
        probe.node.destroy_subscription(listener)
        probe.node.destroy_publisher(dead)
        probe.wait_for(lambda: forecast('rig_interlocked') == '',
                       'the report forgotten with its publisher', TIMEOUT, processes)
        changed = time.monotonic()
        assert probe.set_parameter('interlock', 'brake', processes).successful
        probe.wait_for(lambda: [d for at, d in probe.diags_since(changed)
                                if d[FORECAST][2]['interlock'] == 'brake'],
                       'diagnostics in interlock brake', TIMEOUT, processes)
        assert forecast('interlock_latched') == 'false', probe.timeline()

        # The control: a live sim's report is taken over (active, in brake).
        live = probe.node.create_publisher(Bool, '/blade_sim/interlocked', SAFE_QOS)
        live.publish(Bool(data=True))
        probe.wait_for(lambda: forecast('interlock_latched') == 'true',
                       "the live report's latch taken over", TIMEOUT, processes)
        assert 'previous monitor' in forecast('latch_reason')
    finally:
        monitor.stop()


class StandInRig:
    """joint_states and reaction_wrench at 20 Hz from the probe, in place of a
    sim (the bead at x = 0.1 m, at rest, omega 3 rad/s: nothing to trip on)."""

    def __init__(self, probe, processes):
        from geometry_msgs.msg import WrenchStamped
        self.probe, self.count, self.wrench_type = probe, 0, WrenchStamped
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.joints_pub = probe.node.create_publisher(JointState, '/joint_states', reliable)
        self.wrench_pub = probe.node.create_publisher(WrenchStamped, '/reaction_wrench', reliable)
        # (the probe reads joint_states itself)
        probe.wait_for(lambda: self.joints_pub.get_subscription_count() >= 2
                       and self.wrench_pub.get_subscription_count() >= 1,
                       "the monitor's readers", STARTUP_TIMEOUT, processes)

    def feed(self, seconds: float, until=lambda: False) -> bool:
        """Publish for `seconds` or until `until()`; True if it came."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            joints = JointState(name=['rotor_joint', 'bead_joint', 'lift_joint'],
                                position=[0.0, 0.1, 0.0], velocity=[3.0, 0.0, 0.0],
                                effort=[0.0, 0.0, 0.0])
            stamp_ns = self.count * 50_000_000  # 20 Hz of sim time
            joints.header.stamp.sec, joints.header.stamp.nanosec = divmod(stamp_ns, 10 ** 9)
            wrench = self.wrench_type()
            wrench.header.stamp = joints.header.stamp
            self.joints_pub.publish(joints)
            self.wrench_pub.publish(wrench)
            self.count += 1
            self.probe.executor.spin_once(timeout_sec=0.05)
            if until():
                return True
        return False

    def close(self):
        self.probe.node.destroy_publisher(self.joints_pub)
        self.probe.node.destroy_publisher(self.wrench_pub)


def test_a_latch_released_by_another_writer_is_published_again(probe, tmp_path):
    """The sim takes a release from any live writer on its interlock topic. While
    this monitor holds its latch and the sim reports none (here a stand-in sim's
    report turns false, as after a second monitor's ~/reset), the monitor
    publishes its latch again after REASSERT_AFTER, so a release needs its own
    ~/reset too. Before, it published its latch only when it changed."""
    monitor = start_monitor(tmp_path)
    processes = (monitor,)
    commanded = []
    listener = probe.node.create_subscription(
        Bool, '/blade_monitor/interlock', lambda msg: commanded.append(msg.data), SAFE_QOS)
    rig = StandInRig(probe, processes)  # fresh data: a rig is running
    try:
        stand_in = probe.node.create_publisher(Bool, '/blade_sim/interlocked', SAFE_QOS)
        stand_in.publish(Bool(data=True))  # taken over at once: a previous monitor's latch
        assert rig.feed(STARTUP_TIMEOUT, lambda: commanded == [True]), "the monitor's latch"
        released = time.monotonic()
        stand_in.publish(Bool(data=False))
        assert rig.feed(TIMEOUT, lambda: len(commanded) >= 2), 'the latch published again'
        assert commanded[:2] == [True, True], commanded
        assert time.monotonic() - released >= 0.5  # REASSERT_AFTER: not before
        assert 'publishing the latch again' in monitor.log_path.read_text(errors='replace')
        # Obeyed again (the sim reports its latch): no more repeats.
        stand_in.publish(Bool(data=True))
        rig.feed(0.3)
        count = len(commanded)
        rig.feed(2.0)  # two REASSERT_PERIODs
        assert len(commanded) == count, commanded
    finally:
        rig.close()
        probe.node.destroy_subscription(listener)
        monitor.stop()


def test_a_monitor_nobody_listens_to_says_so(probe, tmp_path):
    """The interlock pairs by name: a renamed or remapped node unpairs it, and a
    sim that never saw a monitor reports nothing wrong. A monitor fed by a rig
    (here StandInRig) with nobody on its ~/interlock for UNHEARD_AFTER (5 s)
    logs a warning, once."""
    monitor = start_monitor(tmp_path)
    processes = (monitor,)
    rig = StandInRig(probe, processes)
    try:
        rig.feed(7.0)
        log = monitor.log_path.read_text(errors='replace')
        assert log.count('nobody subscribes to /blade_monitor/interlock') == 1, monitor.log()
    finally:
        rig.close()
        monitor.stop()


def test_parameters_descriptors_and_initial_safe(probe, tmp_path):
    monitor = start_monitor(tmp_path)
    try:
        probe.wait_for(lambda: probe.monitor_diags, "the monitor's diagnostics",
                       STARTUP_TIMEOUT, (monitor,))
        # Transient local: this subscription is served the value published at start.
        probe.wait_for(lambda: probe.safe, '~/safe', TIMEOUT, (monitor,))
        assert [value for _, value in probe.safe] == [False]

        refusals = {  # name: (value, words the reason must contain)
            'warn_fraction': (1.5, ['warn_fraction']),  # out of its declared range
            'interlock': ('maybe', ['interlock', 'none, brake']),
            'x0': (1.5, ['x0', 'half_length']),  # a rig-field cross check
            'half_length': (2.0, ['half_length', 'read-only']),
            'ry_limit': ('high', ['DOUBLE']),  # a string for a double (rclpy's reason)
        }
        for name, (value, words) in refusals.items():
            result = probe.set_parameter(name, value, (monitor,))
            assert not result.successful, (name, value)
            for word in words:
                assert word in result.reason, (name, result.reason)

        accepted = time.monotonic()
        assert probe.set_parameter('ry_limit', 8.0, (monitor,)).successful
        probe.wait_for(lambda: [d for at, d in probe.diags_since(accepted)
                                if d[REACTION][2]['ry_limit'] == '8'],
                       'diagnostics with the new ry_limit', TIMEOUT, (monitor,))
        # A live change of a trip setting is in the log, old and new value.
        probe.wait_for(lambda: 'ry_limit changed from 10.0 to 8.0' in monitor.log(),
                       'the change logged', TIMEOUT, (monitor,))

        request = DescribeParameters.Request(names=['ry_limit', 'interlock', 'half_length'])
        ry_limit, interlock, half_length = probe.call(
            DescribeParameters, '/blade_monitor/describe_parameters', request,
            (monitor,), idempotent=True).descriptors
        assert 'N' in ry_limit.description and ry_limit.floating_point_range
        assert 'brake' in interlock.additional_constraints
        assert half_length.read_only and 'm' in half_length.description

        sockets = conftest.assert_loopback_only([monitor.pid])
        assert sockets, 'the monitor has no DDS sockets'
        assert_alone_on_the_domain(probe, ['blade_monitor'])
    finally:
        monitor.stop()


def test_bad_parameter_files_refuse_start(tmp_path):
    typo = tmp_path / 'typo.yaml'
    typo.write_text('/**:\n  ros__parameters:\n    ry_limt: 8.0\n')
    integer = tmp_path / 'integer.yaml'
    integer.write_text('/**:\n  ros__parameters:\n    ry_limit: 8\n')
    runs = {path: Process(tmp_path, path.stem, 'blade_osc.monitor_node', '--params-file',
                          str(path)) for path in (typo, integer)}
    try:
        for path, process in runs.items():
            assert process.popen.wait(timeout=STARTUP_TIMEOUT) == 2, process.log()
        assert 'unknown parameter(s) ry_limt' in runs[typo].log()
        assert 'ry_limit: wrong type' in runs[integer].log()
    finally:
        for process in runs.values():
            process.stop()
