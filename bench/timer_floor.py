"""The machine's own timer floor: a plain Python loop sleeping to absolute
deadlines of a fixed period (no ROS), as a peer for the simulator's publish
period and overruns measured in the same run; it sleeps with the timer slack
of the sim's wake-up thread (1 ns).

    python bench/timer_floor.py SECONDS PERIOD_S [REALTIME_PRIORITY] [--work-s W]

Prints one JSON object: the periods between wake-ups (ms: p50, p99, max) and
the missed slots, i.e. wake-ups that ended a whole period or more after
their deadline (the simulator's overrun criterion). Like an rcl timer it then skips the slots
that have passed instead of firing once for each.

With --work-s, each wake-up also runs a fixed computation calibrated at the
start to take W seconds back to back (a plain Python float loop): the floor
then has about the simulator's duty cycle, and `work_overruns` counts the
wake-ups whose computation took longer than the period (the simulator's
criterion), i.e. how often this machine stalls a loop that busy for that
long. `work_ms` is what the computation took after each sleep, for the
reader to compare with the simulator's own work time.
"""
import argparse
import json
import statistics
import time

import numpy as np


def busy(iterations: int) -> float:
    total = 0.0
    for _ in range(iterations):
        total += 1.0
    return total


def iterations_for(seconds: float) -> int:
    """How many busy() iterations take `seconds` now (median of 5 timings)."""
    if seconds <= 0.0:
        return 0
    count = 10_000
    rates = []
    for _ in range(5):
        started = time.perf_counter_ns()
        busy(count)
        rates.append(count / (time.perf_counter_ns() - started))
    return max(1, round(seconds * 1e9 * statistics.median(rates)))


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument('seconds', type=float)
    parser.add_argument('period', type=float)
    parser.add_argument('priority', type=int, nargs='?', default=0)
    parser.add_argument('--work-s', type=float, default=0.0)
    options = parser.parse_args()
    # The sim's wake-up thread sleeps with a 1 ns timer slack: the floor too.
    from blade_osc.node_runtime import tighten_timer_slack
    tighten_timer_slack()
    if options.priority:  # the same scheduling as a sim with realtime_priority
        from blade_osc.node_runtime import use_realtime_priority
        use_realtime_priority(options.priority)
    iterations = iterations_for(options.work_s)
    period_ns = round(options.period * 1e9)
    slots = max(2, round(options.seconds / options.period))
    wakeups, work_ns = [], []
    start = time.monotonic_ns() + period_ns
    missed, work_overruns, slot = 0, 0, 0
    while slot < slots:
        deadline = start + slot * period_ns
        remaining = deadline - time.monotonic_ns()
        if remaining > 0:
            time.sleep(remaining * 1e-9)
        now = time.monotonic_ns()
        wakeups.append(now)
        if iterations:
            busy(iterations)
            worked = time.monotonic_ns() - now
            work_ns.append(worked)
            work_overruns += worked > period_ns
        # Slots passed by the end of the wake-up are skipped, and each skip
        # is a missed slot: the sim's next wake-up would find them due.
        late_slots = (time.monotonic_ns() - deadline) // period_ns
        missed += late_slots >= 1
        slot += 1 + late_slots
    periods = np.diff(np.array(wakeups)) * 1e-6
    print(json.dumps({'period_s': options.period, 'wakeups': len(wakeups),
                      'missed_slots': missed, 'work_s': options.work_s,
                      'work_iterations': iterations, 'work_overruns': work_overruns,
                      # What the calibrated work took after each sleep (cold), ms.
                      'work_ms': ({'p50': float(np.percentile(work_ns, 50)) * 1e-6,
                                   'p99': float(np.percentile(work_ns, 99)) * 1e-6}
                                  if work_ns else None),
                      'period_ms': {'p50': float(np.percentile(periods, 50)),
                                    'p99': float(np.percentile(periods, 99)),
                                    'max': float(periods.max())}}))


if __name__ == '__main__':
    main()
