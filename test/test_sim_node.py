"""The simulator node `blade_sim` over real rclpy.

Each sim runs in its own process, started as `ros2 run` would start it
(`python -m blade_osc.sim_node --ros-args ...`); a probe node in this process
subscribes to everything it publishes, publishes commands and calls its
services. One sim runs at a time (`Sims` stops the previous one before it
starts another), so that two sims never share /clock and /diagnostics and the
timing tests do not compete with a second sim for the two cores.

Synchronisation is by data: a run starts with ~/pause, ~/reset, ~/pause(false)
and is cut out of the received stream at its t = 0 sample; waits poll a
predicate against a deadline. DDS stays on loopback: conftest has set the
environment before this module imports rclpy (checked below), and the sim
processes inherit it.
"""
from __future__ import annotations

import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import brentq

import conftest

# The hard rule: nothing in this process may start DDS without the loopback set-up.
assert os.environ.get('FASTRTPS_DEFAULT_PROFILES_FILE') == str(conftest.LOOPBACK_PROFILE)
assert os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') == 'SYSTEM_DEFAULT'

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from rcl_interfaces.srv import GetParameters, SetParameters, SetParametersAtomically  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter, parameter_value_to_python  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402
from rclpy.signals import SignalHandlerOptions  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402
from std_srvs.srv import SetBool, Trigger  # noqa: E402

from ros_processes import NodeProcess, call_service
from blade_osc.closed_form import closed_form  # noqa: E402
from blade_osc.scenarios import load_scenario  # noqa: E402
from blade_osc.simulate import simulate  # noqa: E402

REPO = conftest.REPO
CONFIG = REPO / 'config'
SIM_STATUS = 'blade_sim: simulator'
JOINT_NAMES = ['rotor_joint', 'bead_joint', 'lift_joint']
STARTUP_TIMEOUT = 60.0  # s: importing rclpy and scipy on a loaded machine
TIMEOUT = 15.0  # s: any other wait
# m, m/s: the sim against the closed form (and z against its cosine). Measured at the
# default 1 kHz integration: <= 2.5e-11 (z; x ~1e-12). It was 1e-6, which a sim
# integrating at 40 Hz would pass; at 100 Hz transient I's x is 1.3e-9 off.
TOL_X = 1e-10


def _level(value) -> int:
    return value if isinstance(value, int) else ord(value)  # byte fields come as bytes


OK, WARN = _level(DiagnosticStatus.OK), _level(DiagnosticStatus.WARN)


def stamp_ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


# --------------------------------------------------------------------------
# What the probe receives.

@dataclass(frozen=True)
class Joint:
    recv: float  # time.monotonic() at receipt, s
    stamp: int  # ns
    position: tuple  # theta, x, z
    velocity: tuple  # omega, xdot, zdot
    effort: tuple

    @property
    def t(self) -> float:
        return self.stamp * 1e-9

    theta = property(lambda self: self.position[0])
    x = property(lambda self: self.position[1])
    z = property(lambda self: self.position[2])
    omega = property(lambda self: self.velocity[0])
    xdot = property(lambda self: self.velocity[1])
    zdot = property(lambda self: self.velocity[2])


@dataclass(frozen=True)
class Wrench:
    recv: float
    stamp: int
    force: tuple
    torque: tuple


@dataclass(frozen=True)
class Diag:
    recv: float
    stamp: int
    level: int
    message: str
    values: dict

    def count(self, key: str) -> int:
        return int(self.values[key])


def _finite(values) -> bool:
    return all(math.isfinite(v) for v in values)


class Probe:
    """The test side: a listener node whose subscriptions the spin thread
    drains in bulk (rclpy's executor costs ~0.3 ms of CPU per message, which
    a loaded 2-core machine cannot afford at 1500 messages/s), and a control
    node with the command publishers and service clients, spun by a
    SingleThreadedExecutor in the same thread. /clock and reaction_wrench are
    kept serialized and read when a test asks for them."""

    IDEMPOTENT = {'pause', 'set_parameters', 'get_parameters'}  # resent if unanswered

    JOINT_TOPICS = ('/joint_states', '/rig/joint_states')

    def __init__(self):
        self.context = Context()
        # No signal handlers: Ctrl-C must still reach pytest.
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('blade_sim_test_probe', context=self.context,
                                      start_parameter_services=False)
        self.listener = rclpy.create_node('blade_sim_test_listener', context=self.context,
                                          start_parameter_services=False)
        self.lock = threading.Lock()
        self.joints = {topic: [] for topic in self.JOINT_TOPICS}
        self._zero = {topic: -1 for topic in self.JOINT_TOPICS}  # index of the last t = 0
        self._raw = {'clock': [], 'wrench': []}  # (recv, serialized message)
        self._parsed = {'clock': [], 'wrench': []}  # read from _raw by the test thread
        self.diags: list[Diag] = []
        self.problems: list[str] = []  # non-finite numbers, malformed messages
        self.received = 0
        # Deep reader history: the sim's writers keep 10 samples, so the
        # reader must not drop any while this process is descheduled.
        deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=20000,
                          reliability=ReliabilityPolicy.RELIABLE)
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        streams = [(JointState, topic, lambda msg, topic=topic: self._on_joint(topic, msg), False)
                   for topic in self.JOINT_TOPICS]
        streams += [(WrenchStamped, '/reaction_wrench', lambda raw: self._on_raw('wrench', raw),
                     True),
                    (Clock, '/clock', lambda raw: self._on_raw('clock', raw), True),
                    (DiagnosticArray, '/diagnostics', self._on_diag, False)]
        # The listener is in no executor: _drain() takes its messages and calls these.
        self._drained = [(self.listener.create_subscription(kind, topic, handle, deep, raw=raw),
                          handle) for kind, topic, handle, raw in streams]
        node = self.node
        self.brake_pub = node.create_publisher(Float64, '/brake_torque', reliable)
        self.omega_pub = node.create_publisher(Float64, '/omega_cmd', reliable)
        # ~/reset and ~/step do more when sent twice, so they are not resent
        # (but restart's ~/reset, paused).
        self.clients = {
            'reset': node.create_client(Trigger, '/blade_sim/reset'),
            'pause': node.create_client(SetBool, '/blade_sim/pause'),
            'step': node.create_client(Trigger, '/blade_sim/step'),
            'set_parameters': node.create_client(SetParameters, '/blade_sim/set_parameters'),
            'set_parameters_atomically': node.create_client(
                SetParametersAtomically, '/blade_sim/set_parameters_atomically'),
            'get_parameters': node.create_client(GetParameters, '/blade_sim/get_parameters'),
        }
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(node)
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._spin, name='probe-spin', daemon=True)
        self.thread.start()

    def _drain(self) -> int:
        taken = 0
        for subscription, handle in self._drained:
            while True:
                with subscription.handle:
                    message = subscription.handle.take_message(subscription.msg_type,
                                                               subscription.raw)
                if message is None:
                    break
                handle(message[0])
                taken += 1
        return taken

    def _spin(self) -> None:
        try:
            while not self._stop.is_set() and self.context.ok():
                # Nothing waiting: the executor's wait (service responses) is the idle sleep.
                self.executor.spin_once(timeout_sec=0.0 if self._drain() else 0.002)
        except BaseException as error:  # reported by check()
            self.error = error

    def close(self) -> None:
        self._stop.set()
        self.thread.join(timeout=10)
        self.executor.shutdown(timeout_sec=5)
        self.node.destroy_node()
        self.listener.destroy_node()
        self.context.try_shutdown()

    def check(self) -> None:
        if self.error is not None:
            raise AssertionError(f'the probe failed: {self.error!r}')

    # -- receiving (spin thread) ------------------------------------------
    def _problem(self, text: str) -> None:
        self.problems.append(text)

    def _on_joint(self, topic: str, msg: JointState) -> None:
        joint = Joint(time.monotonic(), stamp_ns(msg.header.stamp), tuple(msg.position),
                      tuple(msg.velocity), tuple(msg.effort))
        if list(msg.name) != JOINT_NAMES or not (
                len(joint.position) == len(joint.velocity) == len(joint.effort) == 3):
            self._problem(f'{topic}: malformed JointState {msg}')
        if not _finite(joint.position + joint.velocity + joint.effort):
            self._problem(f'{topic}: non-finite JointState at {joint.stamp} ns: {joint}')
        with self.lock:
            if joint.stamp == 0:
                self._zero[topic] = len(self.joints[topic])
            self.joints[topic].append(joint)
            self.received += 1

    def _on_raw(self, kind: str, raw: bytes) -> None:
        with self.lock:
            self._raw[kind].append((time.monotonic(), raw))
            self.received += 1

    def _on_diag(self, msg: DiagnosticArray) -> None:
        now = time.monotonic()
        for status in msg.status:
            if status.name != SIM_STATUS:
                continue
            values = {kv.key: kv.value for kv in status.values}
            for key in ('sim_time', 'lag_s', 'real_time_factor', 'command', 't_end_stop'):
                text = values.get(key, '')
                if text and not math.isfinite(float(text)):
                    self._problem(f'diagnostics {key} = {text}')
            with self.lock:
                self.diags.append(Diag(now, stamp_ns(msg.header.stamp), _level(status.level),
                                       status.message, values))
                self.received += 1

    # -- reading (test thread) -----------------------------------------
    def _parse(self, kind: str) -> list:
        """Everything received on /clock (kind 'clock': (recv, stamp ns)) or
        reaction_wrench ('wrench': Wrench) so far, checked for non-finite values."""
        with self.lock:
            pending = self._raw[kind][len(self._parsed[kind]):]
        parsed = self._parsed[kind]
        for recv, raw in pending:
            if kind == 'clock':
                parsed.append((recv, stamp_ns(deserialize_message(raw, Clock).clock)))
                continue
            msg = deserialize_message(raw, WrenchStamped)
            f, m = msg.wrench.force, msg.wrench.torque
            wrench = Wrench(recv, stamp_ns(msg.header.stamp), (f.x, f.y, f.z), (m.x, m.y, m.z))
            if msg.header.frame_id != 'bead':
                self._problem(f'reaction_wrench frame {msg.header.frame_id!r}')
            if not _finite(wrench.force + wrench.torque):
                self._problem(f'non-finite wrench {wrench}')
            parsed.append(wrench)
        return parsed

    def mark(self) -> dict:
        with self.lock:
            marks = {topic: len(items) for topic, items in self.joints.items()}
            marks.update(clock=len(self._raw['clock']), wrench=len(self._raw['wrench']),
                         diag=len(self.diags))
        return marks

    def joints_since(self, topic: str, start: int = 0) -> list[Joint]:
        with self.lock:
            return self.joints[topic][start:]

    def joint_zero(self, topic: str) -> int:
        """Index of the last t = 0 sample received on `topic` (-1: none)."""
        with self.lock:
            return self._zero[topic]

    def last_joint(self, topic: str) -> Joint | None:
        with self.lock:
            items = self.joints[topic]
            return items[-1] if items else None

    def clocks_since(self, start: int = 0):
        return self._parse('clock')[start:]

    def wrenches_since(self, start: int = 0):
        return self._parse('wrench')[start:]

    def diags_since(self, start: int = 0) -> list[Diag]:
        with self.lock:
            return self.diags[start:]

    def assert_all_finite(self) -> None:
        self.check()
        self._parse('clock')
        self._parse('wrench')
        with self.lock:
            problems = list(self.problems)
        assert not problems, '\n'.join(problems[:10])

    # -- acting -------------------------------------------------------------
    def call(self, service: str, request, timeout: float = TIMEOUT,
             idempotent: bool | None = None):
        if idempotent is None:
            idempotent = service in self.IDEMPOTENT
        return call_service(self.clients[service], request, timeout, idempotent=idempotent)


