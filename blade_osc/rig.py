"""`rig`: the whole rig from one command, for a quick look without ROS tooling.

Starts the simulator, the monitor, the recorder and the command player as
processes of their own (as a launch file would), watches the rig's topics
from a console node, prints a live status line (sim time, x, R_y, omega, the
monitor's level) and, at the end, a summary (end-stop time, peak |x| and
|R_y|, the worst monitor level) with the paths of the bag and of its figure.

    rig                                   # transient I (config/rig.yaml), 10 s, recorded
    rig --scenario transient_iv           # one of the paper's scenarios, for its duration
    rig --profile omega_steps --topic omega_cmd   # a profile of config/profiles/ instead
    rig --duration 0 --no-record          # run until Ctrl-C, nothing written
    rig -o runs/mine --real-time-factor 5

Each run writes into its own directory (default runs/<scenario>-<date>-<time>/):
bag/ (rosbag2, MCAP: joint_states, reaction_wrench, /diagnostics, /clock) and
figure.png (`plot` of the bag with the scenario's closed form). On a full ROS 2
install `ros2 launch blade_osc rig.launch.py` starts the sim and the monitor.
"""
from __future__ import annotations

import argparse
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

from .dds import use_loopback_profile
from .safety import LEVEL_NAMES
from .scenarios import config_dir, load_scenario, read_ros_parameters, scenario_names

DEFAULT_SCENARIO = 'transient_i'  # what config/rig.yaml holds
UNPAUSE_RESEND_AFTER = 2.0  # s without a reply to ~/pause(false) before it is sent again


def parse_args(argv):
    parser = argparse.ArgumentParser(prog='rig', description=__doc__.split('\n\n')[0])
    parser.add_argument('--scenario', choices=scenario_names(), default=DEFAULT_SCENARIO,
                        help=f'the paper\'s scenario to run and play (default {DEFAULT_SCENARIO})')
    parser.add_argument('--profile', metavar='FILE',
                        help='play this profile (config/profiles name or CSV path) instead of '
                        'the scenario\'s brake torque; needs --topic')
    parser.add_argument('--topic', choices=('brake_torque', 'omega_cmd'),
                        help='the command topic of --profile')
    parser.add_argument('--duration', type=float,
                        help='sim time to run, s (0: until Ctrl-C; default: the scenario\'s)')
    parser.add_argument('--real-time-factor', type=float, default=1.0,
                        help='sim seconds per wall-clock second (default 1)')
    parser.add_argument('-o', '--output', type=Path,
                        help='run directory to create (default runs/<scenario>-<date>-<time>)')
    parser.add_argument('--no-record', action='store_true', help='no bag and no figure')
    parser.add_argument('--no-monitor', action='store_true', help='run without the monitor')
    parser.add_argument('--no-player', action='store_true',
                        help='play nothing: the sim keeps the parameters\' brake torque')
    args = parser.parse_args(argv)
    if (args.profile is None) != (args.topic is None):
        parser.error('--profile and --topic go together')
    if args.duration is None:
        args.duration = load_scenario(args.scenario).duration
    if args.duration < 0 or not math.isfinite(args.duration):
        parser.error(f'--duration {args.duration}: must be a finite number >= 0 s')
    # On the sim's step grid, where it ends (a whole number of steps): the
    # console and the player then see that time itself (2.5554 s ends at 2.555).
    rate = read_ros_parameters(config_dir() / 'rig.yaml')['integration_rate']
    args.duration = round(args.duration * rate) / rate
    if not (math.isfinite(args.real_time_factor) and 0.01 <= args.real_time_factor <= 1000):
        parser.error(f'--real-time-factor {args.real_time_factor}: must be in [0.01, 1000]')
    if args.output is None:
        args.output = Path('runs') / f'{args.scenario}-{time.strftime("%Y%m%d-%H%M%S")}'
    if not args.no_record and args.output.exists():
        parser.error(f'{args.output} exists already: choose a new run directory')
    return args


