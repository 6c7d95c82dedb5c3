"""`rig`: the whole rig from one command, for a quick look without ROS tooling.

Starts the simulator and the monitor as two processes (as a launch file
would), watches their topics from a third node, prints a live status line and,
at the end, a summary. On a full ROS 2 install the same is
`ros2 launch blade_osc rig.launch.py`.

    rig                              # the default configuration (transient I), 10 s
    rig --scenario transient_iv      # one of the paper's scenarios
    rig --duration 0                 # run until Ctrl-C
"""
from __future__ import annotations

import argparse
import math
import signal
import subprocess
import sys
import time

from .dds import use_loopback_profile
from .scenarios import config_dir, scenario_names

LEVEL_NAMES = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}


def parse_args(argv):
    parser = argparse.ArgumentParser(prog='rig', description=__doc__.split('\n\n')[0])
    parser.add_argument('--scenario', choices=scenario_names(),
                        help='one of the paper\'s scenarios (default: config/rig.yaml alone)')
    parser.add_argument('--duration', type=float, default=10.0,
                        help='sim time to run, s (0: until Ctrl-C; default 10)')
    parser.add_argument('--real-time-factor', type=float, default=1.0,
                        help='sim seconds per wall-clock second (default 1)')
    parser.add_argument('--no-monitor', action='store_true', help='run the simulator alone')
    return parser.parse_args(argv)


def node_command(module: str, args) -> list[str]:
    # Both nodes read config/rig.yaml for their defaults; a scenario file overrides.
    command = [sys.executable, '-m', module, '--ros-args']
    if args.scenario:
        command += ['--params-file', str(config_dir() / 'scenarios' / f'{args.scenario}.yaml')]
    if module.endswith('sim_node'):
        # Paused until every subscriber is connected, so the summary sees t = 0.
        command += ['-p', 'start_paused:=true', '-p', f'duration:={args.duration}',
                    '-p', f'real_time_factor:={args.real_time_factor}']
    return command


class Watcher:
    """Subscribes to what the rig publishes and keeps what the summary needs."""

    def __init__(self, node):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import WrenchStamped
        from rclpy.qos import qos_profile_sensor_data
        from sensor_msgs.msg import JointState
        self.t = self.x = self.omega = self.r_y = math.nan
        self.peak_r_y = 0.0
        self.peak_x = 0.0
        self.levels = {}  # status name -> level
        self.worst_level = 0
        self.live_statuses = set()  # statuses that have reported anything but STALE
        self.t_end_stop = ''
        self.sim_message = ''
        self.frozen = False  # True once the run is over: levels no longer count
        node.create_subscription(JointState, 'joint_states', self._on_joints,
                                 qos_profile_sensor_data)
        node.create_subscription(WrenchStamped, 'reaction_wrench', self._on_wrench,
                                 qos_profile_sensor_data)
        node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, 10)

    def _on_joints(self, msg):
        self.t = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        self.omega, self.x = msg.velocity[0], msg.position[1]
        self.peak_x = max(self.peak_x, abs(self.x))

    def _on_wrench(self, msg):
        self.r_y = msg.wrench.force.y
        self.peak_r_y = max(self.peak_r_y, abs(self.r_y))

    def _on_diagnostics(self, msg):
        for status in msg.status:
            if self.frozen and not status.name.startswith('blade_sim'):
                continue
            level = int.from_bytes(status.level, 'little') if isinstance(status.level, bytes) \
                else int(status.level)
            self.levels[status.name] = level
            # Each monitor status is STALE until it has data to judge: that is
            # start-up, not the run, so count a status once it has been live.
            if level != 3:
                self.live_statuses.add(status.name)
            if status.name.startswith('blade_monitor') and status.name in self.live_statuses:
                self.worst_level = max(self.worst_level, level)
            if status.name == 'blade_sim: simulator':
                self.sim_message = status.message
                values = {kv.key: kv.value for kv in status.values}
                self.t_end_stop = values.get('t_end_stop', self.t_end_stop)

    def monitor_level(self) -> str:
        levels = [level for name, level in self.levels.items()
                  if name.startswith('blade_monitor')]
        return LEVEL_NAMES.get(max(levels), '?') if levels else 'waiting'

    def status_line(self) -> str:
        return (f't = {self.t:7.3f} s   x = {self.x:+.4f} m   R_y = {self.r_y:+8.3f} N   '
                f'omega = {self.omega:6.3f} rad/s   monitor: {self.monitor_level()}')


def start_when_connected(node, executor, subscribers, children, SetBool,
                         timeout: float = 30.0) -> bool:
    """Wait until the sim publishes and the monitor and this node subscribe
    to joint_states, then unpause the sim."""
    client = node.create_client(SetBool, '/blade_sim/pause')
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
        if any(child.poll() is not None for child in children):
            print('rig: a node failed to start; see its messages above', file=sys.stderr)
            return False
        if (node.count_publishers('/joint_states') >= 1
                and node.count_subscribers('/joint_states') >= subscribers
                and client.service_is_ready()):
            future = client.call_async(SetBool.Request(data=False))
            executor.spin_until_future_complete(future, timeout_sec=5.0)
            return future.done() and future.result().success
    print(f'rig: the nodes did not connect within {timeout:.0f} s', file=sys.stderr)
    return False


def main(argv=None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    use_loopback_profile()
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from std_srvs.srv import SetBool

    rclpy.init(args=['--ros-args'])
    node = rclpy.create_node('blade_rig_console')
    watcher = Watcher(node)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    modules = ['blade_osc.sim_node'] + ([] if args.no_monitor else ['blade_osc.monitor_node'])
    children = [subprocess.Popen(node_command(module, args)) for module in modules]
    if not start_when_connected(node, executor, len(modules), children, SetBool):
        for child in children:
            child.kill()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
        return 1
    interactive = sys.stdout.isatty()
    stopped = []
    signal.signal(signal.SIGINT, lambda *_: stopped.append(True))
    signal.signal(signal.SIGTERM, lambda *_: stopped.append(True))
    next_line = time.monotonic()
    try:
        while not stopped:
            executor.spin_once(timeout_sec=0.05)
            if any(child.poll() is not None for child in children):
                print('\na node exited early; see its messages above', file=sys.stderr)
                break
            if time.monotonic() >= next_line:
                next_line += 0.25 if interactive else 1.0
                print(watcher.status_line(), end='\r' if interactive else '\n', flush=True)
            if args.duration > 0 and watcher.t >= args.duration - 1e-9:
                break
        # Let the sim's last diagnostics (t_end_stop) arrive, but keep the
        # monitor's levels of the run: a paused sim goes STALE by design.
        watcher.frozen = True
        for _ in range(10):
            executor.spin_once(timeout_sec=0.05)
    finally:
        for child in children:
            if child.poll() is None:
                child.send_signal(signal.SIGINT)
        for child in children:
            try:
                child.wait(timeout=5)
            except subprocess.TimeoutExpired:
                child.kill()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    print()
    print(watcher.status_line())
    t_exit = watcher.t_end_stop or 'none (the bead stayed on the rod)'
    print(f'summary: sim time {watcher.t:.3f} s, bead reached the end stop at t = {t_exit}, '
          f'peak |x| = {watcher.peak_x:.4f} m, peak |R_y| = {watcher.peak_r_y:.3f} N, '
          f'worst monitor level {LEVEL_NAMES.get(watcher.worst_level, "?")}')
    codes = [child.returncode for child in children]
    return 0 if all(code in (0, -signal.SIGINT) for code in codes) else 1


if __name__ == '__main__':
    raise SystemExit(main())
