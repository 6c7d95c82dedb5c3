"""Managed bring-up: `sim_lifecycle` and `monitor_lifecycle` as processes,
driven through ~/change_state and ~/get_state, and what each state publishes.

DDS stays on loopback: conftest set the environment before rclpy was imported
and the processes inherit it (ros_processes checks; assert_loopback_only too).
"""
from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import time

import pytest
import ros_processes as rp

pytestmark = pytest.mark.skipif(importlib.util.find_spec('rclpy') is None,
                                reason='rclpy not installed')

PERIOD = 0.01  # s of sim time: the default publish_rate, 100 Hz


class LifecycleProcess(rp.NodeProcess):
    """A lifecycle executable (`<module>:lifecycle_main`, as `sim_lifecycle`
    and `monitor_lifecycle` run it), output to a log file."""

    def __init__(self, module: str, args, log_path):
        self.command = [sys.executable, '-c',
                        f'from blade_osc.{module} import lifecycle_main; lifecycle_main()',
                        *args]
        self.name = f'{module} (lifecycle)'
        self.log_path = log_path
        self._log = open(log_path, 'wb')
        self.proc = subprocess.Popen(self.command, stdin=subprocess.DEVNULL, stdout=self._log,
                                     stderr=subprocess.STDOUT, cwd=rp.REPO,
                                     env=dict(os.environ, PYTHONUNBUFFERED='1'))
        self.pid = self.proc.pid


class Lifecycle:
    """Clients of one node's ~/change_state and ~/get_state, on the probe's node."""

    def __init__(self, probe: rp.Probe, node: str):
        from lifecycle_msgs.srv import ChangeState, GetState
        self.ChangeState, self.GetState = ChangeState, GetState
        self.change = probe.node.create_client(ChangeState, f'/{node}/change_state')
        self.get = probe.node.create_client(GetState, f'/{node}/get_state')
        self.node = node

    def wait_for_services(self, process) -> None:
        for client in (self.change, self.get):
            rp.wait_until(lambda client=client: client.service_is_ready(),
                          f'{client.srv_name}', rp.STARTUP_TIMEOUT, alive=process.assert_alive)
        # A fresh client's first reply can be lost (rp.call_service), and a
        # transition must not be sent twice: so change_state's first request
        # is one the node refuses without a change (a label it does not
        # know), which can be resent until it is answered.
        unknown = self.ChangeState.Request()
        unknown.transition.label = 'no_such_transition'
        assert not self.call(self.change, unknown, idempotent=True).success

    @staticmethod
    def call(client, request, idempotent: bool = False):
        return rp.call_service(client, request, idempotent=idempotent)

    def transition(self, transition_id: int) -> bool:
        request = self.ChangeState.Request()
        request.transition.id = transition_id
        return self.call(self.change, request).success

    def state(self) -> str:
        return self.call(self.get, self.GetState.Request(), idempotent=True).current_state.label


