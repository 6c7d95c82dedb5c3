"""Reliability figures of the simulator under load: a command flood and a
saturated CPU core, at 100 Hz and 1 kHz publishing. Prints figures; never
fails on a slow machine (it only reports).

    .venv/bin/python bench/reliability.py [--seconds 10] [--flood-rate 10000]
    .venv/bin/python bench/reliability.py flood RATE SECONDS   # the flooder alone

For each publish rate it runs the sim (real_time_factor 1) for three phases of
`--seconds` each: quiet, under a `--flood-rate` Hz flood of valid commands
(alternating brake_torque and omega_cmd, from a process of its own), and with
a busy process spinning on the CPU. Per phase it prints one JSON line:
  achieved_rate_hz   the sim's publish rate: its own sim time per steady-clock
                     second (from its 1 Hz diagnostics) times publish_rate
  sim_s_per_wall_s   that ratio itself (1.0 = real time)
  max_lag_ms         the sim's largest reported lag behind its schedule
  received_rate_hz, delivery_delay_ms   what this probe received, and how late
                     (the probe's own load shows here, not the sim's)
  stamp_gaps         consecutive stamps not one period apart (steps skipped: 0)
  overruns           wake-ups that missed their next slot (ended a whole period late; caught up)

DDS stays on loopback: the loopback profile, ROS_AUTOMATIC_DISCOVERY_RANGE=
SYSTEM_DEFAULT and a random ROS_DOMAIN_ID are set before rclpy is imported,
and every process started here is stopped (SIGINT, then SIGKILL) at the end.
"""
from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PROFILE = REPO / 'blade_osc' / 'dds' / 'fastdds-loopback.xml'


def loopback_environment() -> None:
    os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(PROFILE)
    os.environ['FASTDDS_DEFAULT_PROFILES_FILE'] = str(PROFILE)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SYSTEM_DEFAULT'
    os.environ.setdefault('ROS_DOMAIN_ID', str(random.SystemRandom().randint(101, 200)))
    for name in ('ROS_LOCALHOST_ONLY', 'ROS_STATIC_PEERS', 'BLADE_OSC_DDS'):
        os.environ.pop(name, None)


def flood(rate: float, seconds: float) -> None:
    """Publish valid commands at `rate` Hz for `seconds`; print how many were sent."""
    loopback_environment()
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64
    rclpy.init()
    node = rclpy.create_node('blade_flooder')
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    brake = node.create_publisher(Float64, 'brake_torque', qos)
    omega = node.create_publisher(Float64, 'omega_cmd', qos)
    deadline = time.monotonic() + 30.0  # wait for the sim's subscriptions
    while (brake.get_subscription_count() == 0 or omega.get_subscription_count() == 0) \
            and time.monotonic() < deadline:
        time.sleep(0.05)
    print('ready', flush=True)
    sent, start = 0, time.monotonic()
    period = 1.0 / rate
    end = start + seconds
    try:
        while True:
            now = time.monotonic()
            if now >= end:
                break
            due = int((now - start) / period) + 1
            while sent < due:  # catch up in bursts when late
                if sent % 2:
                    omega.publish(Float64(data=3.0))
                else:
                    brake.publish(Float64(data=0.3))
                sent += 1
            time.sleep(max(0.0, start + sent * period - time.monotonic()))
    finally:
        elapsed = time.monotonic() - start
        print(json.dumps({'sent': sent, 'seconds': elapsed, 'rate': sent / elapsed}), flush=True)
        node.destroy_node()
        rclpy.try_shutdown()


def stop(process: subprocess.Popen, timeout: float = 10.0) -> None:
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=30)


def busy() -> subprocess.Popen:
    """A process of our own that keeps one core saturated until stopped."""
    return subprocess.Popen([sys.executable, '-c', 'import signal\n'
                             'signal.signal(signal.SIGINT, signal.SIG_DFL)\nwhile True: pass'])


