"""Soak: sim + monitor + record for a long run, then check what came out.

    python bench/soak.py                    # 600 s at real_time_factor 10 (100 sim-minutes)
    python bench/soak.py --seconds 20       # the short version CI runs (test/test_soak.py)

The sim starts paused, runs `seconds * rtf` of sim time once the monitor and
the recorder are connected, then pauses at its `duration`. Printed as one
JSON object: RSS of each process after a warm-up and at the end, the sim's
overruns, and the bag's joint_states count and stamps against what the sim
must have published (duration * publish_rate + 1 samples, contiguous
multiples of the publish period). DDS stays on loopback.
"""
from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from blade_osc.dds import use_loopback_profile  # noqa: E402

PUBLISH_RATE = 100  # Hz of sim time
WARMUP = 5.0  # s of wall time before the first RSS reading
# Wake-ups allowed to come a whole period late, beyond the slots that a bare
# 1 kHz sleep loop (bench/timer_floor.py, with the sim's scheduling) misses
# in the same run: on this 2-core VM the host takes the CPUs away now and
# then (steal time), and no process wakes up while it does; a sim wake-up
# that integrates and publishes for ~0.15 ms of each 1 ms is exposed longer
# than the empty loop. Every late wake-up is caught up (sim time exact).
OVERRUN_BUDGET = 0.05  # fraction of wake-ups, over the timer floor's


def rss_mib(pid: int) -> float:
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1]) / 1024.0
    return float('nan')