def wait_until(predicate, what: str, timeout: float = TIMEOUT, alive=None, probe=None):
    """Poll `predicate` until it returns a true value (returned) or the deadline."""
    deadline = time.monotonic() + timeout
    while True:
        result = predicate()
        if result:
            return result
        if probe is not None:
            probe.check()
        if alive is not None:
            alive()
        if time.monotonic() > deadline:
            raise AssertionError(f'timed out after {timeout} s waiting for {what}')
        time.sleep(0.01)


# --------------------------------------------------------------------------
# A sim process and the probe's view of it.

class SimProcess(NodeProcess):
    def __init__(self, ros_args, log_path: Path):
        super().__init__('sim_node', ['--ros-args', *ros_args], log_path)
        self.name = 'the sim'

    def stop(self, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            os.kill(self.pid, signal.SIGCONT)  # in case a test left it stopped
        return super().stop(timeout)


class Rig:
    """A running sim as the probe sees it."""

    def __init__(self, key, probe: Probe, process: SimProcess, joint_topic: str,
                 publish_rate: int, real_time_factor: float):
        self.key = key
        self.probe = probe
        self.process = process
        self.joint_topic = joint_topic
        self.period_ns = 1_000_000_000 // publish_rate
        self.period = self.period_ns * 1e-9
        self.real_time_factor = real_time_factor
        self.calls = 0  # service calls and commands made to it
        self.start_marks: dict = {}

    @property
    def used(self) -> bool:
        return self.calls > 0

    def wait(self, predicate, what: str, timeout: float = TIMEOUT):
        return wait_until(predicate, what, timeout, alive=self.process.assert_alive,
                          probe=self.probe)

    def joints(self, start: int = 0) -> list[Joint]:
        return self.probe.joints_since(self.joint_topic, start)

    def joint_count(self) -> int:
        return self.probe.mark()[self.joint_topic]

    # services
    def call(self, service: str, request, idempotent: bool | None = None):
        self.calls += 1
        return self.probe.call(service, request, idempotent=idempotent)

    def reset(self, idempotent: bool | None = None):
        response = self.call('reset', Trigger.Request(), idempotent)
        assert response.success, response.message
        return response

    def pause(self, paused: bool):
        response = self.call('pause', SetBool.Request(data=paused))
        assert response.success, response.message
        return response

    def step(self):
        return self.call('step', Trigger.Request())

    def set_parameter(self, name: str, value, type_=None):
        parameter = (Parameter(name, value=value) if type_ is None
                     else Parameter(name, type_, value))
        request = SetParameters.Request(parameters=[parameter.to_parameter_msg()])
        results = self.call('set_parameters', request).results
        assert len(results) == 1
        return results[0]

    def set_parameters(self, **values) -> None:
        for name, value in values.items():
            result = self.set_parameter(name, value)
            assert result.successful, f'{name} = {value!r} refused: {result.reason}'

    def set_parameters_atomically(self, **values):
        request = SetParametersAtomically.Request(
            parameters=[Parameter(name, value=value).to_parameter_msg()
                        for name, value in values.items()])
        return self.call('set_parameters_atomically', request).result

    def get_parameters(self, *names) -> dict:
        response = self.call('get_parameters', GetParameters.Request(names=list(names)))
        return {name: parameter_value_to_python(value)
                for name, value in zip(names, response.values)}

    def command_brake(self, value: float) -> None:
        self.calls += 1
        self.probe.brake_pub.publish(Float64(data=value))

    def command_omega(self, value: float) -> None:
        self.calls += 1
        self.probe.omega_pub.publish(Float64(data=value))

    # runs
    def restart(self) -> dict:
        """Pause, reset (t = 0, the initial state, the brake law), resume; the
        marks from before the reset, for `since_reset`. The reset is repeated
        until its t = 0 sample arrives: right after start-up the sim may not
        have matched this process's subscriptions yet. It is the first call
        of the reset client to a new sim, whose reply can be lost
        (call_service); paused, a second reset does nothing the first did
        not (the run starts from the last t = 0 sample), so it is resent."""
        self.pause(True)
        topic = self.joint_topic
        deadline = time.monotonic() + STARTUP_TIMEOUT
        while True:
            marks = self.probe.mark()
            self.reset(idempotent=True)
            retry = min(time.monotonic() + 2.0, deadline)
            while self.probe.joint_zero(topic) < marks[topic] and time.monotonic() < retry:
                self.process.assert_alive()
                time.sleep(0.01)
            if self.probe.joint_zero(topic) >= marks[topic]:
                break
            if time.monotonic() >= deadline:
                raise AssertionError(f'no t = 0 sample on {topic} after ~/reset')
        self.pause(False)
        return marks

    def since_reset(self, marks: dict, kind: str = 'joint') -> list:
        """What was received on one stream from the t = 0 sample of the reset on."""
        if kind == 'joint':
            zero = self.probe.joint_zero(self.joint_topic)
            return self.joints(zero) if zero >= marks[self.joint_topic] else []
        if kind == 'clock':
            items, stamp = self.probe.clocks_since(marks['clock']), (lambda c: c[1])
        elif kind == 'wrench':
            items, stamp = self.probe.wrenches_since(marks['wrench']), (lambda w: w.stamp)
        else:
            raise ValueError(kind)
        zeros = [i for i, item in enumerate(items) if stamp(item) == 0]
        return items[zeros[-1]:] if zeros else []

    def reached(self, marks: dict, end_ns: int) -> bool:
        """Whether the run from the reset of `marks` has published sim time end_ns."""
        if self.probe.joint_zero(self.joint_topic) < marks[self.joint_topic]:
            return False
        return self.probe.last_joint(self.joint_topic).stamp >= end_ns

    def run_until(self, marks: dict, t_end: float, what: str = '',
                  streams=()) -> list[Joint]:
        """The samples of the run from the reset of `marks` up to sim time t_end
        (and, for each of `streams`, 'clock' or 'wrench', up to t_end there too)."""
        end_ns = round(t_end * 1e9)
        timeout = TIMEOUT + t_end / self.real_time_factor
        self.wait(lambda: self.reached(marks, end_ns), what or f'sim time {t_end} s', timeout)
        for kind in streams:
            stamp = (lambda c: c[1]) if kind == 'clock' else (lambda w: w.stamp)
            self.wait(lambda: (lambda s: s and stamp(s[-1]) >= end_ns)(
                self.since_reset(marks, kind)), f'{kind} at {t_end} s', timeout)
        return self.since_reset(marks)

    def latest_diag(self, predicate=lambda d: True, start: int = 0, what='diagnostics',
                    timeout: float = TIMEOUT) -> Diag:
        def found():
            matching = [d for d in self.probe.diags_since(start) if predicate(d)]
            return matching[-1] if matching else None
        return self.wait(found, what, timeout)


class Sims:
    """Starts sims on demand, one at a time, each reused by the tests that ask
    for the same key."""

    def __init__(self, probe: Probe, log_dir: Path):
        self.probe = probe
        self.log_dir = log_dir
        self.current: Rig | None = None
        self.exit_codes: dict = {}

    def get(self, key: str, ros_args, *, joint_topic='/joint_states', publish_rate=100,
            real_time_factor=1.0, fresh: bool = False) -> Rig:
        """The sim `key`, started if it is not the running one; `fresh`: one
        that no test has used yet (restarted if need be)."""
        current = self.current
        if current is not None and current.key == key and not (fresh and current.used):
            current.process.assert_alive()
            return current
        self.stop()
        marks = self.probe.mark()
        process = SimProcess(ros_args, self.log_dir / f'{key}.log')
        rig = Rig(key, self.probe, process, joint_topic, publish_rate, real_time_factor)
        rig.start_marks = marks
        self.current = rig
        # Ready when its services are: it may start paused or pause at its
        # duration before this process has discovered it.
        for client in self.probe.clients.values():
            rig.wait(lambda: client.service_is_ready(), f'{key}: {client.srv_name}',
                     timeout=STARTUP_TIMEOUT)
        return rig

    def stop(self) -> None:
        if self.current is not None:
            rig, self.current = self.current, None
            code = rig.process.stop()
            self.exit_codes[rig.key] = code
            assert code == 0, f'{rig.key}: exit code {code} on SIGINT:\n' \
                              f'{rig.process.output()[-3000:]}'


@pytest.fixture(scope='module')
def probe():
    node = Probe()
    try:
        yield node
    finally:
        node.close()


@pytest.fixture(scope='module')
def sims(probe, tmp_path_factory):
    manager = Sims(probe, tmp_path_factory.mktemp('sim_logs'))
    try:
        yield manager
    finally:
        manager.stop()


# --------------------------------------------------------------------------
# Configurations.

TRANSIENT_I = CONFIG / 'scenarios' / 'transient_i.yaml'
TRANSIENT_IV = CONFIG / 'scenarios' / 'transient_iv.yaml'
RTF_I = 5.0
# What the tests on the transient I sim may change, as the sim starts with it.
RIG_I_SETTINGS = dict(damping=1.0, k2=10.0, x0=0.0, duration=10.0, max_angular_accel=1.0,
                      real_time_factor=RTF_I, friction_kinetic=0.0, friction_static=0.0,
                      incline=0.0, max_wakeup_rate=1000.0)


def start_transient_i(sims, fresh: bool = False) -> Rig:
    return sims.get('transient_i', ['--params-file', str(TRANSIENT_I),
                                    '-p', f'real_time_factor:={RTF_I}',
                                    '-p', 'start_paused:=true'],
                    real_time_factor=RTF_I, fresh=fresh)


@pytest.fixture
def rig(sims, probe):
    """The transient I sim at real_time_factor 5, paused at t = 0 in its
    starting configuration (whatever the test before it changed)."""
    rig = start_transient_i(sims)
    rig.set_parameters(**RIG_I_SETTINGS)
    rig.pause(True)
    rig.reset(idempotent=True)  # paused: as in restart()
    yield rig
    rig.pause(True)  # nothing streams between the tests
    probe.assert_all_finite()


def transient_i():
    return load_scenario('transient_i').params


def sample(items, count: int) -> list:
    """At most `count` items, evenly spread, first and last included."""
    if len(items) <= count:
        return list(items)
    return [items[i] for i in sorted(set(np.linspace(0, len(items) - 1, count)
                                         .round().astype(int)))]


def assert_matches_closed_form(params, samples, t_offset: float = 0.0, tol: float = TOL_X):
    times = np.array([s.t - t_offset for s in samples])
    x, xdot = closed_form(params, times)
    got_x = np.array([s.x for s in samples])
    got_v = np.array([s.xdot for s in samples])
    error_x, error_v = np.abs(got_x - x), np.abs(got_v - xdot)
    worst = int(np.argmax(error_x))
    assert error_x.max() < tol, (f'x off the closed form by {error_x.max():.3g} m at '
                                 f't = {samples[worst].t} s')
    assert error_v.max() < tol, f'xdot off the closed form by {error_v.max():.3g} m/s'
    return error_x.max()


def slopes(samples) -> list[tuple[float, float]]:
    """(t, d omega/dt) of each interval between consecutive samples."""
    return [(b.t, (b.omega - a.omega) / (b.t - a.t)) for a, b in zip(samples, samples[1:])]


def slope_phases(samples, tol: float = 1e-6) -> list[tuple[float, int]]:
    """Runs of equal slope of omega as [(slope, intervals)], with the single
    intervals in which the law changed (a slope between its neighbours') left out."""
    runs: list[list] = []
    for _, s in slopes(samples):
        if runs and abs(s - runs[-1][0]) <= tol * max(1.0, abs(s)):
            runs[-1][1] += 1
        else:
            runs.append([s, 1])
    kept = []
    for i, (s, n) in enumerate(runs):
        if n == 1 and 0 < i < len(runs) - 1:
            low, high = sorted((runs[i - 1][0], runs[i + 1][0]))
            if low - tol <= s <= high + tol:
                continue  # the interval where one law handed over to the next
        kept.append((s, n))
    return kept


# --------------------------------------------------------------------------
# 1. Transient I against the closed form.

def test_transient_i_matches_the_closed_form_at_every_published_sample(sims, probe):
    """From a paused start (start_paused: true): nothing is published until
    ~/pause(false), then every sample from t = 0 to the duration, 10 s."""
    rig = start_transient_i(sims, fresh=True)
    params = transient_i()
    marks = rig.start_marks
    waiting = rig.latest_diag(lambda d: True, marks['diag'], 'diagnostics of the paused start')
    assert (waiting.message, waiting.values['sim_time']) == ('paused', '0.000000'), waiting
    assert not rig.joints(marks[rig.joint_topic]) and not probe.clocks_since(marks['clock'])
    assert rig.get_parameters('real_time_factor', 'duration', 'k2', 'start_paused') == {
        'real_time_factor': RTF_I, 'duration': 10.0, 'k2': 10.0, 'start_paused': True}
    rig.pause(False)
    rig.run_until(marks, 10.0, streams=('clock', 'wrench'))
    # duration: 10 s in the scenario file: the sim pauses there by itself.
    at_end = rig.latest_diag(lambda d: (d.message, d.values['sim_time']) == ('paused', '10.000000'),
                             marks['diag'], 'the sim to pause at duration = 10 s')
    joints = rig.since_reset(marks)
    clocks = rig.since_reset(marks, 'clock')
    wrenches = rig.since_reset(marks, 'wrench')

    # Every stamp a multiple of the publish period, none missing, none twice,
    # none past the duration.
    expected = [k * rig.period_ns for k in range(1001)]
    stamps = [j.stamp for j in joints]
    assert stamps == expected, (f'{len(stamps)} stamps, first differences '
                                f'{sorted(set(np.diff(stamps)))[:5]}')
    assert [c[1] for c in clocks] == expected, '/clock differs from the joint_states stamps'
    assert [w.stamp for w in wrenches] == expected

    error = assert_matches_closed_form(params, sample(joints, 200))
    assert error > 0.0  # the sim's RK4 is not the closed form, only close to it

    t = np.array([j.t for j in joints])
    theta, x, z = np.array([j.position for j in joints]).T
    omega, xdot, zdot = np.array([j.velocity for j in joints]).T
    effort = np.array([j.effort for j in joints])
    rate = params.brake_torque / params.shaft_inertia  # 0.3 rad/s^2, stops at t = 10 s
    assert np.abs(omega - np.maximum(params.omega0 - rate * t, 0.0)).max() < 1e-12
    assert np.abs(theta - (params.omega0 * t - 0.5 * rate * t * t)).max() < 1e-9
    # z'' = -k1/m z - g from rest: z = -(mg/k1)(1 - cos(w t)).
    w = math.sqrt(params.k1 / params.mass)
    drop = params.mass * params.gravity / params.k1
    assert np.abs(z + drop * (1.0 - np.cos(w * t))).max() < TOL_X
    assert np.abs(zdot + drop * w * np.sin(w * t)).max() < TOL_X
    omega_dot = np.where(t < 10.0 - 1e-9, -rate, 0.0)
    assert np.abs(effort[:-1, 0] - params.shaft_inertia * omega_dot[:-1]).max() < 1e-12
    assert np.abs(effort[:, 1] - (-params.k2 * x - params.damping * xdot)).max() < 1e-9
    assert np.abs(effort[:, 2] + params.k1 * z).max() < 1e-9
    force = np.array([wr.force for wr in wrenches])
    r_y = params.mass * (2.0 * omega * xdot + omega_dot * x)
    assert np.abs(force[:-1, 1] - r_y[:-1]).max() < 1e-9
    assert np.abs(force[:, 2] + params.k1 * z).max() < 1e-9
    assert np.all(force[:, 0] == 0.0)
    # Paused at the duration there is no schedule to lag behind (lag_s grew with
    # the wall clock before: 1 s more each second).
    later = rig.latest_diag(lambda d: d.message == 'paused' and d.recv >= at_end.recv + 1.5,
                            marks['diag'], 'the paused sim 1.5 s on')
    assert later.values['lag_s'] == '0.000000', later.values
    probe.assert_all_finite()


# --------------------------------------------------------------------------
# 2. Commands.

def test_brake_drive_and_omega_commands_change_omega_as_stated(rig):
    rig.set_parameters(duration=0.0)
    marks = rig.restart()
    rig.run_until(marks, 0.5)
    rig.command_brake(2.0)  # omega' = -2 rad/s^2 until omega = 0, then held
    at_zero = rig.wait(lambda: next((j for j in rig.since_reset(marks) if j.omega == 0.0), None),
                       'the brake to stop the shaft')
    rig.run_until(marks, at_zero.t + 0.5)
    rig.command_brake(-1.5)  # drives: +1.5 rad/s^2 from rest
    rig.wait(lambda: rig.since_reset(marks)[-1].omega > 1.5, 'the drive to reach 1.5 rad/s')
    rig.set_parameters(max_angular_accel=2.0)
    rig.command_omega(0.5)  # ramps down at the new max_angular_accel
    held = rig.wait(lambda: next((j for j in reversed(rig.since_reset(marks))
                                  if j.omega == 0.5), None), 'omega to reach 0.5 rad/s')
    rig.run_until(marks, held.t + 0.5)
    rig.command_omega(2.5)
    held = rig.wait(lambda: next((j for j in reversed(rig.since_reset(marks))
                                  if j.omega == 2.5), None), 'omega to reach 2.5 rad/s')
    joints = rig.run_until(marks, held.t + 0.5)

    phases = slope_phases(joints)
    assert [round(s, 9) for s, _ in phases] == [-0.3, -2.0, 0.0, 1.5, -2.0, 0.0, 2.0, 0.0], \
        phases
    assert all(n >= 10 for _, n in phases[1:]), phases  # each law held for 0.1 s or more
    omegas = [j.omega for j in joints]
    assert min(omegas) == 0.0, 'the brake reversed the shaft'
    first_zero = omegas.index(0.0)
    resumed = next(i for i in range(first_zero, len(omegas)) if omegas[i] > 0.0)
    assert set(omegas[first_zero:resumed]) == {0.0}, 'the brake did not hold the shaft at rest'
    assert omegas[-1] == 2.5 and max(omegas[-20:]) == min(omegas[-20:]) == 2.5
    # The shaft effort is J_z omega' at each sample: -2 N*m while braking.
    efforts = {round(j.effort[0], 9) for j in joints}
    assert {-0.3, -2.0, 0.0, 1.5, 2.0} <= efforts
    diag = rig.latest_diag(lambda d: d.values['mode'] == 'omega' and d.values['command'] == '2.5',
                           marks['diag'], 'diagnostics of the omega command')
    assert diag.level == OK, diag


# --------------------------------------------------------------------------
# 3. Refused commands and parameters.

BAD_BRAKE = [math.nan, math.inf, -math.inf, 10.5, -1e300]
BAD_OMEGA = [math.nan, math.inf, -math.inf, 100.5, -1e9]


def test_invalid_commands_are_refused_counted_and_change_nothing(rig, probe):
    params = transient_i()
    before = rig.latest_diag()
    log_from = len(rig.process.output())
    time.sleep(1.1)  # (paused) past the refusal log's 1 s throttle of an earlier test's
    marks = rig.restart()
    for value in BAD_BRAKE:
        rig.command_brake(value)
    for value in BAD_OMEGA:
        rig.command_omega(value)

    def counted(d):
        return (d.count('brake_torque_refused') == before.count('brake_torque_refused') + 5
                and d.count('omega_cmd_refused') == before.count('omega_cmd_refused') + 5)
    after = rig.latest_diag(counted, marks['diag'], 'the refusals in the diagnostics')
    assert after.count('commands_refused') == before.count('commands_refused') + 10
    assert after.count('commands_accepted') == before.count('commands_accepted')
    assert (after.values['mode'], after.values['command']) == ('torque', '0.3')
    assert after.level == OK, after

    joints = rig.run_until(marks, max(2.0, rig.since_reset(marks)[-1].t))
    t = np.array([j.t for j in joints])
    omega = np.array([j.omega for j in joints])
    assert np.abs(omega - np.maximum(3.0 - 0.3 * t, 0.0)).max() < 1e-12
    assert_matches_closed_form(params, sample(joints, 40))
    probe.assert_all_finite()
    # The log, throttled to one line a second, says how many since its last line.
    time.sleep(1.1)
    rig.command_brake(math.nan)
    refused = before.count('commands_refused') + 11
    line = rig.wait(lambda: re.findall(rf'\((\d+) refused since the last such message; in '
                                       rf'all commands_refused {refused}, interlock_refused '
                                       rf'{before.count("interlock_refused")}\)',
                                       rig.process.output()[log_from:]),
                    'the refusal log line')
    assert line == ['10'], line  # the ten of the burst: the first one logged, nine held back


REFUSED_PARAMETERS = [
    # name, value, Parameter.Type (None: from the value), part of the reason
    ('damping', math.nan, Parameter.Type.DOUBLE, 'out of range'),
    ('damping', -1.0, None, 'out of range'),
    ('k2', math.inf, Parameter.Type.DOUBLE, 'out of range'),
    ('damping', 'soft', None, 'type'),
    ('damping', 2, None, 'type'),  # an integer for a double
    ('x0', 1.5, None, 'half_length'),  # beyond L = 1 m (in the field's own range)
    ('x0', -1.0, None, 'half_length'),  # on the end stop
    ('mass', 2.0, None, 'read-only'),
    ('publish_rate', 50, None, 'read-only'),
    ('real_time_factor', 0.0, None, 'out of range'),
    ('max_wakeup_rate', 0.0, None, 'out of range'),
    ('end_stop', 'sticky', None, 'end_stop'),
    ('max_angular_accel', -math.inf, Parameter.Type.DOUBLE, 'out of range'),
    # The starting law is the first command: no more than a command may ask.
    ('brake_torque', -20.0, None, 'the starting command must satisfy'),
    ('max_brake_torque', 0.1, None, 'the starting command must satisfy'),  # I's 0.3 N*m
    ('omega0', 150.0, None, 'omega0 <= max_omega'),
    # Faster than RK4 at the 1 ms step follows: refused, never integrated into noise.
    ('k2', 1e7, None, 'RK4 does not amplify it: raise integration_rate'),
    ('k1', 1e7, None, 'the hub on k1'),
    ('max_omega', 3000.0, None, 'the bead at omega = 3000 rad/s'),
]


def test_an_atomic_change_of_the_rig_and_its_limits_is_applied_as_checked(rig):
    """damping 200 N*s/m with max_omega 100 rad/s is checked and accepted as one change;
    applied rig first, under the old max_omega of 2450 (a decay of 2552 1/s at 1 kHz), it
    raised in the post-set callback and the sim exited."""
    rig.set_parameters(max_omega=2450.0)
    try:
        result = rig.set_parameters_atomically(damping=200.0, max_omega=100.0)
        assert result.successful, result.reason
        assert rig.get_parameters('damping', 'max_omega') == {'damping': 200.0,
                                                              'max_omega': 100.0}
        marks = rig.restart()
        assert rig.run_until(marks, 0.2), 'the sim stopped publishing'
    finally:
        rig.set_parameters(damping=1.0, max_omega=100.0)


def test_invalid_parameter_changes_are_refused_with_a_reason(rig):
    names = sorted({name for name, *_ in REFUSED_PARAMETERS})
    before = rig.get_parameters(*names)
    for name, value, type_, reason in REFUSED_PARAMETERS:
        result = rig.set_parameter(name, value, type_)
        assert not result.successful, f'{name} = {value!r} was accepted'
        assert reason in result.reason, (name, value, result.reason)
    assert rig.get_parameters(*names) == before
    # And the rig still runs the unchanged transient I.
    marks = rig.restart()
    joints = rig.run_until(marks, 1.0)
    assert_matches_closed_form(transient_i(), sample(joints, 20))


def test_a_limit_below_the_command_in_force_is_refused_with_a_reason(rig):
    """Lowering max_omega or max_brake_torque below the command the rig is
    carrying out would leave integrated a command that is refused when sent:
    the change is refused, naming the command; within it, it is taken."""
    marks = rig.restart()

    def in_force(mode, value):
        return rig.latest_diag(lambda d: d.values['mode'] == mode
                               and float(d.values['command']) == value, marks['diag'],
                               f'{mode} {value} in force')
    rig.command_omega(50.0)
    in_force('omega', 50.0)
    result = rig.set_parameter('max_omega', 10.0)
    assert not result.successful and 'omega_cmd in force, 50.0 rad/s' in result.reason, \
        result.reason
    rig.command_brake(-8.0)
    in_force('torque', -8.0)
    result = rig.set_parameter('max_brake_torque', 1.0)
    assert not result.successful and 'brake_torque in force, -8.0 N*m' in result.reason, \
        result.reason
    assert rig.get_parameters('max_omega', 'max_brake_torque') == {'max_omega': 100.0,
                                                                   'max_brake_torque': 10.0}
    rig.set_parameters(max_omega=10.0)  # the command in force is a torque
    rig.set_parameters(max_omega=100.0)


def test_live_parameter_changes_apply_from_the_next_step(rig):
    """damping and k2 changed while paused on a sample: from that sample on,
    the motion is the closed form started there with the new coefficients."""
    params = transient_i()
    marks = rig.restart()
    rig.run_until(marks, 1.0)
    rig.pause(True)
    count = rig.joint_count()
    assert rig.step().success
    there = rig.wait(lambda: rig.joints(count), 'the stepped sample')[-1]
    for name, value in (('damping', 2.5), ('k2', 12.0)):
        result = rig.set_parameter(name, value)
        assert result.successful, result.reason
    assert rig.get_parameters('damping', 'k2') == {'damping': 2.5, 'k2': 12.0}
    rig.pause(False)
    joints = rig.run_until(marks, there.t + 2.0)
    before = [j for j in joints if j.t <= there.t]
    after = [j for j in joints if j.t >= there.t]
    assert before[-1] == after[0] == there
    assert_matches_closed_form(params, sample(before, 20))
    # omega is linear in t, so the rest of the run is transient I started
    # at `there` with omega0 = omega(there) and the new coefficients.
    changed = params.replace(damping=2.5, k2=12.0, omega0=there.omega, x0=there.x,
                             v0=there.xdot)
    later = sample(after, 30)
    assert_matches_closed_form(changed, later, t_offset=there.t)
    unchanged = params.replace(omega0=there.omega, x0=there.x, v0=there.xdot)
    x_old, _ = closed_form(unchanged, [j.t - there.t for j in later])
    assert max(abs(j.x - xo) for j, xo in zip(later, x_old)) > 1e-3, \
        'the test cannot tell the new coefficients from the old'


@pytest.mark.parametrize('rate, t_end, period_ms', [(50.0, 4.0, 20.0), (5.0, 8.0, 200.0)])
def test_a_lower_max_wakeup_rate_publishes_every_sample_in_bursts(rig, rate, t_end, period_ms):
    """The RTF 5 sim has a sample due every 2 ms of wall time; at 50 wake-ups
    per second it publishes ten per wake-up, at 5 a hundred, and still every
    one, each with its own stamp, on the closed form. At 5 the period (0.2 s)
    is longer than max_catch_up (0.1 s): the catch-up bound is then two
    periods' steps, so no wake-up is throttled and sim time keeps pace."""
    assert rig.set_parameter('max_wakeup_rate', rate).successful
    marks = rig.restart()
    joints = rig.run_until(marks, t_end)
    at_reset = rig.latest_diag(lambda d: float(d.values['sim_time']) == 0.0, marks['diag'],
                               "the reset's diagnostics")
    steps = [round(j.t * 100) for j in joints]  # publish_rate 100: one sample per 10 ms
    assert steps == list(range(steps[-1] + 1)), 'a sample is missing or repeated'
    assert_matches_closed_form(transient_i(), sample(joints, 20))
    diag = rig.latest_diag(lambda d: float(d.values['sim_time']) >= t_end / 2
                           and d.values['wakeup_period_p50_ms'], marks['diag'],
                           'diagnostics with the wake-up periods')
    # 10 us bins, upper edges; 1000 Hz would be the 2 ms of one sample. (At 5 Hz
    # the median of a few periods: 2 % of slack either way for a loaded machine,
    # where a period after a late wake-up is short by that lateness: 199.87 ms
    # was seen in CI.)
    assert period_ms * 0.98 - 0.1 <= float(diag.values['wakeup_period_p50_ms']) \
        <= period_ms * 1.02 + 0.4, diag.values
    assert diag.count('catch_up_throttled') == at_reset.count('catch_up_throttled'), diag.values


def test_richer_model_parameters_run_the_richer_model(rig):
    """friction and incline are parameters of the sim: set live, the run is
    simulate() of the richer model (an independent path: whole-run stepping,
    not the node's wake-ups); mu_k > mu_s is refused with the reason."""
    result = rig.set_parameter('friction_kinetic', 0.5)  # above friction_static = 0
    assert not result.successful and 'friction_kinetic' in result.reason, result.reason
    for name, value in (('friction_static', 0.3), ('friction_kinetic', 0.2), ('incline', 0.2)):
        result = rig.set_parameter(name, value)
        assert result.successful, result.reason
    marks = rig.restart()
    joints = [j for j in rig.run_until(marks, 3.0) if j.t <= 3.0]
    params = transient_i().replace(friction_static=0.3, friction_kinetic=0.2, incline=0.2)
    reference = simulate(params, 3.0, 1e-3)
    stuck = np.diff(reference.x) == 0.0
    assert stuck.sum() > 10 and (~stuck).sum() > 10, 'the run must both stick and slide'
    index = {round(t * 1000): i for i, t in enumerate(reference.t)}
    got = sample(joints, 60)
    rows = [index[round(j.t * 1000)] for j in got]
    assert max(abs(j.x - reference.x[i]) for j, i in zip(got, rows)) < 1e-12
    assert max(abs(j.xdot - reference.xdot[i]) for j, i in zip(got, rows)) < 1e-12
    paper = simulate(transient_i(), 3.0, 1e-3)
    assert max(abs(j.x - paper.x[i]) for j, i in zip(got, rows)) > 1e-3, \
        'the test cannot tell the richer model from the paper\'s'


def test_initial_state_parameters_apply_from_the_next_reset(rig):
    result = rig.set_parameter('x0', 0.3)
    assert result.successful, result.reason
    marks = rig.restart()
    joints = rig.run_until(marks, 1.0)
    assert (joints[0].x, joints[0].xdot, joints[0].omega) == (0.3, 1.0, 3.0)
    assert_matches_closed_form(transient_i().replace(x0=0.3), sample(joints, 15))


# --------------------------------------------------------------------------
# 4. Services.

def test_reset_returns_to_t0_the_initial_state_and_the_brake_law(rig):
    rig.set_parameters(duration=0.0)
    marks = rig.restart()
    rig.run_until(marks, 0.5)
    rig.command_omega(1.0)
    rig.set_parameters(k2=12.0)
    rig.latest_diag(lambda d: d.values['mode'] == 'omega', marks['diag'], 'the omega command')
    rig.run_until(marks, 1.5)
    marks = rig.probe.mark()
    response = rig.reset()
    assert 't = 0' in response.message
    joints = rig.run_until(marks, 1.0, streams=('clock',))
    first = joints[0]
    assert first.stamp == 0
    assert first.position == (0.0, 0.0, 0.0) and first.velocity == (3.0, 1.0, 0.0)
    t = np.array([j.t for j in joints])
    assert np.abs(np.array([j.omega for j in joints]) - (3.0 - 0.3 * t)).max() < 1e-12
    assert [j.stamp for j in joints] == [k * rig.period_ns for k in range(len(joints))]
    clocks = [c[1] for c in rig.since_reset(marks, 'clock')]
    both = min(len(clocks), len(joints))  # each reached 1 s; either may be further on
    assert both > 100 and clocks[:both] == [j.stamp for j in joints[:both]]
    diag = rig.latest_diag(lambda d: d.values['mode'] == 'torque', marks['diag'], 'the reset')
    assert diag.values['command'] == '0.3'
    # k2 = 12 is live and stays: the run after the reset uses it.
    assert_matches_closed_form(transient_i().replace(k2=12.0), sample(joints, 15))


def test_pause_stops_sim_time_step_advances_one_period_resume_continues(rig, probe):
    rig.set_parameters(duration=0.0)
    marks = rig.restart()
    rig.run_until(marks, 1.0)

    paused_mark = probe.mark()
    assert rig.pause(True).message == 'paused'
    # Two diagnostics ticks after the pause (the 1 Hz timer is the observation
    # window): the sim's own time stands still, and nothing it published is
    # later than that time, nor published twice.
    first = rig.latest_diag(lambda d: d.message == 'paused', paused_mark['diag'], 'paused')
    second = rig.latest_diag(lambda d: d.recv > first.recv, paused_mark['diag'],
                             'a second diagnostics tick', timeout=5.0)
    assert second.message == 'paused' and second.values['sim_time'] == first.values['sim_time']
    t_paused = round(float(first.values['sim_time']) * 1e9)
    last_stamp = t_paused - t_paused % rig.period_ns  # the last sample published
    # Messages published before the pause may still be on their way.
    rig.wait(lambda: rig.probe.last_joint(rig.joint_topic).stamp == last_stamp and
             probe.clocks_since()[-1][1] == last_stamp, 'the last sample before the pause')
    after = probe.mark()
    joints = rig.since_reset(marks)
    assert [j.stamp for j in joints] == [k * rig.period_ns for k in range(len(joints))]
    assert joints[-1].stamp == last_stamp, 'published past the pause'
    clocks = [c[1] for c in rig.since_reset(marks, 'clock')]
    assert clocks == [j.stamp for j in joints], '/clock moved while paused'
    last = joints[-1]

    # ~/step: one publish period per call, and only while paused.
    for n in (1, 2):
        response = rig.step()
        assert response.success, response.message
        rig.wait(lambda: len(rig.joints(after[rig.joint_topic])) >= n, 'the step')
        stepped = [j.stamp for j in rig.joints(after[rig.joint_topic])]
        assert stepped == [last.stamp + k * rig.period_ns for k in range(1, n + 1)], \
            f'after {n} step(s) from {last.stamp} ns: {stepped}'
        assert f'{(last.stamp + n * rig.period_ns) * 1e-9:.6f}' in response.message
    assert rig.wait(lambda: len(probe.clocks_since(after['clock'])) >= 2, 'the clock of steps')
    last = rig.joints()[-1]

    resumed_mark = probe.mark()
    called = time.monotonic()
    rig.pause(False)
    rig.wait(lambda: [j for j in rig.joints(resumed_mark[rig.joint_topic])
                      if j.recv > called + 0.5], 'samples 0.5 s after the resume')
    resumed = rig.joints(resumed_mark[rig.joint_topic])
    stamps = [j.stamp for j in resumed]
    assert stamps == [last.stamp + k * rig.period_ns for k in range(1, len(stamps) + 1)], \
        'a gap or a repeat in sim time after the resume'
    # No catch-up burst for the ~2 s paused: sim time after the resume is
    # bounded by the wall time since the resume (a burst would be ~10 s ahead).
    ahead = max((j.t - last.t) - rig.real_time_factor * (j.recv - called) for j in resumed)
    assert ahead <= 2 * rig.period, f'sim time ran {ahead:.3f} s ahead of the wall after resume'
    assert resumed[-1].t - last.t > 0.1 * rig.real_time_factor * 0.5, 'barely ran after resume'

    response = rig.step()
    assert not response.success and 'paused' in response.message
    probe.assert_all_finite()


# --------------------------------------------------------------------------
# 7. Loopback.

def test_the_state_streams_keep_a_second_with_the_package_profile(rig, probe):
    """1000 samples (1 s at 1 kHz) for a reader the OS stalls, which the
    package's profile (20 ms heartbeats) allows: the diagnostics say which
    depth the sim chose (DDS does not tell a reader the writer's depth; what
    it buys, test_soak's stopped recorder shows)."""
    diag = rig.wait(lambda: probe.diags and probe.diags[-1], "the sim's diagnostics")
    assert diag.values['stream_depth'] == '1000', diag.values


def test_sim_and_test_process_bind_loopback_only(rig, assert_loopback_only):
    marks = rig.restart()
    rig.run_until(marks, 0.5)
    assert assert_loopback_only([rig.process.pid]), 'the sim bound no UDP socket'
    assert assert_loopback_only([os.getpid()], include_children=False), \
        'the test process bound no UDP socket'


# --------------------------------------------------------------------------
# duration.

def test_a_run_with_a_duration_reaches_it_after_every_resume(sims, probe):
    """duration: the sim pauses when sim time reaches it, and only then. With
    one step per publication, the wake-up period is one step, so the first
    wake-up after a resume has no step due yet: that must not count as the
    duration reached (it paused such runs at t = 0)."""
    rig = sims.get('coarse', ['-p', 'integration_rate:=100', '-p', 'publish_rate:=100',
                              '-p', 'real_time_factor:=4.0', '-p', 'duration:=0.5',
                              '-p', 'start_paused:=true'], real_time_factor=4.0)
    expected = [k * rig.period_ns for k in range(51)]
    for _ in range(3):
        marks = rig.restart()
        rig.run_until(marks, 0.5, 'the run to reach its duration, 0.5 s')
        # (The reset's own diagnostics say 'paused' at t = 0: wait for the one at 0.5 s.)
        rig.latest_diag(lambda d: (d.message, d.values['sim_time']) == ('paused', '0.500000'),
                        marks['diag'], 'the pause at the duration, 0.5 s')
        rig.wait(lambda: len(rig.since_reset(marks, 'clock')) >= len(expected), '/clock')
        assert [j.stamp for j in rig.since_reset(marks)] == expected
        assert [c[1] for c in rig.since_reset(marks, 'clock')] == expected
    # At the duration, a resume is refused, saying why: not a step further.
    response = rig.call('pause', SetBool.Request(data=False))
    assert not response.success and response.message.startswith(
        'refused: at the duration (0.5 s)'), response.message
    time.sleep(0.2)
    assert rig.since_reset(marks)[-1].stamp == expected[-1]
    assert rig.latest_diag().values['sim_time'] == '0.500000'
    probe.assert_all_finite()


# --------------------------------------------------------------------------
# 6. Transient IV: the end stop.

@pytest.fixture
def rig_iv(sims, probe):
    """Transient IV at real_time_factor 5, started paused: it has not run yet."""
    rig = sims.get('transient_iv', ['--params-file', str(TRANSIENT_IV),
                                    '-p', 'real_time_factor:=5.0', '-p', 'start_paused:=true'],
                   real_time_factor=5.0, fresh=True)
    yield rig
    probe.assert_all_finite()


def test_transient_iv_halts_on_the_end_stop_and_says_so(rig_iv, probe):
    rig = rig_iv
    params = load_scenario('transient_iv').params
    length = params.half_length
    marks = rig.restart()
    joints = rig.run_until(marks, 3.0)
    # x(t) = L on the closed form, inside the ERRATA #21 window for (x0, v0) = (0, 1):
    # brentq refuses a bracket without a sign change.
    t_hit = brentq(lambda t: float(closed_form(params, [t])[0][0]) - length, 0.83, 1.54,
                   xtol=1e-12)
    free = [j for j in joints if j.t < t_hit]
    stopped = [j for j in joints if j.t > t_hit]
    assert len(free) == 113 and all(abs(j.x) < length for j in free)
    assert_matches_closed_form(params, sample(free, 25))
    assert {(j.x, j.xdot) for j in stopped} == {(length, 0.0)}, 'left the end stop'
    assert [j.stamp for j in joints] == [k * rig.period_ns for k in range(len(joints))]

    warn = rig.latest_diag(lambda d: d.level == WARN, marks['diag'], 'a WARN for the end stop')
    assert 'end stop' in warn.message and '+1' in warn.message, warn.message
    assert abs(float(warn.values['t_end_stop']) - t_hit) < 1e-6, warn.values
    # One hit: the bead rests on the stop, it does not hit it again at every step.
    rig.latest_diag(lambda d: float(d.values['sim_time']) >= 3.0, marks['diag'], 'sim time 3 s')
    assert {d.count('end_stop_hits') for d in probe.diags_since(marks['diag'])
            if d.level == WARN} == {1}
    # Published on the level change, with the samples of the wake-up that found the
    # bead there, not at the next 1 Hz report. It reports the state at the sim time it
    # is sent at, the first sample's on the stop, or on a loaded machine another time
    # after the impact (a late wake-up integrates its catch-up first, then sends its
    # samples and the status together).
    first_warn = next(d for d in probe.diags_since(marks['diag']) if d.level == warn.level)
    assert t_hit * 1e9 < first_warn.stamp < stopped[0].stamp + 10 ** 8, \
        (first_warn.stamp, stopped[0].stamp)
    # And in the log, as a rig's operator would look first.
    line = (r'the bead hit the end stop: 1 impact\(s\) since the sim started, the first since '
            r'the start or reset at t = ([\d.]+) s; held')
    rig.wait(lambda: re.search(line, rig.process.output()), 'the end-stop log line')
    assert abs(float(re.search(line, rig.process.output()).group(1)) - t_hit) < 1e-6
    probe.assert_all_finite()


def test_the_end_stop_log_after_a_reset_that_cleared_its_time():
    """A reset clears t_end_stop but not the count of impacts: an impact whose
    sample never went out (the run halted in that period) is published, and
    logged, with the reset's t = 0 sample. Its log line used to format the
    cleared time and raise TypeError inside ~/reset."""
    from blade_osc.emulator import Emulator
    from blade_osc.sim_node import SimRig

    class Recorder:
        def __init__(self):
            self.lines, self.published = [], []

        def warning(self, text, **_):
            self.lines.append(text)

        def publish(self, message):
            self.published.append(message.data)
    recorder = Recorder()
    rig = SimRig()
    rig.emulator = Emulator(load_scenario('transient_iv').params, 1e-3)
    rig.emulator.advance(2000)   # the impact at 1.125 s
    assert rig.emulator.end_stop_hits == 1
    rig.emulator.reset()
    rig._hits_published, rig.end_stop_hits_pub = 0, recorder
    rig.get_logger = lambda: recorder
    rig._publish_end_stop_hits()
    assert recorder.published == [1]
    assert recorder.lines == ['the bead hit the end stop: 1 impact(s) since the sim started; '
                              'released by a ~/reset since']


END_STOP_LOG_SCRIPT = """
from blade_osc.emulator import Emulator
from blade_osc.scenarios import load_scenario
from blade_osc.sim_node import SimRig
import rclpy.logging

class Ignore:
    def publish(self, message):
        pass
rig = SimRig()
rig.emulator = Emulator(load_scenario('transient_iv').params, 1e-3)
logger = rclpy.logging.get_logger('blade_sim')
rig.get_logger = lambda: logger
rig._hits_published, rig.end_stop_hits_pub = 0, Ignore()
rig.emulator.limits.end_stop = 'bounce'
rig.emulator.advance(1200)   # the first impact at 1.125 s, rebounding
rig._publish_end_stop_hits()
rig.emulator.reset()
rig.emulator.limits.end_stop = 'halt'
rig.emulator.advance(1200)   # the same impact, now halting: within 1 s of wall time
assert rig.emulator.halted
rig._publish_end_stop_hits()
"""


def test_a_halt_is_logged_even_within_a_second_of_a_bounce_line():
    """The end-stop log was throttled to one line a second at one call site, so a
    halt right after a logged bounce (a reset, end_stop switched to halt) went
    unsaid. In a subprocess: rclpy's throttle state is per process."""
    result = subprocess.run([sys.executable, '-c', END_STOP_LOG_SCRIPT], capture_output=True,
                            text=True, timeout=60, cwd=REPO)
    assert result.returncode == 0, result.stderr
    lines = [line for line in (result.stdout + result.stderr).splitlines()
             if 'hit the end stop' in line]
    assert len(lines) == 2, lines
    assert lines[0].endswith('it rebounds or rests there (end_stop bounce)')
    assert lines[1].endswith('held there until ~/reset (end_stop halt)')


# --------------------------------------------------------------------------
# 5. Real time, the params file and remapping.

RT_OVERRIDES = """\
# Overrides for the real-time test, on top of config/rig.yaml.
/**:
  ros__parameters:
    x0: 0.25
    k2: 12.5
blade_sim:
  ros__parameters:
    publish_rate: 50
    real_time_factor: 1.0
"""


@pytest.fixture
def rig_rt(sims, probe, tmp_path_factory):
    overrides = tmp_path_factory.getbasetemp() / 'rt_overrides.yaml'
    overrides.write_text(RT_OVERRIDES)
    # Two params files as `ros2 run ... --ros-args --params-file a --params-file b`:
    # config/rig.yaml also carries the monitor's keys, which the sim must ignore.
    rig = sims.get('realtime', ['--params-file', str(CONFIG / 'rig.yaml'),
                                '--params-file', str(overrides),
                                '-r', 'joint_states:=/rig/joint_states'],
                   joint_topic='/rig/joint_states', publish_rate=50, real_time_factor=1.0)
    yield rig
    probe.assert_all_finite()


def test_params_files_and_remapping_apply_as_with_ros2_run(rig_rt, probe):
    rig = rig_rt
    assert rig.get_parameters('x0', 'k2', 'publish_rate', 'integration_rate',
                              'real_time_factor', 'max_brake_torque') == {
        'x0': 0.25, 'k2': 12.5, 'publish_rate': 50, 'integration_rate': 1000,
        'real_time_factor': 1.0, 'max_brake_torque': 10.0}
    marks = rig.restart()
    joints = rig.run_until(marks, 0.5)
    assert joints[0].x == 0.25
    assert [j.stamp for j in joints] == [k * rig.period_ns for k in range(len(joints))]
    assert_matches_closed_form(transient_i().replace(x0=0.25, k2=12.5), sample(joints, 10))
    topics = dict(rig.wait(lambda: probe.node.get_publisher_names_and_types_by_node(
        'blade_sim', '/'), 'the sim in the ROS graph'))
    assert '/rig/joint_states' in topics and '/joint_states' not in topics, topics
    assert {'/reaction_wrench', '/clock', '/diagnostics'} <= set(topics)
    assert not probe.joints_since('/joint_states', marks['/joint_states'])


def test_sim_time_tracks_the_steady_clock_and_catches_up_after_a_stall(rig_rt, probe):
    rig = rig_rt
    period = rig.period
    start_diag = probe.mark()['diag']
    sent = time.monotonic()
    marks = rig.restart()
    answered = time.monotonic()
    joints = rig.run_until(marks, 3.0)
    # Receipt time minus sim time: the sim's schedule plus the transport delay.
    # The minimum over a window is the schedule (delays only add to it). The
    # t = 0 sample is left out: ~/reset publishes it while paused, before the
    # schedule starts at the resume.
    offsets = [(j.t, j.recv - j.t) for j in joints if j.stamp > 0]
    early = min(o for t, o in offsets if t < 1.0)
    late = min(o for t, o in offsets if t > 2.0)
    assert abs(late - early) <= 2 * period, f'drift {late - early:+.4f} s over 2 s'
    # Never ahead of the schedule anchored at the resume, nor far behind it.
    assert min(o for _, o in offsets) >= sent - 0.002
    assert early - answered <= 2 * period, f'{early - answered:.4f} s behind the schedule'
    assert [j.stamp for j in joints] == [k * rig.period_ns for k in range(len(joints))]
    diag = rig.latest_diag(lambda d: float(d.values['sim_time']) > 1.0, start_diag)
    overruns, throttled = diag.count('overruns'), diag.count('catch_up_throttled')
    assert 0.0 <= float(diag.values['lag_s']) < 0.5, diag.values
    assert diag.values['real_time_factor'] == '1'

    # A 0.4 s stall of the sim process: it reports the overrun, integrates every
    # missed step (max_catch_up 0.1 s per wake-up) and is back on schedule.
    stall_mark = probe.mark()
    os.kill(rig.process.pid, signal.SIGSTOP)
    try:
        time.sleep(0.4)  # the stimulus, not a synchronisation
    finally:
        os.kill(rig.process.pid, signal.SIGCONT)
    resumed_at = time.monotonic()
    rig.wait(lambda: [j for j in rig.joints(stall_mark[rig.joint_topic])
                      if j.recv > resumed_at + 1.5], 'samples 1.5 s after the stall')
    after = rig.since_reset(marks)
    assert [j.stamp for j in after] == [k * rig.period_ns for k in range(len(after))], \
        'samples lost in the catch-up'
    recovered = min(j.recv - j.t for j in after if j.recv > resumed_at + 0.5)
    assert abs(recovered - early) <= 2 * period, f'{recovered - early:+.4f} s off schedule'
    stalled = rig.latest_diag(lambda d: d.recv > resumed_at, stall_mark['diag'],
                              'diagnostics after the stall')
    assert stalled.count('overruns') > overruns, stalled.values
    assert stalled.count('catch_up_throttled') > throttled, stalled.values


def _start_refused(tmp_path, name, yaml_text=None, extra=()):
    args = [sys.executable, '-m', 'blade_osc.sim_node', '--ros-args', *extra]
    if yaml_text is not None:
        path = tmp_path / f'{name}.yaml'
        path.write_text(yaml_text)
        args += ['--params-file', str(path)]
    return subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=REPO)


