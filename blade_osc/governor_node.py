"""blade_governor: spins the shaft down (or up) as fast as |R_y| <= ry_target
allows (executable `governor`). The control law is in blade_osc/governor.py.

    governor --ros-args -p ry_target:=5.0
    governor --ros-args -p direction:=up -p omega_goal:=4.0

Each joint_states sample (omega, x, xdot) yields one brake_torque command
(reliable, depth 10; > 0 brakes, < 0 drives), so the controller runs at the
simulator's publish_rate in sim time; none before every subscriber the graph
shows has matched (node_runtime.MatchGate), as it would be lost to that one.
reaction_wrench gives the measured R_y, whose peak the governor reports. Once
|omega| has reached omega_goal it logs "done" (unless it braked to rest, or
the goal was met before its first command, it first commands torque 0, which
holds the speed; a brake holds a stopped shaft by itself) and exits with 0;
Ctrl-C exits with 1.

Parameters, read-only (the rig ones default to config/rig.yaml, so
--params-file config/rig.yaml or a scenario file works as for the other nodes):
  ry_target         N      keep |R_y| below this (default: ry_limit, 10)
  margin            -      aim at (1 - margin) ry_target (0.1)
  direction         -      down | up
  omega_goal        rad/s  the speed to reach (0)
  max_brake_torque  N*m    largest |torque| commanded (the simulator refuses more)
  mass, shaft_inertia      the rig's m and J_z, which the law uses
"""
from __future__ import annotations

import sys

from .dds import use_loopback_profile

use_loopback_profile()  # the hard rule: DDS on loopback before rclpy is even imported

import rclpy  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from rclpy.duration import Duration  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402

from .governor import NODE_NAME, GovernorConfig, choose_torque, parameter_defaults  # noqa: E402
from .node_runtime import (ConfigError, MatchGate, declare_checked, run_node,  # noqa: E402
                           shared_parameter_names)


class GovernorNode(Node):
    def __init__(self):
        super().__init__(NODE_NAME)
        # Read-only: the law is set up once from them, and a change accepted
        # but never applied would break the set_parameters contract. The rig's
        # keys (config/rig.yaml, a scenario file) are the other nodes', not typos.
        specs = {name: (default, description, bounds, True)
                 for name, (default, description, bounds) in parameter_defaults().items()}
        declare_checked(self, specs, known_elsewhere=shared_parameter_names())
        values = {name: self.get_parameter(name).value for name in specs}
        try:
            self.config = GovernorConfig(
                mass=values['mass'], shaft_inertia=values['shaft_inertia'],
                max_torque=values['max_brake_torque'], ry_target=values['ry_target'],
                margin=values['margin'], direction=values['direction'],
                omega_goal=values['omega_goal'])
        except ValueError as error:
            raise ConfigError(str(error)) from None
        self.done = False
        self.last_stamp = None  # sim time of the previous joint_states sample, s
        self.peak_ry = 0.0  # N, measured
        self.commands = 0
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.publisher = self.create_publisher(Float64, 'brake_torque', reliable)
        self.match_gate = MatchGate(self, self.publisher)
        self.create_subscription(JointState, 'joint_states', self._on_joints, reliable)
        self.create_subscription(WrenchStamped, 'reaction_wrench', self._on_wrench, reliable)
        c = self.config
        self.get_logger().info(
            f'spin {c.direction} to |omega| = {c.omega_goal:g} rad/s with |R_y| <= '
            f'{(1 - c.margin) * c.ry_target:g} N (target {c.ry_target:g} N, margin '
            f'{c.margin:g}), |torque| <= {c.max_torque:g} N*m')

    def _on_wrench(self, msg: WrenchStamped) -> None:
        self.peak_ry = max(self.peak_ry, abs(msg.wrench.force.y))

    def _on_joints(self, msg: JointState) -> None:
        if self.done:
            return
        try:
            rotor, bead = msg.name.index('rotor_joint'), msg.name.index('bead_joint')
            omega, x, xdot = msg.velocity[rotor], msg.position[bead], msg.velocity[bead]
        except (ValueError, IndexError):
            self.get_logger().warning('joint_states without rotor_joint and bead_joint',
                                      throttle_duration_sec=5.0)
            return
        t = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        period = t - self.last_stamp if self.last_stamp is not None else 0.0
        self.last_stamp = t
        if self.config.reached(omega):
            self._finish(t, omega)
            return
        if not period > 0.0:
            # The first sample, or sim time went back (a reset): the period,
            # which caps the torque so that omega lands on the goal instead of
            # running past it, is known from the next sample on.
            return
        if not self.match_gate.open():
            return  # a command now would be lost to a subscriber not matched yet
        torque = choose_torque(self.config, omega, x, xdot, period)
        self.publisher.publish(Float64(data=float(torque)))
        self.commands += 1

    def _finish(self, t: float, omega: float) -> None:
        self.done = True
        final = self.config.final_torque()
        # Only after commands of its own: a goal met by the first sample
        # leaves the command in force (the brake law, or another node's) as it was.
        if final is not None and self.commands:
            self.publisher.publish(Float64(data=final))
        acked = self.publisher.wait_for_all_acked(Duration(seconds=5.0))
        self.get_logger().info(
            f'done: |omega| = {abs(omega):.4f} rad/s at t = {t:.3f} s after {self.commands} '
            f'commands; peak |R_y| = {self.peak_ry:.3f} N (target {self.config.ry_target:g} N)'
            + ('' if acked else '; the last command was not acknowledged'))
        rclpy.try_shutdown()  # ends run_node's spin: exit code 0


def main(args=None):
    nodes = []

    def governor():  # its __name__ prefixes a ConfigError message
        nodes.append(GovernorNode())
        return nodes[-1]

    code = run_node(governor, args)
    if code == 0 and not (nodes and nodes[0].done):
        print('governor: interrupted before reaching omega_goal', file=sys.stderr)
        code = 1
    raise SystemExit(code)


if __name__ == '__main__':
    main()