def set_parameter(probe, node: str, name: str, value):
    """~/set_parameters of `node` for one parameter: its SetParametersResult."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    client = probe.node.create_client(SetParameters, f'/{node}/set_parameters')
    request = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
    return rp.call_service(client, request, idempotent=True).results[0]


def count_stable(probe, topic: str, quiet: float = 0.5, timeout: float = 15.0) -> int:
    """The number of messages on `topic` once none is in flight any more: the
    count once it has not changed for `quiet` s (a fixed sleep instead would
    miss a delivery that a loaded machine holds up for longer than it)."""
    count, changed = len(probe.messages(topic)), time.monotonic()
    deadline = changed + timeout
    while time.monotonic() < deadline:
        time.sleep(0.05)
        now_count = len(probe.messages(topic))
        if now_count != count:
            count, changed = now_count, time.monotonic()
        elif time.monotonic() - changed >= quiet:
            return count
    raise AssertionError(f'{topic}: messages still arriving after {timeout} s')


def test_sim_lifecycle_transitions(tmp_path, assert_loopback_only):
    from lifecycle_msgs.msg import Transition
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_srvs.srv import Trigger
    processes = rp.Processes()
    probe = None
    try:
        sim = processes.start(LifecycleProcess('sim_node', ['--ros-args'], tmp_path / 'sim.log'))
        probe = rp.Probe('lifecycle_probe')
        probe.watch(JointState, '/joint_states')
        probe.watch(Clock, '/clock')
        step = probe.node.create_client(Trigger, '/blade_sim/step')
        life = Lifecycle(probe, 'blade_sim')
        life.wait_for_services(sim)
        assert life.state() == 'unconfigured'
        assert probe.node.count_publishers('/joint_states') == 0
        # Declared while unconfigured, as ROS 2's managed nodes do: a value
        # set now is what configure starts from (before, "not declared").
        result = set_parameter(probe, 'blade_sim', 'x0', 0.25)
        assert result.successful, result.reason
        # An id with no transition from here: rclpy 7.1.6 raised inside the
        # service and the process ended (ros2/rclpy#1209); now refused.
        assert not life.transition(Transition.TRANSITION_ACTIVATE)
        sim.assert_alive()
        assert life.state() == 'unconfigured'

        assert life.transition(Transition.TRANSITION_CONFIGURE)
        assert life.state() == 'inactive'
        # Matched, so that "nothing arrives" means nothing was published.
        rp.wait_until(lambda: probe.node.count_publishers('/joint_states') >= 1,
                      'the joint_states publisher', alive=sim.assert_alive)
        rp.wait_until(lambda: step.service_is_ready(), '/blade_sim/step', alive=sim.assert_alive)
        refused = Lifecycle.call(step, Trigger.Request(), idempotent=True)  # refused: no change
        assert not refused.success and 'not active' in refused.message
        time.sleep(0.7)
        assert probe.messages('/joint_states') == [] and probe.messages('/clock') == []

        assert life.transition(Transition.TRANSITION_ACTIVATE)
        assert life.state() == 'active'
        active_from = time.monotonic()
        rp.wait_until(lambda: len(probe.messages('/joint_states')) >= 60,
                      '60 joint_states while active', alive=sim.assert_alive)
        assert life.transition(Transition.TRANSITION_DEACTIVATE)
        active_for = time.monotonic() - active_from
        assert life.state() == 'inactive'
        first_run = count_stable(probe, '/joint_states')
        stamps = [rp.stamp_s(m.header.stamp) for m in probe.messages('/joint_states')]
        # Sim time advanced from 0, and no faster than the wall clock (real_time_factor
        # 1; a starved process may fall behind, so no lower bound but the count).
        assert stamps[0] == 0.0 and stamps == sorted(stamps)
        first = probe.messages('/joint_states')[0]
        assert first.position[first.name.index('bead_joint')] == 0.25, 'x0 set while unconfigured'
        assert 0.59 <= stamps[-1] <= active_for + 0.2
        time.sleep(1.0)
        assert len(probe.messages('/joint_states')) == first_run, 'published while inactive'
        frozen_at = stamps[-1]

        assert life.transition(Transition.TRANSITION_ACTIVATE)
        rp.wait_until(lambda: len(probe.messages('/joint_states')) >= first_run + 30,
                      '30 more joint_states after activating again', alive=sim.assert_alive)
        assert life.transition(Transition.TRANSITION_DEACTIVATE)
        samples = probe.messages('/joint_states')[:count_stable(probe, '/joint_states')]
        stamps = [rp.stamp_s(m.header.stamp) for m in samples]
        # Continues from where it was: the next sample is the next publish
        # instant after the frozen one (not 1 s later), none missing or repeated.
        assert stamps[first_run] == pytest.approx(frozen_at + PERIOD, abs=1e-9)
        steps = [round((b - a) / PERIOD, 6) for a, b in zip(stamps, stamps[1:])]
        assert set(steps) == {1.0}, 'joint_states not at every publish instant'
        clocks = [rp.stamp_s(m.clock) for m in probe.messages('/clock')]
        assert clocks == sorted(clocks) and clocks[-1] == pytest.approx(stamps[-1], abs=1e-9)

        assert life.transition(Transition.TRANSITION_CLEANUP)
        assert life.state() == 'unconfigured'
        rp.wait_until(lambda: probe.node.count_publishers('/joint_states') == 0,
                      'the joint_states publisher destroyed by cleanup', alive=sim.assert_alive)
        assert not step.wait_for_service(timeout_sec=0.5) or not step.service_is_ready()
        # Configured again (the parameters stay declared), then shut down.
        assert life.transition(Transition.TRANSITION_CONFIGURE)
        assert life.state() == 'inactive'
        sockets = assert_loopback_only([sim.pid])
        assert sockets, 'the sim has no UDP socket: is DDS up?'
        assert life.transition(Transition.TRANSITION_INACTIVE_SHUTDOWN)
        assert life.state() == 'finalized'
        log = sim.output()
        assert 'configured' in log and 'rig inactive: sim time frozen' in log
        assert 'Traceback' not in log
    finally:
        if probe is not None:
            probe.close()
        processes.stop_all()


def interlock_writer_qos(liveliness):
    """A writer on the sim's interlock_topic: a lease no longer than its
    interlock_lease (1 s), of the kind `liveliness`."""
    from rclpy.duration import Duration
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL, liveliness=liveliness,
                      liveliness_lease_duration=Duration(seconds=1.0))


def reconfigure(life, reports, sim) -> int:
    """Cleanup and configure the sim; wait for the new configure's ~/interlocked
    report. Returns how many reports came before it."""
    from lifecycle_msgs.msg import Transition
    assert life.transition(Transition.TRANSITION_CLEANUP)
    count = len(reports)
    assert life.transition(Transition.TRANSITION_CONFIGURE)
    rp.wait_until(lambda: len(reports) > count, 'the report of the new configure',
                  alive=sim.assert_alive)
    return count


def release_until_reported(writer, reports, sim, what: str) -> None:
    """Send false until the sim reports the release, as an operator calls
    ~/reset again: a writer's first false may come before the sim has seen it live."""
    from std_msgs.msg import Bool

    def released():
        writer.publish(Bool(data=False))
        time.sleep(0.2)
        return reports[-1] is False
    rp.wait_until(released, what, alive=sim.assert_alive)