def test_a_params_file_shared_with_the_governor_and_player_starts_every_node(sims, tmp_path):
    """One "/**" file for the whole rig: the governor's and the player's keys
    are no typos to the sim and the monitor (a key no node knows still is)."""
    sims.stop()
    shared = tmp_path / 'rig.yaml'
    shared.write_text('/**:\n  ros__parameters:\n    k2: 9.0\n    ry_target: 5.0\n'
                      '    omega_goal: 1.0\n    resend_period: 0.2\n')
    nodes = [NodeProcess(module, ['--ros-args', '--params-file', str(shared)],
                         tmp_path / f'{module}.log') for module in ('sim_node', 'monitor_node')]
    try:
        deadline = time.monotonic() + STARTUP_TIMEOUT
        for node, ready in zip(nodes, ('rig running', 'monitoring')):
            while ready not in node.output():
                node.assert_alive()
                assert time.monotonic() < deadline, node.output()[-2000:]
                time.sleep(0.1)
    finally:
        codes = [node.stop() for node in nodes]
    assert codes == [0, 0], [node.output()[-2000:] for node in nodes]


@pytest.mark.parametrize('module, first_line', [
    ('sim_node', 'blade_sim: the rig in real time over ROS 2'),
    ('monitor_node', "blade_monitor: the rig's safety monitor over ROS 2"),
    ('governor_node', 'blade_governor: spins the shaft down'),
])
def test_help_prints_the_executable_docstring_and_starts_no_node(module, first_line):
    """`sim --help` used to ignore the flag and start a node (rcl ignores it)."""
    result = subprocess.run([sys.executable, '-m', f'blade_osc.{module}', '--help'],
                            capture_output=True, text=True, timeout=60, cwd=REPO)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.startswith(first_line), result.stdout[:200]
    assert '--ros-args' in result.stdout
    assert '[INFO]' not in result.stderr + result.stdout, result.stderr[-2000:]