def soak(seconds: float, real_time_factor: float, bag_dir: Path,
         realtime_priority: int = 0, recorder_stop: float = 0.0) -> dict:
    """With recorder_stop, the recorder is stopped (SIGSTOP) that many seconds
    halfway through, as an OS that does not run it for that long."""
    use_loopback_profile()
    os.environ.setdefault('ROS_DOMAIN_ID', str(random.randint(1, 100)))
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from diagnostic_msgs.msg import DiagnosticArray
    from rosgraph_msgs.msg import Clock
    from std_srvs.srv import SetBool

    from blade_osc.record import read_bag
    from blade_osc.rig import start_when_connected

    duration = seconds * real_time_factor
    python = sys.executable
    commands = {
        'sim': [python, '-m', 'blade_osc.sim_node', '--ros-args', '-p', 'start_paused:=true',
                '-p', f'duration:={duration}', '-p', f'real_time_factor:={real_time_factor}',
                '-p', f'publish_rate:={PUBLISH_RATE}',
                '-p', f'realtime_priority:={realtime_priority}'],
        'monitor': [python, '-m', 'blade_osc.monitor_node'],
        'record': [python, '-m', 'blade_osc.record_node', '-o', str(bag_dir)],
    }
    rclpy.init()
    node = rclpy.create_node('blade_soak')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    sim_time = [0.0]
    node.create_subscription(Clock, '/clock', lambda msg: sim_time.__setitem__(
        0, msg.clock.sec + 1e-9 * msg.clock.nanosec), 10)
    sim_values = {}  # the sim's latest diagnostics values: its writers' DDS matches

    def on_diagnostics(msg):
        for status in msg.status:
            if status.name == 'blade_sim: simulator':
                sim_values.clear()
                sim_values.update({kv.key: kv.value for kv in status.values})
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 10)
    processes = {name: subprocess.Popen(command, stdout=subprocess.DEVNULL,
                                        stderr=subprocess.DEVNULL)
                 for name, command in commands.items()}
    floor = None
    result = {'seconds': seconds, 'real_time_factor': real_time_factor, 'duration': duration,
              'realtime_priority': realtime_priority, 'recorder_stop': recorder_stop}
    try:
        # monitor + recorder subscribe to joint_states before t = 0
        if not start_when_connected(node, executor, {'/joint_states': 2},
                                    list(processes.values()), SetBool,
                                    sim_values=lambda: sim_values):
            raise RuntimeError('the nodes did not connect')
        started = time.monotonic()
        # The timer floor under the same load, for as long as the run.
        floor = subprocess.Popen([python, str(HERE / 'timer_floor.py'), str(seconds), '0.001',
                                  str(realtime_priority)], stdout=subprocess.PIPE, text=True)
        time.sleep(WARMUP)
        rss_start = {name: rss_mib(p.pid) for name, p in processes.items()}
        # The sim pauses by itself at `duration`; on a loaded machine it may
        # run slower than real_time_factor, so wait for sim time, not wall time.
        deadline = started + seconds * 3.0 + 30.0
        stopped = recorder_stop <= 0.0
        while sim_time[0] < duration - 1e-9 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
            if not stopped and sim_time[0] >= duration / 2:
                stopped = True
                processes['record'].send_signal(signal.SIGSTOP)
                try:
                    time.sleep(recorder_stop)
                finally:
                    processes['record'].send_signal(signal.SIGCONT)
        result['wall_seconds'] = time.monotonic() - started
        for _ in range(20):  # the recorder writes what arrived in its last second
            executor.spin_once(timeout_sec=0.1)
        rss_end = {name: rss_mib(p.pid) for name, p in processes.items()}
        result['rss_mib'] = {name: {'start': rss_start[name], 'end': rss_end[name],
                                    'growth': rss_end[name] - rss_start[name]}
                             for name in processes}
        result['alive'] = {name: p.poll() is None for name, p in processes.items()}
        result['timer_floor'] = json.loads(floor.communicate(timeout=60)[0])
    finally:
        if floor is not None and floor.poll() is None:
            floor.kill()  # still running only if the run failed
        for p in processes.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in processes.values():
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    result['exit_codes'] = {name: p.returncode for name, p in processes.items()}

    stamps, last_sim_status = [], {}
    for topic, _, _, msg in read_bag(bag_dir, ['joint_states', '/joint_states', '/diagnostics']):
        if topic.endswith('joint_states'):
            stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
        else:
            for status in msg.status:
                if status.name == 'blade_sim: simulator':
                    last_sim_status = {kv.key: kv.value for kv in status.values}
    period_ns = 1_000_000_000 // PUBLISH_RATE
    expected = round(duration * PUBLISH_RATE) + 1
    result['bag'] = {
        'joint_states': len(stamps), 'expected': expected,
        'complete': len(stamps) == expected,
        'stamps_exact': stamps == [k * period_ns for k in range(expected)],
        # Where samples are missing, if any: at the start (the recorder not
        # matched yet), at the end (stopped too soon) or in gaps.
        'first_s': stamps[0] * 1e-9 if stamps else None,
        'last_s': stamps[-1] * 1e-9 if stamps else None,
        'gaps': sum(b - a != period_ns for a, b in zip(stamps, stamps[1:])),
    }
    result['scheduling'] = last_sim_status.get('scheduling')
    result['overruns'] = int(last_sim_status.get('overruns', -1))
    result['catch_up_throttled'] = int(last_sim_status.get('catch_up_throttled', -1))
    result['work_overruns'] = int(last_sim_status.get('work_overruns', -1))
    # The sim wakes once a publish period of wall time, at most max_wakeup_rate
    # (sim_node; the soak runs the package's defaults).
    from blade_osc.sim_node import package_defaults
    max_wakeup_rate = package_defaults()['max_wakeup_rate']
    wakeup_rate = min(PUBLISH_RATE * real_time_factor, max_wakeup_rate)
    wakeups = wakeup_rate * duration / real_time_factor
    result['overrun_fraction'] = result['overruns'] / wakeups
    floor_run = result['timer_floor']
    result['floor_missed_fraction'] = floor_run['missed_slots'] / floor_run['wakeups']
    result['overrun_budget'] = result['floor_missed_fraction'] + OVERRUN_BUDGET
    result['overruns_within_budget'] = 0 <= result['overrun_fraction'] <= result['overrun_budget']
    return result


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seconds', type=float, default=600.0, help='wall-clock length, s')
    parser.add_argument('--rtf', type=float, default=10.0, help='real_time_factor')
    parser.add_argument('--bag', help='bag directory (default: a temporary one)')
    parser.add_argument('--realtime-priority', type=int, default=0,
                        help='the sim\'s SCHED_FIFO priority (sim parameter realtime_priority)')
    parser.add_argument('--recorder-stop', type=float, default=0.0,
                        help='stop the recorder (SIGSTOP) for this many seconds halfway, s')
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix='blade_soak_') as scratch:
        bag = Path(args.bag) if args.bag else Path(scratch) / 'bag'
        result = soak(args.seconds, args.rtf, bag, args.realtime_priority, args.recorder_stop)
        print(json.dumps(result, indent=1))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