def test_an_inactive_sim_reports_a_release_of_the_interlock(tmp_path):
    """The sim obeys the monitor's ~/interlock in every state, and its
    ~/interlocked says so in every state: a release while inactive, dropped by
    a lifecycle publisher, would leave true cached for a monitor started later.
    The latch of a monitor lost holds through a cleanup and a new configure."""
    from lifecycle_msgs.msg import Transition
    from rclpy.qos import DurabilityPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Bool
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    processes = rp.Processes()
    probe = None
    try:
        sim = processes.start(LifecycleProcess('sim_node', ['--ros-args'], tmp_path / 'sim.log'))
        probe = rp.Probe('lifecycle_interlock_probe')
        # An automatic liveliness is asserted by DDS itself.
        heartbeat = interlock_writer_qos(LivelinessPolicy.AUTOMATIC)
        interlock = probe.node.create_publisher(Bool, '/blade_monitor/interlock', heartbeat)
        reports = []
        probe.node.create_subscription(Bool, '/blade_sim/interlocked',
                                       lambda msg: reports.append(msg.data), latched)
        life = Lifecycle(probe, 'blade_sim')
        life.wait_for_services(sim)
        assert life.transition(Transition.TRANSITION_CONFIGURE)
        assert life.transition(Transition.TRANSITION_ACTIVATE)
        interlock.publish(Bool(data=True))
        rp.wait_until(lambda: reports and reports[-1] is True, 'the sim interlocked',
                      alive=sim.assert_alive)
        assert life.transition(Transition.TRANSITION_DEACTIVATE)
        interlock.publish(Bool(data=False))
        rp.wait_until(lambda: reports[-1] is False, 'the release reported while inactive',
                      alive=sim.assert_alive)
        late = []  # a monitor started now
        probe.node.create_subscription(Bool, '/blade_sim/interlocked',
                                       lambda msg: late.append(msg.data), latched)
        rp.wait_until(lambda: late, 'the late joiner served', alive=sim.assert_alive)
        assert late == [False]
        # The writer gone (a monitor that exited): the sim latches, and the latch
        # outlives a cleanup and a new configure; only a live writer's false ends it.
        probe.node.destroy_publisher(interlock)
        rp.wait_until(lambda: reports[-1] is True, 'the sim latched on the loss',
                      alive=sim.assert_alive)
        reconfigure(life, reports, sim)
        assert reports[-1] is True
        interlock = probe.node.create_publisher(Bool, '/blade_monitor/interlock', heartbeat)
        release_until_reported(interlock, reports, sim, "released by a live writer's false")
    finally:
        if probe is not None:
            probe.close()
        processes.stop_all()