def node_commands(args) -> dict[str, list[str]]:
    """The processes of the rig, by name, as `ros2 run` would start them."""
    python = sys.executable
    scenario = ['--params-file', str(config_dir() / 'scenarios' / f'{args.scenario}.yaml')]
    # Every node reads config/rig.yaml for its defaults; the scenario file overrides.
    # The sim starts paused until every subscriber is connected, so all see t = 0.
    commands = {'sim': [python, '-m', 'blade_osc.sim_node', '--ros-args', *scenario,
                        '-p', 'start_paused:=true', '-p', f'duration:={args.duration}',
                        '-p', f'real_time_factor:={args.real_time_factor}']}
    if not args.no_monitor:
        commands['monitor'] = [python, '-m', 'blade_osc.monitor_node', '--ros-args', *scenario]
    if not args.no_record:
        commands['record'] = [python, '-m', 'blade_osc.record_node', '-o',
                              str(args.output / 'bag')]
    if not args.no_player:
        source = (['--profile', args.profile, '--topic', args.topic] if args.profile
                  else ['--scenario', args.scenario])
        # A run shorter than the profile ends its play too (0: until Ctrl-C).
        until = ['--until', f'{args.duration!r}'] if args.duration > 0 else []
        commands['player'] = [python, '-m', 'blade_osc.player_node', *source, *until]
    return commands


def expected_subscribers(names) -> dict[str, int]:
    """Subscriptions that must exist before t = 0 (the console's own included)."""
    recorded = 'record' in names
    return {'/joint_states': 1 + ('monitor' in names) + recorded,
            '/reaction_wrench': 1 + ('monitor' in names) + recorded,
            '/clock': ('player' in names) + recorded}


class Watcher:
    """Subscribes to what the rig publishes and keeps what the summary needs."""

    def __init__(self, node, no_monitor: bool = False):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import WrenchStamped
        from rclpy.qos import qos_profile_sensor_data
        from sensor_msgs.msg import JointState
        self.no_monitor = no_monitor  # the rig runs without one
        self.t = math.nan  # the latest joint_states stamp, s
        self.shown_t = self.x = self.omega = self.r_y = math.nan  # of the status line
        # The latest samples of each stream by stamp, so that the status line
        # shows x and R_y of one instant (they arrive separately, either first).
        self._joints_at, self._r_y_at = {}, {}
        self.peak_r_y = 0.0
        self.peak_x = 0.0
        # (t, |R_y|) at each new high since the start or a reset, for the peak up
        # to the end stop once the sim says when that was (its diagnostics come later).
        self._r_y_highs = []
        self._last_wrench_t = -math.inf
        self.levels = {}  # status name -> level
        self.worst_level = 0
        self.live_statuses = set()  # statuses that have reported anything but STALE
        self.t_end_stop = ''
        self.sim_message = ''
        self.sim_values = {}  # the sim's latest diagnostics values
        self.frozen = False  # True once the run is over: levels no longer count
        self.started = False  # set once the sim is unpaused
        self.sim_stopped = False  # the sim said it paused (duration) or halted
        node.create_subscription(JointState, 'joint_states', self._on_joints,
                                 qos_profile_sensor_data)
        node.create_subscription(WrenchStamped, 'reaction_wrench', self._on_wrench,
                                 qos_profile_sensor_data)
        node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, 10)

    def _on_joints(self, msg):
        self.t = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        self.peak_x = max(self.peak_x, abs(msg.position[1]))
        self._keep(self._joints_at, msg.header.stamp, (self.t, msg.position[1], msg.velocity[0]))

    def _on_wrench(self, msg):
        r_y = abs(msg.wrench.force.y)
        self.peak_r_y = max(self.peak_r_y, r_y)
        t = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        if t < self._last_wrench_t:
            self._r_y_highs.clear()  # sim time went back: a ~/reset
        self._last_wrench_t = t
        if not self._r_y_highs or r_y > self._r_y_highs[-1][1]:
            self._r_y_highs.append((t, r_y))
        self._keep(self._r_y_at, msg.header.stamp, msg.wrench.force.y)

    def peak_r_y_until(self, t_end: float) -> float:
        """The peak |R_y| of the samples seen up to t_end since the start or reset."""
        return max((r_y for t, r_y in self._r_y_highs if t <= t_end), default=0.0)

    def _keep(self, samples: dict, stamp, value) -> None:
        key = stamp.sec * 1_000_000_000 + stamp.nanosec
        if samples and key < max(samples):
            # Sim time went back (the sim's ~/reset): the run starts afresh.
            self._joints_at.clear()
            self._r_y_at.clear()
        samples[key] = value
        if len(samples) > 100:
            del samples[min(samples)]
        if not self._joints_at:
            return
        latest = max(self._joints_at)
        both = self._joints_at.keys() & self._r_y_at.keys()
        common = max(both) if both else None
        # The latest instant with both; if reaction_wrench lags by more than
        # 0.1 s of sim time (lost, or stopped), the latest state without it.
        if common is not None and latest - common <= 100_000_000:
            (self.shown_t, self.x, self.omega), self.r_y = (self._joints_at[common],
                                                            self._r_y_at[common])
        else:
            (self.shown_t, self.x, self.omega), self.r_y = self._joints_at[latest], math.nan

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
                # (t > 0: not a "paused" sent before the start that arrives late)
                if self.started and self.t > 0 and status.message.startswith(('paused',
                                                                              'halted')):
                    self.sim_stopped = True
                self.sim_values = {kv.key: kv.value for kv in status.values}
                self.t_end_stop = self.sim_values.get('t_end_stop', self.t_end_stop)

    def monitor_level(self) -> str:
        """The worst level of the monitor's statuses that have judged data
        ('waiting' before any has: their STALE then is start-up, as for the
        summary's worst level)."""
        levels = [level for name, level in self.levels.items()
                  if name.startswith('blade_monitor') and name in self.live_statuses]
        return LEVEL_NAMES.get(max(levels), '?') if levels else 'waiting'

    def status_line(self) -> str:
        """The latest instant both streams have reached: t, x, R_y, omega."""
        monitor = 'none' if self.no_monitor else self.monitor_level()
        return (f't = {self.shown_t:7.3f} s   x = {self.x:+.4f} m   R_y = {self.r_y:+8.3f} N   '
                f'omega = {self.omega:6.3f} rad/s   monitor: {monitor}')


def writers_matched(sim_values: dict, subscribers: dict) -> bool:
    """Whether the sim's diagnostics say each of its writers has matched the
    subscriptions expected on its topic ({topic: count}; a topic the sim does
    not publish, e.g. /clock with publish_clock off, is not waited for)."""
    for topic, count in subscribers.items():
        matched = sim_values.get('subscribers_' + topic.lstrip('/'), '')
        if matched and int(matched) < count:
            return False
    return 'subscribers_joint_states' in sim_values