def measure(publish_rate: int, seconds: float, flood_rate: float) -> list[dict]:
    loopback_environment()
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_srvs.srv import SetBool

    sim = subprocess.Popen([sys.executable, '-m', 'blade_osc.sim_node', '--ros-args',
                            '-p', f'publish_rate:={publish_rate}', '-p', 'start_paused:=true',
                            '-p', 'end_stop:=bounce'],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=REPO)
    others: list[subprocess.Popen] = []
    rclpy.init()
    node = rclpy.create_node('blade_reliability_bench')
    samples: list[tuple[float, int]] = []  # (receive time, stamp ns)
    diags: list[dict] = []
    deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000,
                      reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(JointState, 'joint_states', lambda m: samples.append(
        (time.monotonic(), m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec)), deep)

    def on_diag(msg):
        for status in msg.status:
            if status.name == 'blade_sim: simulator':
                diags.append({'received': time.monotonic(),
                              **{kv.key: kv.value for kv in status.values}})
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, deep)
    executor = SingleThreadedExecutor()
    executor.add_node(node)

    def spin_for(duration: float) -> None:
        end = time.monotonic() + duration
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
    results = []
    try:
        pause = node.create_client(SetBool, '/blade_sim/pause')
        if not pause.wait_for_service(timeout_sec=60.0):
            raise RuntimeError('the sim did not start')
        while node.count_publishers('joint_states') == 0:
            spin_for(0.1)
        spin_for(1.0)
        future = pause.call_async(SetBool.Request(data=False))
        executor.spin_until_future_complete(future, timeout_sec=30.0)
        start_wall = time.monotonic()
        for phase in ('quiet', 'flood', 'cpu'):
            if phase == 'flood':
                flooder = subprocess.Popen([sys.executable, __file__, 'flood', str(flood_rate),
                                            str(seconds)], stdout=subprocess.PIPE, text=True,
                                           cwd=REPO)
                others.append(flooder)
                flooder.stdout.readline()  # 'ready'
            elif phase == 'cpu':
                others.append(busy())
            first, first_diag = len(samples), len(diags)
            overruns_before = int(diags[-1]['overruns']) if diags else 0
            spin_for(seconds)
            window = samples[first:]
            sent = None
            if phase == 'flood':
                flooder.wait(timeout=seconds + 60)
                sent = json.loads(flooder.stdout.read().strip().splitlines()[-1])
            if phase == 'cpu':
                stop(others[-1])
            spin_for(1.2)  # the next 1 Hz diagnostics
            period_ns = 10 ** 9 // publish_rate
            stamps = [s for _, s in samples]
            gaps = sum(1 for a, b in zip(stamps, stamps[1:]) if b - a != period_ns)
            wall = window[-1][0] - window[0][0] if len(window) > 1 else float('nan')
            drift = (window[-1][1] * 1e-9) - (window[-1][0] - start_wall)
            own = diags[first_diag:]
            sim_rate = None
            if len(own) > 1:  # the sim's own sim time per steady-clock second
                sim_rate = ((float(own[-1]['sim_time']) - float(own[0]['sim_time']))
                            / (own[-1]['received'] - own[0]['received']))
            results.append({
                'publish_rate_hz': publish_rate, 'phase': phase,
                'achieved_rate_hz': round(sim_rate * publish_rate, 1) if sim_rate else None,
                'sim_s_per_wall_s': round(sim_rate, 4) if sim_rate else None,
                'max_lag_ms': round(max(float(d['lag_s']) for d in own) * 1e3, 1) if own
                else None,
                'received_rate_hz': round((len(window) - 1) / wall, 1) if wall > 0 else None,
                'delivery_delay_ms': round(-drift * 1e3, 1),
                'stamp_gaps': gaps,
                'overruns': int(diags[-1]['overruns']) - overruns_before if diags else None,
                'commands_sent': sent and sent['sent'],
                'flood_rate_hz': sent and round(sent['rate']),
                'commands_accepted': int(diags[-1]['commands_accepted']) if diags else None,
            })
            print(json.dumps(results[-1]), flush=True)
    finally:
        for process in others:
            stop(process)
        stop(sim)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return results


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == 'flood':
        flood(float(sys.argv[2]), float(sys.argv[3]))
        return
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--seconds', type=float, default=10.0)
    parser.add_argument('--flood-rate', type=float, default=10000.0)
    parser.add_argument('--publish-rates', default='100,1000')
    options = parser.parse_args()
    loopback_environment()
    print(f'ROS_DOMAIN_ID={os.environ["ROS_DOMAIN_ID"]}, loopback profile {PROFILE}, '
          f'{os.cpu_count()} CPUs')
    for rate in map(int, options.publish_rates.split(',')):
        try:
            measure(rate, options.seconds, options.flood_rate)
        except Exception as error:  # a figure missing is reported, never a failure
            print(f'publish_rate {rate}: no figures ({error!r})', flush=True)


if __name__ == '__main__':
    main()