def test_a_hung_writers_old_release_does_not_release_the_sims_latch(tmp_path):
    """A writer on interlock_topic that published false, then hangs (a manual
    liveliness no longer asserted, as the monitor's): the sim latches. After
    a cleanup and a configure, its new subscription is served that old false
    (transient local): a release from a writer that is not live is refused,
    and the latch holds. Live again, the writer's false releases it."""
    from lifecycle_msgs.msg import Transition
    from rclpy.qos import DurabilityPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Bool
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    processes = rp.Processes()
    probe = None
    try:
        sim = processes.start(LifecycleProcess('sim_node', ['--ros-args'], tmp_path / 'sim.log'))
        probe = rp.Probe('lifecycle_hung_writer_probe')
        manual = interlock_writer_qos(LivelinessPolicy.MANUAL_BY_TOPIC)
        writer = probe.node.create_publisher(Bool, '/blade_monitor/interlock', manual)
        alive = [True]
        probe.node.create_timer(0.1, lambda: alive[0] and writer.assert_liveliness())
        reports = []
        probe.node.create_subscription(Bool, '/blade_sim/interlocked',
                                       lambda msg: reports.append(msg.data), latched)
        life = Lifecycle(probe, 'blade_sim')
        life.wait_for_services(sim)
        assert life.transition(Transition.TRANSITION_CONFIGURE)
        writer.publish(Bool(data=False))  # a reset: kept as the writer's last sample
        time.sleep(1.5)  # heard live
        assert reports and reports[-1] is False
        alive[0] = False  # hangs
        rp.wait_until(lambda: reports[-1] is True, 'the sim latched on the lapse',
                      alive=sim.assert_alive)
        count = reconfigure(life, reports, sim)
        time.sleep(1.5)  # the old false served to the new subscription, and refused
        assert reports[count:] == [True] * (len(reports) - count), reports
        assert 'from a writer not live' in sim.output()
        alive[0] = True
        release_until_reported(writer, reports, sim, "released by the live writer's false")
    finally:
        if probe is not None:
            probe.close()
        processes.stop_all()


ACTIVATE_FAILURE_SCRIPT = """
import importlib, json, sys
from blade_osc.dds import use_loopback_profile
use_loopback_profile()
import rclpy
from rclpy.lifecycle import TransitionCallbackReturn
module, class_name, topic = sys.argv[1:4]
cls = getattr(importlib.import_module(f'blade_osc.{module}'), class_name)
activate = cls._activate


def failing_activate(self):
    activate(self)  # everything started, then a failure
    raise RuntimeError('injected activate failure')
cls._activate = failing_activate
rclpy.init(args=[])
node = cls()
result = {'configure': node.trigger_configure() == TransitionCallbackReturn.SUCCESS,
          'publishers_configured': node.count_publishers(topic)}
result['activate_error'] = node.trigger_activate() == TransitionCallbackReturn.ERROR
result['state'] = node._state_machine.current_state[1]
result['active'] = bool(node.active)
result['publishers_after'] = node.count_publishers(topic)
result['wakeups'] = repr(getattr(node, 'wakeups', None))
print(json.dumps(result), flush=True)
node.destroy_node()
rclpy.shutdown()
"""


