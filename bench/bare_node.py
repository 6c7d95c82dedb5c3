"""The benchmark's floor: a bare rclpy process with a 1 kHz steady timer that
publishes the same two messages as the simulator (joint_states and
reaction_wrench), with no physics. A brake_torque command shows in the next
tick's rotor effort (-torque, as the sim's J_z omega' with J_z = 1), so the
probe times the floor's command -> state latency as it times the sim's: the
wait for the next tick and the delivery both ways, nothing else.

    python bench/bare_node.py events|single [messages|cdr]

`messages` fills and publishes Python messages, as a plain rclpy node does;
`cdr` publishes patched CDR bytes, as the simulator does (cdr_template.py).
"""
import sys

from blade_osc.dds import use_loopback_profile

use_loopback_profile()

import rclpy  # noqa: E402
import rclpy.clock  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from rclpy.node import Node  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402

from blade_osc.cdr_template import CdrTemplate  # noqa: E402
from blade_osc.node_runtime import make_executor, spin, tighten_timer_slack  # noqa: E402
from blade_osc.sim_node import fill_joint_state, fill_reaction_wrench  # noqa: E402


class Bare(Node):
    def __init__(self, publish_cdr: bool):
        super().__init__('blade_bench_bare')
        self.joints = self.create_publisher(JointState, 'joint_states', 10)
        self.wrench = self.create_publisher(WrenchStamped, 'reaction_wrench', 10)
        self.joint_msg = JointState(name=['rotor_joint', 'bead_joint', 'lift_joint'])
        self.wrench_msg = WrenchStamped()
        self.joint_cdr = CdrTemplate(JointState, fill_joint_state, 9)
        self.wrench_cdr = CdrTemplate(WrenchStamped, fill_reaction_wrench, 2)
        self.count = 0
        self.rotor_effort = 0.0
        self.create_subscription(Float64, 'brake_torque', self.on_brake_torque, 10)
        self.create_timer(1e-3, self.tick_cdr if publish_cdr else self.tick,
                          clock=rclpy.clock.Clock(clock_type=rclpy.clock.ClockType.STEADY_TIME))

    def on_brake_torque(self, msg):
        self.rotor_effort = -msg.data

    def tick(self):
        self.count += 1
        self.joint_msg.header.stamp.nanosec = (self.count % 1000) * 1_000_000
        self.joint_msg.header.stamp.sec = self.count // 1000
        self.joint_msg.position = [0.0, 0.0, 0.0]
        self.joint_msg.velocity = [0.0, 0.0, 0.0]
        self.joint_msg.effort = [self.rotor_effort, 0.0, 0.0]
        self.joints.publish(self.joint_msg)
        self.wrench_msg.header.stamp = self.joint_msg.header.stamp
        self.wrench.publish(self.wrench_msg)

    def tick_cdr(self):
        self.count += 1
        sec, nanosec = divmod(self.count * 1_000_000, 1_000_000_000)
        self.joints.publish(self.joint_cdr.pack(sec, nanosec,
                                                (0.0,) * 6 + (self.rotor_effort, 0.0, 0.0)))
        self.wrench.publish(self.wrench_cdr.pack(sec, nanosec, (0.0, 0.0)))


def main():
    # The sim's wake-up thread sleeps with a 1 ns timer slack; threads inherit
    # it, so the executor's timer thread here, started after, does too.
    tighten_timer_slack()
    rclpy.init()
    node = Bare(publish_cdr=sys.argv[2:3] == ['cdr'])
    executor = make_executor(sys.argv[1])
    executor.add_node(node)
    try:
        spin(executor)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
