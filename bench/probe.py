"""The benchmark's subscriber process: records what the rig (or a peer)
publishes, and times commands until the state reflects them.

    python bench/probe.py SECONDS [--commands]

Prints one JSON object: receive times and stamps of joint_states, the
wrench count, the simulator's diagnostics values, and command latencies.
"""
import json
import sys
import time

from blade_osc.dds import use_loopback_profile

use_loopback_profile()

import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402

COMMAND_PERIOD = 0.2  # s between commands
TORQUES = (0.3, -0.3)  # alternate brake and drive, so omega stays near omega0


def main():
    seconds = float(sys.argv[1])
    with_commands = '--commands' in sys.argv
    rclpy.init()
    node = rclpy.create_node('blade_bench_probe')
    received, stamps, wrenches, diagnostics, latencies = [], [], [0], [], []
    pending = {}  # expected rotor effort -> send time

    def on_joints(msg):
        now = time.monotonic_ns()
        received.append(now)
        stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
        if pending and msg.effort:
            sent = pending.pop(round(msg.effort[0], 9), None)
            if sent is not None:
                latencies.append((now - sent) * 1e-9)
                pending.clear()

    def on_diagnostics(msg):
        for status in msg.status:
            if status.name == 'blade_sim: simulator':
                diagnostics.append({kv.key: kv.value for kv in status.values})

    node.create_subscription(JointState, 'joint_states', on_joints, 10)
    node.create_subscription(WrenchStamped, 'reaction_wrench',
                             lambda msg: wrenches.__setitem__(0, wrenches[0] + 1), 10)
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 10)
    command = node.create_publisher(Float64, 'brake_torque', 10)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    # Wait for the publisher before the clock starts.
    deadline = time.monotonic() + 30
    while not received and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.01)
    end = time.monotonic() + seconds
    next_command, index = time.monotonic() + COMMAND_PERIOD, 0
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.002)
        if with_commands and time.monotonic() >= next_command:
            torque = TORQUES[index % 2]
            index += 1
            pending.clear()
            # The sim publishes the shaft's net torque J_z omega' = -torque (J_z = 1).
            pending[round(-torque, 9)] = time.monotonic_ns()
            command.publish(Float64(data=torque))
            next_command += COMMAND_PERIOD
    print(json.dumps({'received_ns': received, 'stamps_ns': stamps, 'wrenches': wrenches[0],
                      'diagnostics': diagnostics, 'latencies_s': latencies}))
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()


if __name__ == '__main__':
    main()