@pytest.mark.parametrize('module, node_class, topic', [
    ('sim_node', 'SimLifecycleNode', '/joint_states'),
    ('monitor_node', 'MonitorLifecycleNode', '/blade_monitor/safe')])
def test_an_activate_that_raises_is_logged_and_leaves_nothing_running(module, node_class, topic):
    """rclpy turns an exception in a transition callback into ERROR and logs
    nothing, and its default on_error went to unconfigured as it was: the node
    still marked active, a sim's wake-up thread integrating and publishing.
    Now the traceback is logged and on_error releases everything. (In a process
    of its own: a node made in this one would stay in the graph for the session.)"""
    import json
    result = subprocess.run([sys.executable, '-c', ACTIVATE_FAILURE_SCRIPT, module, node_class,
                             topic], capture_output=True, text=True, timeout=60, cwd=rp.REPO)
    assert result.returncode == 0, result.stderr[-3000:]
    observed = json.loads(result.stdout.strip().splitlines()[-1])
    assert observed == {'configure': True, 'publishers_configured': 1, 'activate_error': True,
                        'state': 'unconfigured', 'active': False, 'publishers_after': 0,
                        'wakeups': 'None'}, (observed, result.stderr[-3000:])
    assert 'activate failed' in result.stderr and 'injected activate failure' in result.stderr
    assert 'everything released, unconfigured' in result.stderr, result.stderr[-3000:]


def test_sim_configure_fails_on_bad_parameters(tmp_path):
    from lifecycle_msgs.msg import Transition
    processes = rp.Processes()
    probe = None
    try:
        # Both at once: each start costs seconds of imports. Names of their own,
        # so that a blade_sim of an earlier test, still known to discovery for
        # a moment after it ended, cannot answer for them.
        rate = processes.start(LifecycleProcess(
            'sim_node', ['--ros-args', '-r', '__node:=blade_sim_rate', '-p', 'publish_rate:=300'],
            tmp_path / 'rate.log'))
        x0 = processes.start(LifecycleProcess(
            'sim_node', ['--ros-args', '-r', '__node:=blade_sim_x0', '-p', 'x0:=1.5'],
            tmp_path / 'x0.log'))
        probe = rp.Probe('lifecycle_fail_probe')
        for process, node, reason in (
                (rate, 'blade_sim_rate', 'publish_rate = 300 Hz must divide integration_rate'),
                (x0, 'blade_sim_x0', 'x0 = 1.5 m: must satisfy |x0| < half_length')):
            life = Lifecycle(probe, node)
            life.wait_for_services(process)
            assert not life.transition(Transition.TRANSITION_CONFIGURE)
            assert life.state() == 'unconfigured'
            rp.wait_until(lambda: 'configure failed: ' in process.output(), 'the log')
            assert reason in process.output()
            # Refused, not broken: configure can be tried again (and fails again).
            assert not life.transition(Transition.TRANSITION_CONFIGURE)
            assert life.state() == 'unconfigured'
            process.assert_alive()
            assert 'Traceback' not in process.output()
        # A live parameter can be mended and configure tried again; a read-only
        # one is fixed at start (rclpy), so that node must be restarted.
        assert set_parameter(probe, 'blade_sim_x0', 'x0', 0.5).successful
        assert Lifecycle(probe, 'blade_sim_x0').transition(Transition.TRANSITION_CONFIGURE)
        refused = set_parameter(probe, 'blade_sim_rate', 'publish_rate', 100)
        assert not refused.successful and 'read-only' in refused.reason, refused.reason
    finally:
        if probe is not None:
            probe.close()
        processes.stop_all()


