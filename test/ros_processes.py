"""Helpers for the tests that run the package's executables as processes
(test_player, test_governor, test_record): start one as `ros2 run` would
(`python -m blade_osc.<module> ... --ros-args ...`), stop it with SIGINT then
SIGKILL, and a probe node in the test process, spun in a thread of its own.

DDS stays on loopback: conftest has set the environment before any test
module imports rclpy, and the processes inherit it (checked here).
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import conftest

assert os.environ.get('FASTRTPS_DEFAULT_PROFILES_FILE') == str(conftest.LOOPBACK_PROFILE)
assert os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') == 'SYSTEM_DEFAULT'

REPO = conftest.REPO
SCENARIOS = REPO / 'config' / 'scenarios'
STARTUP_TIMEOUT = 60.0  # s: importing rclpy and scipy on a loaded machine
TIMEOUT = 30.0  # s: any other wait


class NodeProcess:
    """One executable of the package in a process of its own, output to a log file."""

    def __init__(self, module: str, args, log_path: Path):
        self.command = [sys.executable, '-m', f'blade_osc.{module}', *args]
        self.name = module
        self.log_path = log_path
        self._log = open(log_path, 'wb')
        self.proc = subprocess.Popen(self.command, stdin=subprocess.DEVNULL, stdout=self._log,
                                     stderr=subprocess.STDOUT, cwd=REPO,
                                     env=dict(os.environ, PYTHONUNBUFFERED='1'))
        self.pid = self.proc.pid

    def output(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors='replace')

    def assert_alive(self) -> None:
        if self.proc.poll() is not None:
            raise AssertionError(f'{self.name} exited with {self.proc.returncode}:\n'
                                 f'{self.output()[-4000:]}')

    def wait(self, timeout: float) -> int:
        """The exit code once it has exited by itself (AssertionError after `timeout`)."""
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(f'{self.name} still running after {timeout} s:\n'
                                 f'{self.output()[-4000:]}') from None

    def stop(self, timeout: float = 10.0) -> int:
        """SIGINT (Ctrl-C), then SIGKILL if it has not exited within `timeout`; the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=30)
        self._log.close()
        return self.proc.returncode


def sim(log_dir: Path, scenario: str, *ros_args: str) -> NodeProcess:
    """A simulator on a scenario file, started paused (so that the other nodes
    can connect before t = 0); more --ros-args may follow."""
    return NodeProcess('sim_node', ['--ros-args', '--params-file',
                                    str(SCENARIOS / f'{scenario}.yaml'),
                                    '-p', 'start_paused:=true', *ros_args],
                       log_dir / 'sim.log')


class Processes:
    """Every process a test starts; `stop_all()` (in a finally) leaves none running."""

    def __init__(self):
        self.items: list[NodeProcess] = []

    def start(self, process: NodeProcess) -> NodeProcess:
        self.items.append(process)
        return process

    def assert_alive(self) -> None:
        for process in self.items:
            process.assert_alive()

    def stop_all(self) -> None:
        for process in reversed(self.items):
            process.stop()


# s: how long an idempotent request waits for its response before it is sent again
RESEND_AFTER = 2.0


def call_service(client, request, timeout: float = TIMEOUT, idempotent: bool = False,
                 spin=None):
    """The response to `request`. `spin(future, seconds)` runs the client's
    executor until the future is done or the time is up; without it, another
    thread spins the client's node.

    A server acts on a request even when its reply never arrives: rmw_fastrtps
    drops the reply if the server has not matched the client's reply reader
    within 100 ms of the request (rclpy logs "failed to send response
    (timeout)"). A client's first call to a server just started can hit that
    on a loaded machine, however long the client has been used with an
    earlier server. So a request that
    does nothing more when sent twice (pause, parameters, a refusal) goes
    again every RESEND_AFTER s without an answer; any other waits out
    `timeout`."""
    if not client.wait_for_service(timeout_sec=timeout):
        raise AssertionError(f'{client.srv_name} not available within {timeout} s')
    deadline = time.monotonic() + timeout
    while True:
        future = client.call_async(request)
        seconds = max(0.0, min(RESEND_AFTER if idempotent else timeout,
                               deadline - time.monotonic()))
        if spin is not None:
            spin(future, seconds)
        else:
            done = threading.Event()
            future.add_done_callback(lambda _: done.set())
            done.wait(seconds)
        if future.done():
            return future.result()
        client.remove_pending_request(future)
        # Sent once only, however early a spin returned.
        if not idempotent or time.monotonic() >= deadline:
            raise AssertionError(f'{client.srv_name}: no response within {timeout} s')


