"""The benchmark's subscriber process: records what the rig (or a peer)
publishes, and times commands until the state reflects them.

    python bench/probe.py SECONDS [--commands] [--executor events|single]

Prints one JSON object: receive times and stamps of joint_states, the
wrench count, the simulator's diagnostics values, and command latencies.

It is kept cheap, because on two cores it competes with what it measures:
joint_states and reaction_wrench arrive as raw CDR (no Python message is
built) and only the stamp and the rotor effort are read out of the bytes.
"""
import argparse
import json
import struct
import time

from blade_osc.dds import use_loopback_profile

use_loopback_profile()

import rclpy  # noqa: E402
import rclpy.clock  # noqa: E402
import rclpy.task  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402

from blade_osc.node_runtime import make_executor  # noqa: E402

# s between commands: 0.3 ms off a multiple of the 1 ms publish period, so the
# commands land at ten evenly spread phases of it (a multiple would time one
# phase only, set by when the processes happened to start).
COMMAND_PERIOD = 0.2003
TORQUES = (0.3, -0.3)  # alternate brake and drive, so omega stays near omega0
STAMP = struct.Struct('<iI')  # header.stamp, right after the 4-byte CDR encapsulation
# effort is the last field of a JointState: its three float64 are the last 24 bytes.
ROTOR_EFFORT = struct.Struct('<d')


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument('seconds', type=float)
    parser.add_argument('--commands', action='store_true')
    parser.add_argument('--executor', default='events')
    options = parser.parse_args()
    rclpy.init()
    node = rclpy.create_node('blade_bench_probe')
    received, stamps, wrenches, diagnostics, latencies = [], [], [0], [], []
    pending = {}  # expected rotor effort -> send time
    window = {}

    def on_joints(cdr):
        now = time.monotonic_ns()
        received.append(now)
        sec, nanosec = STAMP.unpack_from(cdr, 4)
        stamps.append(sec * 1_000_000_000 + nanosec)
        if pending:
            sent = pending.pop(round(ROTOR_EFFORT.unpack_from(cdr, len(cdr) - 24)[0], 9), None)
            if sent is not None:
                latencies.append((now - sent) * 1e-9)
                pending.clear()
        if 'end' not in window:  # the window starts at the first message
            window['end'] = time.monotonic() + options.seconds

    def on_wrench(cdr):
        wrenches[0] += 1

    def on_diagnostics(msg):
        for status in msg.status:
            if status.name == 'blade_sim: simulator':
                diagnostics.append({kv.key: kv.value for kv in status.values})

    index = [0]

    def send_command():
        if not options.commands or 'end' not in window:
            return
        torque = TORQUES[index[0] % 2]
        index[0] += 1
        pending.clear()
        # The sim publishes the shaft's net torque J_z omega' = -torque (J_z = 1).
        pending[round(-torque, 9)] = time.monotonic_ns()
        command.publish(Float64(data=torque))

    node.create_subscription(JointState, 'joint_states', on_joints, 10, raw=True)
    node.create_subscription(WrenchStamped, 'reaction_wrench', on_wrench, 10, raw=True)
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 10)
    command = node.create_publisher(Float64, 'brake_torque', 10)
    steady = rclpy.clock.Clock(clock_type=rclpy.clock.ClockType.STEADY_TIME)
    node.create_timer(COMMAND_PERIOD, send_command, clock=steady)
    executor = make_executor(options.executor)
    executor.add_node(node)
    never = rclpy.task.Future()
    give_up = time.monotonic() + 30  # no publisher at all
    while time.monotonic() < window.get('end', give_up):
        executor.spin_until_future_complete(never, timeout_sec=0.05)
    print(json.dumps({'received_ns': received, 'stamps_ns': stamps, 'wrenches': wrenches[0],
                      'diagnostics': diagnostics, 'latencies_s': latencies}))
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()


if __name__ == '__main__':
    main()