def monitor_statuses(probe) -> list:
    """The monitor's diagnostics (the sim publishes on /diagnostics too)."""
    return [array for array in probe.messages('/diagnostics')
            if any(s.name.startswith('blade_monitor') for s in array.status)]


def test_monitor_lifecycle_publishes_only_when_active(tmp_path, assert_loopback_only):
    from diagnostic_msgs.msg import DiagnosticArray
    from lifecycle_msgs.msg import Transition
    from std_msgs.msg import Bool
    from std_srvs.srv import Trigger
    processes = rp.Processes()
    probe = None
    try:
        # A plain sim feeds it, so an active monitor would have changes to publish.
        sim = processes.start(rp.NodeProcess('sim_node', ['--ros-args'], tmp_path / 'sim.log'))
        monitor = processes.start(LifecycleProcess('monitor_node', ['--ros-args'],
                                                   tmp_path / 'monitor.log'))
        probe = rp.Probe('lifecycle_monitor_probe')
        probe.watch(DiagnosticArray, '/diagnostics')
        probe.watch(Bool, '/blade_monitor/safe')
        probe.watch(Bool, '/blade_sim/interlocked')
        life = Lifecycle(probe, 'blade_monitor')
        life.wait_for_services(monitor)
        # Declared while unconfigured: configure takes the value set now.
        result = set_parameter(probe, 'blade_monitor', 'ry_limit', 12.5)
        assert result.successful, result.reason
        assert life.transition(Transition.TRANSITION_CONFIGURE)
        assert life.state() == 'inactive'
        rp.wait_until(lambda: probe.node.count_publishers('/blade_monitor/safe') >= 1,
                      'the ~/safe publisher', alive=processes.assert_alive)
        rp.wait_until(lambda: probe.node.count_subscribers('/joint_states') >= 1,
                      'the monitor subscribed to joint_states', rp.STARTUP_TIMEOUT,
                      alive=processes.assert_alive)
        rp.wait_until(lambda: len(probe.messages('/diagnostics')) >= 1,
                      'the sim running', rp.STARTUP_TIMEOUT, alive=processes.assert_alive)
        time.sleep(1.5)  # more than the monitor's 1 Hz diagnostics period
        assert monitor_statuses(probe) == [] and probe.messages('/blade_monitor/safe') == []

        assert life.transition(Transition.TRANSITION_ACTIVATE)
        assert life.state() == 'active'
        rp.wait_until(lambda: 'ry_limit 12.5 N' in monitor.output(),
                      'the monitor active with the ry_limit set while unconfigured',
                      alive=processes.assert_alive)
        # Fed by a running sim: safe once the data is fresh.
        rp.wait_until(lambda: any(m.data for m in probe.messages('/blade_monitor/safe')),
                      '~/safe true', alive=processes.assert_alive)
        # Reset once (nothing latched): a latch the sim reports later is then no
        # previous monitor's, the harder case for taking it over below.
        reset = probe.node.create_client(Trigger, '/blade_monitor/reset')
        assert Lifecycle.call(reset, Trigger.Request(), idempotent=True).success
        rp.wait_until(lambda: len(monitor_statuses(probe)) >= 2,
                      'the monitor diagnostics', alive=processes.assert_alive)

        assert life.transition(Transition.TRANSITION_DEACTIVATE)
        assert life.state() == 'inactive'
        time.sleep(0.3)  # what was in flight
        before = (len(monitor_statuses(probe)), len(probe.messages('/blade_monitor/safe')))
        time.sleep(1.5)
        assert (len(monitor_statuses(probe)),
                len(probe.messages('/blade_monitor/safe'))) == before, 'published while inactive'

        # An inactive monitor asserts no liveliness on ~/interlock: past
        # interlock_lease (1 s) the sim latched its interlock, as for a monitor
        # gone, and reported it on ~/interlocked.
        rp.wait_until(lambda: probe.messages('/blade_sim/interlocked')
                      and probe.messages('/blade_sim/interlocked')[-1].data,
                      'the sim latched by the inactive monitor', alive=processes.assert_alive)
        # Its ~/reset while inactive is refused and publishes nothing (README,
        # Monitor): the sim stays latched. A release would arrive within DDS
        # latency, ms here.
        response = Lifecycle.call(reset, Trigger.Request(), idempotent=True)
        assert not response.success and 'not active' in response.message, response.message
        time.sleep(1.0)
        assert probe.messages('/blade_sim/interlocked')[-1].data is True, \
            "an inactive monitor's ~/reset released the sim"
        assert len(probe.messages('/blade_monitor/safe')) == before[1], 'published while inactive'
        assert life.transition(Transition.TRANSITION_ACTIVATE)  # publishes ~/safe again at once
        rp.wait_until(lambda: len(probe.messages('/blade_monitor/safe')) > before[1],
                      '~/safe after activating again', alive=processes.assert_alive)
        # Active again, it is not safe while the sim is latched, takes that latch
        # over, and its ~/reset releases it.
        assert probe.messages('/blade_monitor/safe')[-1].data is False
        rp.wait_until(lambda: any(s.name == 'blade_monitor: forecast and interlock' and any(
            kv.key == 'interlock_latched' and kv.value == 'true' for kv in s.values)
            for array in monitor_statuses(probe)[-1:] for s in array.status),
            'the monitor to take the latch over', alive=processes.assert_alive)
        response = Lifecycle.call(reset, Trigger.Request(), idempotent=True)
        assert response.success, response.message
        rp.wait_until(lambda: probe.messages('/blade_monitor/safe')[-1].data
                      and not probe.messages('/blade_sim/interlocked')[-1].data,
                      "~/safe true and the sim released by the monitor's ~/reset",
                      alive=processes.assert_alive)
        assert assert_loopback_only([sim.pid, monitor.pid])
        # Shut down from active (the sim test shuts down from inactive): all released.
        assert life.transition(Transition.TRANSITION_ACTIVE_SHUTDOWN)
        assert life.state() == 'finalized'
        rp.wait_until(lambda: probe.node.count_publishers('/blade_monitor/safe') == 0,
                      'the ~/safe publisher destroyed by shutdown', alive=processes.assert_alive)
        assert 'Traceback' not in monitor.output()
    finally:
        if probe is not None:
            probe.close()
        processes.stop_all()