def wait_until(predicate, what: str, timeout: float = TIMEOUT, alive=None):
    """Poll `predicate` until it returns a true value (returned) or the deadline."""
    deadline = time.monotonic() + timeout
    while True:
        result = predicate()
        if result:
            return result
        if alive is not None:
            alive()
        if time.monotonic() > deadline:
            raise AssertionError(f'timed out after {timeout} s waiting for {what}')
        time.sleep(0.02)


class Probe:
    """A node in the test process: collects messages of the topics it is told
    to watch, publishes, and calls the sim's ~/pause. Spun in a thread."""

    def __init__(self, name: str):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        from std_srvs.srv import SetBool
        self.SetBool = SetBool
        self.context = Context()
        # No signal handlers: Ctrl-C must still reach pytest.
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.context)
        self.lock = threading.Lock()
        self.received: dict[str, list] = {}
        self.subscriptions: dict = {}  # topic -> the subscription watch() made
        self.pause_client = self.node.create_client(SetBool, '/blade_sim/pause')
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._spin, name=f'{name}-spin', daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        try:
            while not self._stop.is_set() and self.context.ok():
                self.executor.spin_once(timeout_sec=0.05)
        except BaseException as error:  # reported by messages()
            self.error = error

    def watch(self, msg_type, topic: str) -> None:
        """Keep every message on `topic` (reliable, deep history: none dropped)."""
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000,
                          reliability=ReliabilityPolicy.RELIABLE)
        self.received[topic] = []

        def keep(msg, topic=topic):
            with self.lock:
                self.received[topic].append(msg)
        self.subscriptions[topic] = self.node.create_subscription(msg_type, topic, keep, deep)

    def messages(self, topic: str) -> list:
        if self.error is not None:
            raise AssertionError(f'the probe executor failed: {self.error!r}')
        with self.lock:
            return list(self.received[topic])

    def latest_sim_values(self) -> dict:
        """The values of the sim's latest diagnostics status ({} before one);
        needs watch(DiagnosticArray, '/diagnostics')."""
        for array in reversed(self.messages('/diagnostics')):
            for status in array.status:
                if status.name == 'blade_sim: simulator':
                    return {kv.key: kv.value for kv in status.values}
        return {}

    def wait_for_sim_writers(self, subscribers: dict, alive=None) -> None:
        """Wait until the sim's diagnostics say its writers have matched the
        readers expected ({topic: at least count}). The graph shows a reader
        as this process discovered it; the sim's writer matches it only when
        the sim hears of it, and drops what it publishes before (once the
        first sample at t = 0, to this probe)."""
        from blade_osc.rig import writers_matched
        unknown = set(subscribers) - {'/joint_states', '/reaction_wrench', '/clock'}
        assert not unknown, f'the sim counts no matches of {unknown}'
        if '/diagnostics' not in self.subscriptions:
            from diagnostic_msgs.msg import DiagnosticArray
            self.watch(DiagnosticArray, '/diagnostics')
        wait_until(lambda: writers_matched(self.latest_sim_values(), subscribers),
                   f"the sim's writers to match {subscribers}", STARTUP_TIMEOUT, alive=alive)

    def unpause_sim(self, timeout: float = TIMEOUT) -> None:
        response = call_service(self.pause_client, self.SetBool.Request(data=False), timeout,
                                idempotent=True)
        if not response.success:
            raise AssertionError(f'/blade_sim/pause(false) refused: {response.message}')

    def close(self) -> None:
        self._stop.set()
        self.thread.join(timeout=10)
        self.executor.shutdown(timeout_sec=5)
        self.node.destroy_node()
        self.context.try_shutdown()


def stamp_s(stamp) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec
