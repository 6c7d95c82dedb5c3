"""blade_player: plays a command profile onto the rig in sim time (executable `player`).

    player --scenario transient_iv                       # the scenario's brake torque
    player --profile omega_steps --topic omega_cmd       # config/profiles/omega_steps.csv
    player --profile my.csv --topic brake_torque --ros-args -r __ns:=/rig1

Time is the simulator's: the node follows /clock (the same source as
use_sim_time), and the profile's t = 0 is the first /clock sample it receives,
so a sim started paused plays from its own t = 0. Nothing is published before
every subscriber of the command topic has matched (a command sent before would
be lost to it): the point in force then goes out at once. A subscriber DDS
cannot match (an incompatible QoS) is given up on after MATCH_GRACE, with a
warning. Each point is published once, when its time has come (the simulator
keeps the last command), on the relative topic brake_torque or omega_cmd
(reliable, depth 10). After the last point and the profile's end it logs
"done", waits until the simulator has acknowledged the commands and exits
with 0; Ctrl-C before that exits with 1. If sim time goes back (the sim's
~/reset), play starts again from the start. The value in force is sent again
every `resend_period` s of sim time (parameter, default 0.1; 0: only when it
changes), so that a simulator with a command_timeout keeps obeying; a repeated
command changes nothing else. The profile formats are described in
blade_osc/player.py.
"""
from __future__ import annotations

import argparse
import sys

from .dds import use_loopback_profile

use_loopback_profile()  # the hard rule: DDS on loopback before rclpy is even imported

import rclpy  # noqa: E402
from rclpy.duration import Duration  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.utilities import remove_ros_args  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402

from .node_runtime import MatchGate, declare_checked, run_node  # noqa: E402
from .player import (PARAMETERS, TOPICS, Profile, load_profile, played_until,  # noqa: E402
                     scenario_profile, stamp_ns, to_ns)
from .scenarios import scenario_names  # noqa: E402

ACK_TIMEOUT = 5.0  # s (wall): how long to wait for the simulator to acknowledge the last command
MATCH_GRACE = 1.0  # s (wall): how long to hold the commands for a subscriber not matched


class PlayerNode(Node):
    def __init__(self, profile: Profile, **kwargs):
        super().__init__('blade_player', **kwargs)
        self.profile = profile
        self.start = None  # sim time of the first /clock sample, ns
        self.sent = -1  # index of the last point published
        self.done = False
        self.last_time = None  # sim time of the latest /clock sample, ns
        self.sent_at = None  # sim time of the last publication, ns
        self.published = 0  # commands published, resends included (logged at the end)
        # Re-sending the value in force keeps a simulator with a command
        # timeout (a dead-man's switch) obeying; a repeat changes nothing else.
        # Declared with its range, so a wrong type, a NaN or a negative value
        # stops the start (exit 2, the key named) instead of turning the
        # resends off. The player takes a params file shared by the rig's
        # nodes whole: their keys are not its business.
        declare_checked(self, {'resend_period': (
            PARAMETERS['resend_period'], 'repeat the value in force this often, s of sim '
            'time (0: only when it changes)', (0.0, 3600.0), False)},
            known_elsewhere=set(getattr(self, '_parameter_overrides', {})))
        self.resend_ns = to_ns(self.get_parameter('resend_period').value)
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.publisher = self.create_publisher(Float64, profile.topic, reliable)
        self.match_gate = MatchGate(self, self.publisher, MATCH_GRACE)
        # Best effort, as rclpy's TimeSource and rclcpp's ClockQoS read /clock: it
        # matches the sim's reliable writer and a best-effort one alike (rosbag2's
        # play --clock, other simulators), which a reliable reader would not.
        clock_qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
        self.create_subscription(Clock, '/clock', self._on_clock, clock_qos)
        unit = TOPICS[profile.topic][0]
        self.get_logger().info(
            f'waiting for /clock to play {len(profile.times)} point(s) onto '
            f'{self.publisher.topic_name} ({unit}) over {profile.end:g} s of sim time')

    def _on_clock(self, msg: Clock) -> None:
        if self.done:
            return
        now_ns = stamp_ns(msg.clock.sec, msg.clock.nanosec)
        now = now_ns * 1e-9  # s, for the log
        if self.start is None or now_ns < self.last_time:
            if self.start is not None:
                self.get_logger().warning(f'sim time went back to {now:.3f} s: playing again')
            self.start, self.sent = now_ns, -1
            self.get_logger().info(f'playing from t = {now:.3f} s')
        self.last_time = now_ns
        if self.sent < 0 and not self.match_gate.open():
            return  # held: the point due once they have matched goes out then
        elapsed_ns = now_ns - self.start
        index = self.profile.due(elapsed_ns)
        if index > self.sent:
            # Points that fell due together: only the newest matters to the sim.
            value = self.profile.values[index]
            self.publisher.publish(Float64(data=value))
            self.sent, self.sent_at = index, now_ns
            self.published += 1
            self.get_logger().info(f'{self.profile.topic} = {value:g} at t = {now:.3f} s')
        elif index >= 0 and 0 < self.resend_ns <= now_ns - self.sent_at:
            self.publisher.publish(Float64(data=self.profile.values[index]))
            self.sent_at = now_ns
            self.published += 1
        if self.sent == len(self.profile.times) - 1 and self.profile.ended(elapsed_ns):
            self.done = True
            acked = self.publisher.wait_for_all_acked(Duration(seconds=ACK_TIMEOUT))
            self.get_logger().info(
                f'done: profile played from t = {self.start * 1e-9:.3f} to {now:.3f} s, '
                f'{self.published} commands published'
                + ('' if acked else ' (the last command was not acknowledged)'))
            rclpy.try_shutdown()  # ends run_node's spin: exit code 0


def parse_args(argv):
    # The module docstring as the description, as the ROS nodes' --help prints
    # theirs: what the player subscribes to and publishes, and when.
    parser = argparse.ArgumentParser(
        prog='player', description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog='ROS arguments go after --ros-args: -p resend_period:=0.1, -r __ns:=/rig1.')
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument('--scenario', choices=scenario_names(),
                        help="a paper scenario: its constant brake torque for its duration")
    source.add_argument('--profile', metavar='FILE',
                        help='CSV of "t, value" lines (a path, or a name in config/profiles)')
    parser.add_argument('--topic', choices=sorted(TOPICS),
                        help='the command topic of --profile: brake_torque (N*m) or omega_cmd '
                        '(rad/s); required with --profile')
    parser.add_argument('--until', type=float, metavar='SECONDS',
                        help='end play this long after its start (the first /clock sample) if '
                        'the profile lasts longer: a run shorter than the profile (the rig '
                        'passes its --duration)')
    options = parser.parse_args(argv)
    try:
        if options.scenario:
            if options.topic not in (None, 'brake_torque'):
                parser.error('a scenario plays brake_torque')
            profile = scenario_profile(options.scenario)
        else:
            if options.topic is None:
                parser.error('--profile needs --topic brake_torque or --topic omega_cmd')
            profile = load_profile(options.profile, options.topic)
        return profile if options.until is None else played_until(profile, options.until)
    except ValueError as error:
        parser.error(str(error))


def main(args=None):
    argv = list(sys.argv if args is None else args)
    profile = parse_args(remove_ros_args(argv)[1:])
    nodes = []

    def player():  # its __name__ prefixes a ConfigError message
        nodes.append(PlayerNode(profile))
        return nodes[-1]

    code = run_node(player, argv)
    if code == 0 and not (nodes and nodes[0].done):
        node = nodes[0] if nodes else None
        sent = node.sent + 1 if node else 0
        print(f'player: interrupted before the end ({sent} of {len(profile.times)} point(s) '
              'sent)', file=sys.stderr)
        code = 1
    raise SystemExit(code)


if __name__ == '__main__':
    main()