@pytest.mark.parametrize('module, first_line, subject', [
    ('player_node', 'blade_player: plays a command profile', 'reliable, depth 10'),
    ('record_node', 'blade_record: records topics into a rosbag2 bag', 'deep history (10000)'),
])
def test_help_of_the_argparse_tools_includes_their_docstring(module, first_line, subject):
    """player and record parse their own options first: their --help used to
    print only the options, not what they subscribe to and publish."""
    result = subprocess.run([sys.executable, '-m', f'blade_osc.{module}', '--help'],
                            capture_output=True, text=True, timeout=60, cwd=REPO)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.startswith('usage: '), result.stdout[:200]
    assert first_line in result.stdout and subject in result.stdout, result.stdout[:2000]
    assert '--ros-args' in result.stdout
    assert '[INFO]' not in result.stderr + result.stdout, result.stderr[-2000:]


def test_bad_configurations_refuse_to_start_naming_the_problem(sims, tmp_path):
    sims.stop()  # none of these may meet a running sim
    cases = {
        'indivisible': (None, ['-p', 'publish_rate:=300'], ['publish_rate = 300', 'divide']),
        'interlock_topic': (None, ['-p', 'interlock_topic:=no spaces'], ['interlock_topic',
                                                                          'no spaces']),
        'unknown_key': ('/**:\n  ros__parameters:\n    k2: 9.0\nblade_sim:\n'
                        '  ros__parameters:\n    publish_rat: 50\n', [], ['publish_rat']),
        'wrong_type': ('/**:\n  ros__parameters:\n    k2: stiff\n', [], ['k2', 'wrong type']),
        'starting_law': (None, ['-p', 'brake_torque:=-1000.0'],
                         ['brake_torque = -1000 N*m', 'max_brake_torque = 10']),
        # rcl cannot parse an empty value: the topic's "" (none) needs quotes
        'unparsable_rule': (None, ['-p', 'interlock_topic:='],
                            ['bad ROS arguments', 'interlock_topic:=']),
        # an argument rcl does not know (UnknownROSArgsError, no RCLError): a traceback before
        'unknown_ros_argument': (None, ['--help'], ['bad ROS arguments', '--help']),
    }
    processes = {name: _start_refused(tmp_path, name, text, extra)
                 for name, (text, extra, _) in cases.items()}
    outputs = {}
    try:
        for name, process in processes.items():
            outputs[name] = process.communicate(timeout=STARTUP_TIMEOUT)
    finally:
        for process in processes.values():
            if process.poll() is None:
                process.kill()
                process.wait()
    for name, (_, _, words) in cases.items():
        _, stderr = outputs[name]
        assert processes[name].returncode == 2, (name, stderr[-2000:])
        for word in words:
            assert word in stderr, (name, word, stderr[-2000:])
        assert 'Traceback' not in stderr, (name, stderr[-2000:])