def start_when_connected(node, executor, subscribers, children, SetBool,
                         timeout: float = 30.0, stop_requested=lambda: False,
                         sim_values=lambda: None) -> bool:
    """Wait until the sim publishes, every topic has its subscribers
    ({topic: count}) in the ROS graph and, if `sim_values()` gives the sim's
    diagnostics values, its writers have matched them in DDS (the graph can
    show a subscription before the writer has matched it, and a sample
    published in between would not reach it); then unpause the sim."""
    client = node.create_client(SetBool, '/blade_sim/pause')
    deadline = time.monotonic() + timeout
    pending, sent_at, sent = None, 0.0, 0
    while time.monotonic() < deadline and not stop_requested():
        executor.spin_once(timeout_sec=0.05)
        if any(child.poll() is not None for child in children):
            print('rig: a node failed to start; see its messages above', file=sys.stderr)
            return False
        if pending is not None:
            if pending.done():
                result = pending.result()
                # A resend refused because the run already halted or reached
                # its duration: the first one was taken, and the run is over.
                if result.success or (sent > 1 and result.message.startswith(
                        ('refused: halted', 'refused: at the duration'))):
                    return True
                print(f'rig: the sim refused to start: {result.message}', file=sys.stderr)
                return False
            if time.monotonic() - sent_at < UNPAUSE_RESEND_AFTER:
                continue
            # No reply: the sim may have acted on it but dropped the reply
            # (rmw_fastrtps waits only 100 ms for this client's reply reader to
            # match). pause(false) does nothing more when sent again.
            client.remove_pending_request(pending)
            pending = None
        values = sim_values()
        if (node.count_publishers('/joint_states') >= 1
                and all(node.count_subscribers(topic) >= count
                        for topic, count in subscribers.items())
                and (values is None or writers_matched(values, subscribers))
                and client.service_is_ready()):
            pending, sent_at = client.call_async(SetBool.Request(data=False)), time.monotonic()
            sent += 1
    if stop_requested():
        return False
    if sent:
        print(f'rig: the sim did not answer ~/pause(false) ({sent} sent) within {timeout:.0f} s',
              file=sys.stderr)
    else:
        print(f'rig: the nodes did not connect within {timeout:.0f} s', file=sys.stderr)
    return False


def stop_processes(children: dict) -> set[str]:
    """SIGINT (Ctrl-C) to each, the recorder first so its bag closes while the
    others still run; SIGKILL after 10 s. The names of those still running."""
    interrupted = set()
    for name in sorted(children, key=lambda name: name != 'record'):
        child = children[name]
        if child.poll() is None:
            interrupted.add(name)
            child.send_signal(signal.SIGINT)
            try:
                child.wait(timeout=10)
            except subprocess.TimeoutExpired:
                child.kill()
                child.wait()
    return interrupted


def bag_summary(bag: Path, t_end_stop: float = math.inf) -> tuple[float, float, float, float]:
    """Peak |x| and |R_y| of every recorded sample, the latest joint_states
    stamp (sim time, s), and the peak |R_y| up to t_end_stop (the bead held
    on the stop after it: then the interlock's brake sets R_y)."""
    from .record import read_bag
    peak_x = peak_r_y = peak_r_y_on_rod = t_last = 0.0
    for topic, _, _, msg in read_bag(bag, ['/joint_states', '/reaction_wrench']):
        t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        if topic == '/joint_states':
            peak_x = max(peak_x, abs(msg.position[1]))
            t_last = max(t_last, t)
        else:
            peak_r_y = max(peak_r_y, abs(msg.wrench.force.y))
            if t <= t_end_stop:
                peak_r_y_on_rod = max(peak_r_y_on_rod, abs(msg.wrench.force.y))
    return peak_x, peak_r_y, t_last, peak_r_y_on_rod


def run_label(args) -> str:
    return args.scenario + (f' with the profile {args.profile} on {args.topic}'
                            if args.profile else '')


def figure_model(args) -> str | None:
    """The scenario whose closed form the figure may show: none when a profile
    drove the shaft, as the scenario's brake law then is not what ran."""
    return None if args.profile else args.scenario


def draw_figure(args) -> Path | None:
    """The paper's panels of the recorded run, with the scenario's closed form
    where it is the model of the run."""
    from .plot import build, write_png
    path = args.output / 'figure.png'
    try:
        fig, _ = build(str(args.output / 'bag'), figure_model(args),
                       half_length=load_scenario(args.scenario).params.half_length)
    except (ValueError, FileNotFoundError) as error:
        print(f'rig: no figure: {error}', file=sys.stderr)
        return None
    write_png(fig, path)
    return path


