"""The machine's own timer floor: a plain Python loop sleeping to absolute
deadlines of a fixed period (no ROS, no work), as a peer for the simulator's
publish period and overruns measured in the same run.

    python bench/timer_floor.py SECONDS PERIOD_S [REALTIME_PRIORITY]

Prints one JSON object: the periods between wake-ups (ms: p50, p99, max) and
the missed slots, i.e. wake-ups that came a whole period or more late (the
simulator's overrun criterion). Like an rcl timer it then skips the slots
that have passed instead of firing once for each.
"""
import json
import sys
import time

import numpy as np


def main():
    seconds, period = float(sys.argv[1]), float(sys.argv[2])
    if len(sys.argv) > 3:  # the same scheduling as a sim with realtime_priority
        from blade_osc.node_runtime import use_realtime_priority
        use_realtime_priority(int(sys.argv[3]))
    period_ns = round(period * 1e9)
    slots = max(2, round(seconds / period))
    wakeups = []
    start = time.monotonic_ns() + period_ns
    missed, slot = 0, 0
    while slot < slots:
        deadline = start + slot * period_ns
        remaining = deadline - time.monotonic_ns()
        if remaining > 0:
            time.sleep(remaining * 1e-9)
        now = time.monotonic_ns()
        wakeups.append(now)
        late_slots = (now - deadline) // period_ns
        missed += late_slots >= 1
        slot += 1 + late_slots
    periods = np.diff(np.array(wakeups)) * 1e-6
    print(json.dumps({'period_s': period, 'wakeups': len(wakeups), 'missed_slots': missed,
                      'period_ms': {'p50': float(np.percentile(periods, 50)),
                                    'p99': float(np.percentile(periods, 99)),
                                    'max': float(periods.max())}}))


if __name__ == '__main__':
    main()
