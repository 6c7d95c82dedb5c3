"""The faster-than-real-time series' peer with the sim's load: a bare rclpy
process whose wake-up thread (the sim's own WakeupThread, at the sim's
period) computes for the sim's median work time less its publishes, in
place of the physics, then publishes what the sim publishes per wake-up
(SAMPLES joint_states, reaction_wrench and /clock CDR samples, the sim's
QoS) to the same probe, in the sim's order. It counts missed slots and work
overruns by the sim's criteria: how often this machine stalls a loop with
the sim's duty cycle, its publishes and a subscriber taking them, with no
physics and no simulator.

    python bench/loaded_floor.py SECONDS PERIOD_S SAMPLES WORK_S [REALTIME_PRIORITY]

It waits for its joint_states to match a subscriber (up to 30 s), calibrates
its publish time for 1 s, counts the wake-ups of SECONDS / PERIOD_S deadlines
(as timer_floor.py its slots), and prints one JSON object (the
fields of timer_floor.py's, plus publish_ms: what a wake-up's publishes alone
took, p50, and matched: whether a subscriber had matched).
"""
import json
import sys
import threading
import time

from blade_osc.dds import use_loopback_profile

use_loopback_profile()

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from blade_osc.cdr_template import CdrTemplate  # noqa: E402
from blade_osc.dds import package_profile_in_use  # noqa: E402
from blade_osc.node_runtime import WakeupThread, use_realtime_priority  # noqa: E402
from blade_osc.pacing import Pacer  # noqa: E402
from blade_osc.sim_node import (STREAM_DEPTH, STREAM_DEPTH_OTHER_PROFILE,  # noqa: E402
                                fill_clock, fill_joint_state, fill_reaction_wrench)
from timer_floor import busy, iterations_for  # noqa: E402


class LoadedFloor:
    def __init__(self, node, period_s: float, samples: int):
        depth = STREAM_DEPTH if package_profile_in_use() else STREAM_DEPTH_OTHER_PROFILE
        stream = QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)
        self.joints = node.create_publisher(JointState, 'joint_states', stream)
        self.wrench = node.create_publisher(WrenchStamped, 'reaction_wrench', stream)
        self.clock = node.create_publisher(Clock, '/clock', stream)
        self.joint_cdr = CdrTemplate(JointState, fill_joint_state, 9)
        self.wrench_cdr = CdrTemplate(WrenchStamped, fill_reaction_wrench, 2)
        self.clock_cdr = CdrTemplate(Clock, fill_clock, 0)
        # The sim's own counting of late wake-ups and work overruns (one
        # "step" per wake-up, of the period: a work overrun is work > period).
        self.pacer = Pacer(period_s, 1.0, period_s, 1)
        self.samples = samples
        self.count = 0
        self.iterations = 0
        self.counting = False
        # It counts the wake-ups of `slots` deadlines from its first counted
        # one, as timer_floor.py counts its slots (a window timed by a sleep
        # would hold one wake-up more or less, as the phase falls).
        self.period_ns, self.slots = round(period_s * 1e9), 0
        self.first_deadline = None
        self.done = threading.Event()
        self.publish_ns, self.work_ns, self.wakeups = [], [], []
        self.lock = threading.Lock()  # held by the thread around each wake()
        self.thread = WakeupThread(period_s, self.wake, self.lock, 'loaded floor')

    def wake(self) -> None:
        deadline = self.thread.next_call_ns
        if self.counting:
            if self.first_deadline is None:
                self.first_deadline = deadline
            if deadline >= self.first_deadline + self.slots * self.period_ns:
                self.done.set()
                return
        started = time.monotonic_ns()
        # The physics' share of the work first, then the samples, as the sim
        # integrates a wake-up's steps and then publishes their samples.
        busy(self.iterations)
        computed = time.monotonic_ns()
        for _ in range(self.samples):  # a sample's worth of values, as the sim packs them
            self.count += 1
            sec, nanosec = divmod(self.count * 1_000_000, 1_000_000_000)
            self.clock.publish(self.clock_cdr.pack(sec, nanosec, ()))
            self.joints.publish(self.joint_cdr.pack(sec, nanosec, (0.1,) * 9))
            self.wrench.publish(self.wrench_cdr.pack(sec, nanosec, (0.1, 0.1)))
        ended = time.monotonic_ns()
        if not self.counting:
            self.publish_ns.append(ended - computed)
            return
        self.wakeups.append(started)
        self.work_ns.append(ended - started)
        self.pacer.work_done(started, ended, 1, deadline)


def main():
    seconds, period_s = float(sys.argv[1]), float(sys.argv[2])
    samples, work_s = int(sys.argv[3]), float(sys.argv[4])
    priority = int(sys.argv[5]) if len(sys.argv) > 5 else 0
    if priority:  # as the sim's realtime_priority: the whole process
        use_realtime_priority(priority)
    rclpy.init()
    node = rclpy.create_node('blade_bench_loaded_floor')
    floor = LoadedFloor(node, period_s, samples)
    give_up = time.monotonic() + 30
    while floor.joints.get_subscription_count() == 0 and time.monotonic() < give_up:
        time.sleep(0.05)
    matched = floor.joints.get_subscription_count() > 0
    # busy()'s rate, timed before the thread runs (the thread would slow the
    # timing loop down, and the work would come out short), as timer_floor.py's.
    per_second = iterations_for(1.0)
    floor.thread.start()
    time.sleep(1.0)
    publish_s = float(np.median(floor.publish_ns)) * 1e-9 if floor.publish_ns else 0.0
    iterations = round(max(0.0, work_s - publish_s) * per_second)
    with floor.lock:
        floor.iterations, floor.slots = iterations, max(2, round(seconds / period_s))
        floor.counting = True
    # Past the window's end by a margin, should the wake-ups stop altogether.
    floor.done.wait(seconds + 30.0)
    floor.thread.stop()
    periods = np.diff(np.array(floor.wakeups)) * 1e-6
    print(json.dumps({'period_s': period_s, 'samples': samples, 'matched': matched,
                      'wakeups': len(floor.wakeups),
                      'missed_slots': floor.pacer.overruns, 'work_s': work_s,
                      'work_iterations': iterations, 'work_overruns': floor.pacer.work_overruns,
                      'publish_ms': publish_s * 1e3,
                      'work_ms': {'p50': float(np.percentile(floor.work_ns, 50)) * 1e-6,
                                  'p99': float(np.percentile(floor.work_ns, 99)) * 1e-6},
                      'period_ms': {'p50': float(np.percentile(periods, 50)),
                                    'p99': float(np.percentile(periods, 99)),
                                    'max': float(periods.max())}}))
    node.destroy_node()
    rclpy.try_shutdown()


if __name__ == '__main__':
    main()