def main(argv=None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    use_loopback_profile()
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from std_srvs.srv import SetBool

    if not args.no_record:
        args.output.mkdir(parents=True)
    rclpy.init(args=['--ros-args'])
    node = rclpy.create_node('blade_rig_console')
    watcher = Watcher(node, no_monitor=args.no_monitor)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    commands = node_commands(args)
    # Each child in a session of its own: a Ctrl-C at the terminal reaches
    # only this console, which stops the recorder first, then the others.
    children = {name: subprocess.Popen(command, start_new_session=True)
                for name, command in commands.items()}
    stopped, interrupted = [], set()
    interactive, last_line = sys.stdout.isatty(), None
    signal.signal(signal.SIGINT, lambda *_: stopped.append(True))
    signal.signal(signal.SIGTERM, lambda *_: stopped.append(True))
    try:
        if not start_when_connected(node, executor, expected_subscribers(commands),
                                    list(children.values()), SetBool,
                                    stop_requested=lambda: bool(stopped),
                                    sim_values=lambda: watcher.sim_values):
            return 1
        watcher.started = True
        next_line = time.monotonic()
        while not stopped:
            executor.spin_once(timeout_sec=0.05)
            # The player exits by itself (0) once its profile is played.
            failed = [name for name, child in children.items()
                      if child.poll() is not None and not (name == 'player'
                                                           and child.returncode == 0)]
            if failed:
                print(f'\nrig: {", ".join(failed)} exited early; see its messages above',
                      file=sys.stderr)
                break
            if time.monotonic() >= next_line:
                next_line += 0.25 if interactive else 1.0
                last_line = watcher.status_line()
                print(last_line, end='\r' if interactive else '\n', flush=True)
            if args.duration > 0 and watcher.t >= args.duration - 1e-9:
                break
            if watcher.sim_stopped:  # its duration, or a halt (the last sample may be lost)
                break
        # Let the sim's last diagnostics (t_end_stop) arrive, but keep the
        # monitor's levels of the run: a paused sim goes STALE by design.
        watcher.frozen = True
        for _ in range(10):
            executor.spin_once(timeout_sec=0.05)
    finally:
        interrupted = stop_processes(children)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    # The final state, on the line of the last live one (a terminal) or
    # after it (a log), unless that already showed it.
    final = watcher.status_line()
    if interactive:
        print(f'\r{final}\x1b[K')  # (erase what a longer live line left)
    elif final != last_line:
        print(final)
    t_exit = watcher.t_end_stop or 'none (the bead stayed on the rod)'
    # The console's best-effort view may miss samples; the bag has them all, and
    # after a Ctrl-C more of them than the console saw (the sim runs on while the
    # recorder drains): the summary's time and peaks are then the bag's.
    sim_time, peak_x, peak_r_y = watcher.t, watcher.peak_x, watcher.peak_r_y
    t_end_stop = float(watcher.t_end_stop) if watcher.t_end_stop else math.inf
    peak_on_rod = watcher.peak_r_y_until(t_end_stop)
    on_rod = ''
    if not args.no_record:
        peak_x, peak_r_y, recorded, peak_on_rod = bag_summary(args.output / 'bag', t_end_stop)
        if math.isnan(sim_time) or recorded > sim_time:  # NaN: the console saw no sample
            sim_time = recorded
    if watcher.t_end_stop:
        # After the stop the bead is held at L while the interlock brakes
        # (R_y = m omega' L): the model's peak is the one before.
        on_rod = f' ({peak_on_rod:.3f} N up to the end stop)'
    level = ('none (no monitor)' if args.no_monitor
             else LEVEL_NAMES.get(watcher.worst_level, '?'))
    print(f'summary: {run_label(args)}, sim time {sim_time:.3f} s, bead reached the end stop at '
          f't = {t_exit}, peak |x| = {peak_x:.4f} m, peak |R_y| = {peak_r_y:.3f} N{on_rod}, '
          f'worst monitor level {level}')
    if not args.no_record:
        print(f'bag: {args.output / "bag"}')
        figure = draw_figure(args)
        if figure is not None:
            print(f'figure: {figure}')
    # A player stopped because the run ended before its profile did is no failure.
    codes = {name: child.returncode for name, child in children.items()
             if not (name == 'player' and name in interrupted)}
    return 0 if all(code in (0, -signal.SIGINT) for code in codes.values()) else 1


if __name__ == '__main__':
    raise SystemExit(main())