def test_lifecycle_nodes_refuse_a_bad_parameter_file_at_start(tmp_path):
    """The parameters are declared in the constructor, so a file the node
    cannot start with stops it at once (exit 2, the key named), as it does
    `sim` and `monitor`, instead of waiting for a configure to fail."""
    typo = tmp_path / 'typo.yaml'
    typo.write_text('blade_sim:\n  ros__parameters:\n    publish_rat: 50\n')
    integer = tmp_path / 'integer.yaml'
    integer.write_text('/**:\n  ros__parameters:\n    ry_limit: 8\n')
    runs = {}
    try:
        for module, path, words in (('sim_node', typo, 'unknown parameter(s) publish_rat'),
                                    ('monitor_node', integer, 'ry_limit: wrong type')):
            runs[module] = (subprocess.Popen(
                [sys.executable, '-c',
                 f'from blade_osc.{module} import lifecycle_main; lifecycle_main()',
                 '--ros-args', '--params-file', str(path)],
                stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                text=True, cwd=rp.REPO), words)
        for module, (process, words) in runs.items():
            _, stderr = process.communicate(timeout=rp.STARTUP_TIMEOUT)
            assert process.returncode == 2, (module, stderr[-2000:])
            assert words in stderr and 'Traceback' not in stderr, (module, stderr[-2000:])
    finally:
        for process, _ in runs.values():
            if process.poll() is None:
                process.kill()
                process.wait()
