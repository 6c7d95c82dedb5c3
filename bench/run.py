"""blade_osc benchmarks: every figure against a peer measured in the same run.

    python bench/run.py [--short] [--out bench/results.json]

1. Real-time loop: the simulator at 1 kHz integration and 1 kHz publishing,
   RTF 1, for 60 s (short: 5 s) in its own process, with one subscriber
   process. Peers: a bare rclpy process with the same executor, a 1 kHz timer
   and the same two publishes (the floor), and the same with the
   SingleThreadedExecutor.
2. Faster than real time: the highest real_time_factor the simulator keeps
   up with (publishing at 100 Hz of sim time) without overruns, with the
   default scheduling, with realtime_priority (SCHED_FIFO; the timer floor
   beside it then runs under the same priority), and with max_wakeup_rate
   200 (several samples per wake-up; the floor at the same period).
3. Batch: simulate() of 10 s at 1 kHz against scipy solve_ivp DOP853 and LSODA
   tuned to the same final error against the closed form.
4. Closed form: the fast scipy.special path against mpmath.

It is a benchmark, not a test: it prints and writes figures and never fails
on a slow machine. DDS stays on loopback (the package's profile) with a
random ROS_DOMAIN_ID.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import random
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from blade_osc.dds import use_loopback_profile  # noqa: E402

TICKS = os.sysconf('SC_CLK_TCK')
RT_PRIORITY = 10  # the sim's realtime_priority in the second faster-than-real-time series
SLOW_WAKEUPS = 200.0  # the sim's max_wakeup_rate in the third, Hz


def process_cpu_seconds(pid: int) -> float:
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS  # utime + stime


def rss_mib(pid: int, key: str = 'VmRSS') -> float:
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith(key + ':'):
            return int(line.split()[1]) / 1024.0
    return float('nan')


def spread(values) -> dict:
    values = list(values)
    if not values:
        return {'min': None, 'median': None, 'max': None}
    return {'min': min(values), 'median': statistics.median(values), 'max': max(values)}


def percentile(values, q):
    return float(np.percentile(values, q)) if len(values) else float('nan')


def start(command: list[str]) -> subprocess.Popen:
    return subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            text=True)


def stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def run_loop(target: list[str], seconds: float, warmup: float = 2.0,
             commands: bool = True) -> dict:
    """Start `target` and a probe; CPU and memory of target over the probe's window."""
    process = start(target)
    probe = None
    try:
        time.sleep(warmup)
        probe = start([sys.executable, str(HERE / 'probe.py'), str(seconds)]
                      + (['--commands'] if commands else []))
        # The probe's window starts at its first message; sample around it.
        time.sleep(1.0)
        cpu_start, wall_start = process_cpu_seconds(process.pid), time.monotonic()
        rss_start = rss_mib(process.pid)
        output, _ = probe.communicate(timeout=seconds + 60)
        cpu_end, wall_end = process_cpu_seconds(process.pid), time.monotonic()
        rss_end, rss_peak = rss_mib(process.pid), rss_mib(process.pid, 'VmHWM')
    finally:
        if probe is not None and probe.poll() is None:
            probe.kill()
        stop(process)
    data = json.loads(output)
    received = np.array(data['received_ns'], dtype=float) * 1e-9
    stamps = np.array(data['stamps_ns'], dtype=float) * 1e-9
    periods = np.diff(received) * 1e3  # ms
    result = {
        'cpu_percent': 100.0 * (cpu_end - cpu_start) / (wall_end - wall_start),
        'messages': len(received), 'wrenches': data['wrenches'],
        'period_ms': {'p50': percentile(periods, 50), 'p99': percentile(periods, 99),
                      'max': float(periods.max()) if len(periods) else float('nan')},
        'rss_mib': {'start': rss_start, 'end': rss_end, 'peak': rss_peak,
                    'growth': rss_end - rss_start},
    }
    if len(stamps) > 1:
        # Sim time minus the probe's steady clock, first second against last
        # second of the window (medians, so one late delivery does not count).
        offset = stamps - received
        first = offset[received <= received[0] + 1.0]
        last = offset[received >= received[-1] - 1.0]
        result['drift_ms'] = 1e3 * (float(np.median(last)) - float(np.median(first)))
    if data['latencies_s']:
        latencies = np.array(data['latencies_s']) * 1e3
        result['command_latency_ms'] = {'p50': percentile(latencies, 50),
                                        'p99': percentile(latencies, 99),
                                        'count': len(latencies)}
    if data['diagnostics']:
        first, last = data['diagnostics'][0], data['diagnostics'][-1]
        result['overruns'] = int(last['overruns']) - int(first['overruns'])
        result['catch_up_throttled'] = (int(last['catch_up_throttled'])
                                        - int(first['catch_up_throttled']))
        result['work_overruns'] = int(last['work_overruns']) - int(first['work_overruns'])
        # The span the counts cover (first to last 1 Hz diagnostics), s of sim time.
        result['diagnostics_sim_s'] = float(last['sim_time']) - float(first['sim_time'])
        result['sim_lag_s'] = float(last['lag_s'])
        result['scheduling'] = last.get('scheduling')
        if last.get('wakeup_period_p99_ms'):
            # The sim's own wake-up periods, since its schedule started (its
            # diagnostics; 10 us bins, upper edges): the publish period at the
            # source, without the delivery's and the probe's jitter.
            result['wakeup_period_ms'] = {q: float(last[f'wakeup_period_{q}_ms'])
                                          for q in ('p50', 'p99', 'max')}
        if last.get('wakeup_work_p50_ms'):
            result['wakeup_work_ms'] = {q: float(last[f'wakeup_work_{q}_ms'])
                                        for q in ('p50', 'p99', 'max')}
    return result


def sim_command(executor: str, *parameters: str) -> list[str]:
    command = [sys.executable, '-m', 'blade_osc.sim_node', '--ros-args']
    for parameter in parameters:
        command += ['-p', parameter]
    return ['env', f'BLADE_OSC_EXECUTOR={executor}'] + command


def timer_floor(seconds: float, period: float, priority: int = 0, work: float = 0.0) -> dict:
    """The machine's timer floor (bench/timer_floor.py) at `period`, for
    `seconds`, under SCHED_FIFO `priority` (0: the default scheduling), busy
    for `work` s of each period (0: idle)."""
    output = subprocess.run([sys.executable, str(HERE / 'timer_floor.py'), str(seconds),
                             str(period), str(priority), '--work-s', str(work)],
                            capture_output=True, text=True, check=True).stdout
    return json.loads(output)


def loaded_floor(seconds: float, period: float, samples: int, priority: int = 0,
                 work: float = 0.0) -> dict:
    """The sim's load without the sim (bench/loaded_floor.py): at `period`,
    `samples` of each stream published per wake-up to a probe, busy in all
    for `work` s of each period, under SCHED_FIFO `priority` (0: default)."""
    floor = subprocess.Popen([sys.executable, str(HERE / 'loaded_floor.py'), str(seconds),
                              str(period), str(samples), str(work), str(priority)],
                             stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    # The probe outlasts the floor's wait for it, its 1 s calibration and its count.
    probe = start([sys.executable, str(HERE / 'probe.py'), str(seconds + 3.0)])
    try:
        output, _ = floor.communicate(timeout=seconds + 60)
        received = json.loads(probe.communicate(timeout=60)[0])['received_ns']
    finally:
        for process in (floor, probe):
            if process.poll() is None:
                process.kill()
                process.wait()
    return {**json.loads(output), 'probe_messages': len(received)}


def bench_real_time(short: bool, repeats: int) -> dict:
    seconds = 5.0 if short else 60.0
    results = {}
    bare = [sys.executable, str(HERE / 'bare_node.py')]
    for executor in ('events', 'single'):
        peers = [(f'sim_{executor}', sim_command(executor, 'integration_rate:=1000',
                                                 'publish_rate:=1000', 'publish_clock:=false',
                                                 'marker_rate:=0.0')),
                 (f'bare_{executor}', bare + [executor, 'messages'])]
        if executor == 'events':  # the floor with the sim's way of publishing
            peers.append(('bare_events_cdr', bare + [executor, 'cdr']))
        for name, command in peers:
            # The floors take the same commands (their latency is the floor's);
            # the CDR floor runs as long as the sim, for as many of them.
            full_length = name in ('sim_events', 'bare_events_cdr')
            runs = [run_loop(command, seconds if full_length else min(seconds, 10.0))
                    for _ in range(repeats)]
            results[name] = {'runs': runs,
                             'cpu_percent': spread(r['cpu_percent'] for r in runs)}
            print(f'  {name}: cpu {results[name]["cpu_percent"]["median"]:.1f} %', flush=True)
    floors = [timer_floor(min(seconds, 10.0), 1e-3) for _ in range(repeats)]
    results['timer_floor'] = {'runs': floors,
                              'period_p99_ms': spread(f['period_ms']['p99'] for f in floors)}
    print(f'  timer floor (1 kHz sleep loop): period p99 '
          f'{results["timer_floor"]["period_p99_ms"]["median"]:.3f} ms', flush=True)
    return results


def bench_max_rtf(short: bool, priority: int = 0, max_wakeup_rate: float = 1000.0) -> dict:
    """Each real_time_factor for `seconds`, with the timer floor at the sim's
    wake-up period for as long right after it, up to the first that loses
    pace. Each result is the highest factor for which it and every lower one
    held: `keeps_pace`, sim time kept up (no catch-up throttling);
    `sustained`, that, no wake-up whose own work outlasted its period, and
    no more late wake-ups than the floor misses slots (plus 0.1 % of
    wake-ups, for counting noise); `strict`, that with no overrun at all;
    `as_busy_floor`, that the sim's median work fits in its period and it
    misses slots and overruns its work no more often than the floor does
    when busy for that median work time of each period (timer_floor.py
    --work-s; + 0.1 % each), i.e. no more than this machine stalls any loop
    with the sim's duty cycle (the floor runs alone, without the probe);
    `as_loaded_floor`, the same against the loaded floor (loaded_floor.py):
    busy for the sim's median work less its publishes, then the sim's
    publishes per wake-up to the same probe, i.e. the sim's load with no
    physics.
    With `priority`, the sim runs with realtime_priority and the floors under
    the same SCHED_FIFO priority; with `max_wakeup_rate`, the sim wakes at
    most that often, each wake-up publishing every sample due, and the floors
    run at the same period."""
    seconds = 3.0 if short else 10.0
    best = {'keeps_pace': 0.0, 'sustained': 0.0, 'strict': 0.0, 'as_busy_floor': 0.0,
            'as_loaded_floor': 0.0}
    holding = dict.fromkeys(best, True)
    trials = []
    for factor in (5, 10, 20, 50, 100, 200):
        run = run_loop(sim_command('events', 'publish_rate:=100', 'publish_clock:=true',
                                   f'real_time_factor:={float(factor)}',
                                   f'realtime_priority:={priority}',
                                   f'max_wakeup_rate:={float(max_wakeup_rate)}'),
                       seconds, warmup=2.0, commands=False)
        # The sim's wake-up period (sim_node._wakeup_period).
        period = max(1.0 / (100 * factor), 1.0 / max_wakeup_rate)
        floor = timer_floor(seconds, period, priority)
        # The sim's median work, s: the middle of its 10 us bin (the
        # diagnostics give the upper edge).
        work = max(0.0, run.get('wakeup_work_ms', {}).get('p50', 0.0) - 0.005) * 1e-3
        fits = 0.0 < work < period
        none = {'missed_slots': None, 'work_overruns': None, 'wakeups': None, 'work_ms': None}
        busy_floor = timer_floor(seconds, period, priority, work) if fits else none
        # Samples of each stream per wake-up (sim_node._integrate_and_publish;
        # where it alternates, as at 2.5, the more).
        samples = max(1, math.ceil(period * 100 * factor - 1e-9))
        loaded = loaded_floor(seconds, period, samples, priority, work) if fits else none
        # Over the span of the diagnostics the counts come from.
        wakeups = run.get('diagnostics_sim_s', seconds * factor) / factor / period
        overruns, throttled = run.get('overruns'), run.get('catch_up_throttled')
        work_overruns = run.get('work_overruns')
        floor_rate = floor['missed_slots'] / floor['wakeups']
        passed = {'keeps_pace': overruns is not None and throttled == 0}
        passed['sustained'] = (passed['keeps_pace'] and work_overruns == 0
                               and overruns / wakeups <= floor_rate + 1e-3)
        passed['strict'] = passed['sustained'] and overruns == 0
        # Only while the sim's median work fits in its period: past that no
        # loop keeps the rate, the floor busy as long included.
        passed['as_busy_floor'] = (
            passed['keeps_pace'] and fits
            and overruns / wakeups <= busy_floor['missed_slots'] / busy_floor['wakeups'] + 1e-3
            and work_overruns / wakeups
            <= busy_floor['work_overruns'] / busy_floor['wakeups'] + 1e-3)
        passed['as_loaded_floor'] = (
            passed['keeps_pace'] and fits
            and overruns / wakeups <= loaded['missed_slots'] / loaded['wakeups'] + 1e-3
            and work_overruns / wakeups <= loaded['work_overruns'] / loaded['wakeups'] + 1e-3)
        for name in best:
            holding[name] = holding[name] and passed[name]
            if holding[name]:
                best[name] = float(factor)
        trials.append({'real_time_factor': factor, 'overruns': overruns, 'throttled': throttled,
                       'work_overruns': work_overruns,
                       'wakeups': wakeups, 'floor_missed_slots': floor['missed_slots'],
                       'floor_wakeups': floor['wakeups'], 'work_p50_ms': work * 1e3,
                       'busy_floor_missed_slots': busy_floor['missed_slots'],
                       'busy_floor_work_overruns': busy_floor['work_overruns'],
                       'busy_floor_wakeups': busy_floor['wakeups'],
                       'busy_floor_work_ms': busy_floor['work_ms'],
                       'loaded_floor_samples': samples,
                       'loaded_floor_missed_slots': loaded['missed_slots'],
                       'loaded_floor_work_overruns': loaded['work_overruns'],
                       'loaded_floor_wakeups': loaded['wakeups'],
                       'loaded_floor_work_ms': loaded['work_ms'],
                       'cpu_percent': run['cpu_percent'],
                       'sim_lag_s': run.get('sim_lag_s'), 'messages': run['messages'],
                       'scheduling': run.get('scheduling')})
        print(f'  RTF {factor}: overruns {overruns} of {wakeups:.0f} wake-ups (timer floor: '
              f'{floor["missed_slots"]} of {floor["wakeups"]}), work overruns {work_overruns}, '
              f'throttled {throttled}, cpu {run["cpu_percent"]:.0f} %; work p50 '
              f'{work * 1e3:.3f} ms, the floor busy as long: '
              + (f'missed {busy_floor["missed_slots"]}, work overruns '
                 f'{busy_floor["work_overruns"]} of {busy_floor["wakeups"]} (its work p50 '
                 f'{busy_floor["work_ms"]["p50"]:.3f} ms)' if fits else 'not run (work >= period)')
              + (f'; loaded ({samples} samples a wake-up, the probe): missed '
                 f'{loaded["missed_slots"]}, work overruns {loaded["work_overruns"]} of '
                 f'{loaded["wakeups"]} (work p50 {loaded["work_ms"]["p50"]:.3f} ms)'
                 if fits else ''),
              flush=True)
        if not holding['keeps_pace']:
            break
    return {**best, 'seconds': seconds, 'max_wakeup_rate': max_wakeup_rate, 'trials': trials}


def bench_batch(short: bool) -> dict:
    from scipy.integrate import solve_ivp

    from blade_osc import load_scenario, simulate
    from blade_osc.closed_form import closed_form
    params = load_scenario('transient_i').params
    check = np.linspace(0.0, 10.0, 101)
    x_ref, _ = closed_form(params, check)
    repeats = 5 if short else 20
    trajectory = simulate(params, 10.0, 1e-3)
    # Every 100th step is a check time.
    sim_error = float(np.max(np.abs(trajectory.x[::100] - x_ref)))

    def rhs(t, y):
        # The same five states and outputs as simulate(): theta, x, xdot, z, zdot.
        omega = max(params.omega0 + params.angular_accel * t, 0.0)
        return [omega, y[2], -params.damping_rate * y[2] - (params.k2 - omega * omega) * y[1],
                y[4], -params.k1 * y[3] - params.gravity]

    def solve(method, rtol):
        return solve_ivp(rhs, (0.0, 10.0), [0.0, params.x0, params.v0, 0.0, 0.0],
                         method=method, rtol=rtol, atol=rtol * 1e-3,
                         t_eval=np.linspace(0.0, 10.0, 10001))

    peers = {}
    for method in ('DOP853', 'LSODA'):
        # The loosest rtol whose error is still at or below simulate()'s (the
        # tightest tried if none reaches it: then "equal error" is not met).
        chosen = None
        for rtol in (1e-9, 3e-10, 1e-10, 3e-11, 1e-11, 3e-12, 1e-12, 3e-13, 1e-13):
            solution = solve(method, rtol)
            chosen = (rtol, float(np.max(np.abs(solution.y[1][::100] - x_ref))))
            if chosen[1] <= sim_error:
                break
        peers[method] = {'rtol': chosen[0], 'error': chosen[1],
                         'equal_error': chosen[1] <= sim_error}

    # Timed in turns, so that a slow spell of this VM (its speed drifts by tens
    # of % over minutes) falls on every contender alike. Each turn times a
    # contender's second call in a row: the steady cost of a run in a sweep,
    # not the cache and allocator misses left by the contender before it.
    runs = {'simulate': lambda: simulate(params, 10.0, 1e-3),
            **{method: (lambda m=method: solve(m, peers[m]['rtol'])) for method in peers}}
    times = {name: [] for name in runs}
    for _ in range(repeats):
        for name, function in runs.items():
            function()
            begin = time.perf_counter()
            function()
            times[name].append(time.perf_counter() - begin)
    for method in peers:
        peers[method]['seconds'] = spread(times[method])
    return {'simulate': {'error': sim_error, 'seconds': spread(times['simulate'])}, **peers}


def rtf_row(name: str, result: dict, key: str, ran: bool = True) -> dict:
    """A target row for one of bench_max_rtf's results (`ran`: False when the
    FIFO series could not get SCHED_FIFO)."""
    return {'name': name, 'measured': float(result[key]) if ran else 'no FIFO',
            'target': '>= 50', 'unit': 'x', 'met': ran and result[key] >= 50}


def table(rows) -> str:
    lines = [f'{"target":44} {"measured":>12} {"target":>12} {"unit":8} met']
    for row in rows:
        measured = row['measured']
        text = f'{measured:12.3f}' if isinstance(measured, float) else f'{measured!s:>12}'
        lines.append(f'{row["name"]:44} {text} {row["target"]!s:>12} {row["unit"]:8} '
                     f'{"yes" if row["met"] else "NO"}')
    return '\n'.join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--short', action='store_true', help='a quick run (a few minutes)')
    parser.add_argument('--out', default=str(HERE / 'results.json'))
    args = parser.parse_args(argv)
    use_loopback_profile()
    os.environ.setdefault('ROS_DOMAIN_ID', str(random.randint(1, 100)))
    repeats = 1 if args.short else 3

    print('1. real-time loop', flush=True)
    loop = bench_real_time(args.short, repeats)
    print('2. faster than real time', flush=True)
    rtf = bench_max_rtf(args.short)
    print(f'   the same with realtime_priority {RT_PRIORITY} (SCHED_FIFO, the floor too)',
          flush=True)
    rtf_fifo = bench_max_rtf(args.short, RT_PRIORITY)
    print(f'   the same with max_wakeup_rate {SLOW_WAKEUPS:g} (the floors at its period)',
          flush=True)
    rtf_slow = bench_max_rtf(args.short, max_wakeup_rate=SLOW_WAKEUPS)
    print('3. batch integration', flush=True)
    batch = bench_batch(args.short)
    print('4. closed form', flush=True)
    try:
        sys.path.insert(0, str(HERE))
        import closed_form_bench
        closed = closed_form_bench.run(short=args.short)
    except ImportError as error:
        closed = {'error': f'not available: {error}'}

    sim_runs = loop['sim_events']['runs']
    sim = sim_runs[0]
    sim_cpu = loop['sim_events']['cpu_percent']['median']
    floor_cpu = loop['bare_events']['cpu_percent']['median']
    cdr_floor_cpu = loop['bare_events_cdr']['cpu_percent']['median']
    period_p99 = statistics.median(r['period_ms']['p99'] for r in sim_runs)
    wakeup_p99 = statistics.median(r.get('wakeup_period_ms', {}).get('p99', float('nan'))
                                   for r in sim_runs)
    fifo = rtf_fifo['trials'][0].get('scheduling') == f'SCHED_FIFO {RT_PRIORITY}'
    timer_p99 = loop['timer_floor']['period_p99_ms']['median']
    # The bare floor publishing CDR bytes as the sim does: the same executor,
    # the same delivery and the same probe, no physics.
    floor_period_p99 = statistics.median(r['period_ms']['p99']
                                         for r in loop['bare_events_cdr']['runs'])
    latency_p99 = statistics.median(r.get('command_latency_ms', {}).get('p99', float('nan'))
                                    for r in sim_runs)
    floor_latency_p99 = statistics.median(
        r.get('command_latency_ms', {}).get('p99', float('nan'))
        for r in loop['bare_events_cdr']['runs'])
    drift = max(abs(r.get('drift_ms', float('inf'))) for r in sim_runs)
    dop = batch['DOP853']['seconds']['median'] / batch['simulate']['seconds']['median']
    rows = [
        {'name': 'sim CPU / bare-rclpy floor (EventsExecutor)', 'measured': sim_cpu / floor_cpu,
         'target': '<= 1.3', 'unit': 'ratio', 'met': sim_cpu / floor_cpu <= 1.3},
        {'name': 'sim CPU / bare floor publishing CDR as the sim',
         'measured': sim_cpu / cdr_floor_cpu, 'target': '<= 1.3', 'unit': 'ratio',
         'met': sim_cpu / cdr_floor_cpu <= 1.3},
        {'name': 'publish period p99', 'measured': period_p99, 'target': '<= 1.3',
         'unit': 'ms', 'met': period_p99 <= 1.3},
        {'name': 'publish period p99 at the sim (its wake-ups)', 'measured': wakeup_p99,
         'target': '<= 1.3', 'unit': 'ms', 'met': wakeup_p99 <= 1.3},
        {'name': 'publish period p99 / timer floor p99', 'measured': period_p99 / timer_p99,
         'target': '<= 1.3', 'unit': 'ratio', 'met': period_p99 / timer_p99 <= 1.3},
        {'name': 'publish period p99 / bare CDR floor p99 (both at the subscriber)',
         'measured': period_p99 / floor_period_p99, 'target': '<= 1.3', 'unit': 'ratio',
         'met': period_p99 / floor_period_p99 <= 1.3},
        {'name': 'sim-time drift at the end (largest |drift| of the runs)', 'measured': drift,
         'target': '<= 1.0', 'unit': 'ms', 'met': drift <= 1.0},
        {'name': 'command -> state latency p99', 'measured': latency_p99, 'target': '<= 1.5',
         'unit': 'ms', 'met': latency_p99 <= 1.5},
        {'name': 'command -> state latency p99 / bare CDR floor p99 (next tick, no physics)',
         'measured': latency_p99 / floor_latency_p99, 'target': '<= 1.3', 'unit': 'ratio',
         'met': latency_p99 / floor_latency_p99 <= 1.3},
        rtf_row('sustained RTF (overruns <= timer floor)', rtf, 'sustained'),
        rtf_row('sustained RTF (no overrun at all)', rtf, 'strict'),
        rtf_row(f'sustained RTF, realtime_priority {RT_PRIORITY}', rtf_fifo, 'sustained', fifo),
        rtf_row(f'sustained RTF, no overrun, realtime_priority {RT_PRIORITY}', rtf_fifo,
                'strict', fifo),
        rtf_row('sustained RTF (late and overrun no more than the floor busy as long)', rtf,
                'as_busy_floor'),
        rtf_row(f'the same, realtime_priority {RT_PRIORITY}', rtf_fifo, 'as_busy_floor', fifo),
        rtf_row('sustained RTF (no more than the floor with its load and probe)', rtf,
                'as_loaded_floor'),
        rtf_row(f'the same, realtime_priority {RT_PRIORITY}', rtf_fifo, 'as_loaded_floor', fifo),
        rtf_row('RTF that keeps pace (no catch-up throttling)', rtf, 'keeps_pace'),
        rtf_row(f'sustained RTF, max_wakeup_rate {SLOW_WAKEUPS:g}', rtf_slow, 'sustained'),
        rtf_row(f'sustained RTF, no overrun, max_wakeup_rate {SLOW_WAKEUPS:g}', rtf_slow,
                'strict'),
        rtf_row(f'as the busy floor, max_wakeup_rate {SLOW_WAKEUPS:g}', rtf_slow,
                'as_busy_floor'),
        rtf_row(f'as the loaded floor, max_wakeup_rate {SLOW_WAKEUPS:g}', rtf_slow,
                'as_loaded_floor'),
        {'name': 'batch: DOP853 time / simulate() time', 'measured': dop, 'target': '>= 20',
         'unit': 'ratio', 'met': dop >= 20 and batch['simulate']['error'] <= 1e-9
         and batch['DOP853']['equal_error']},
    ]
    if 'speedup' in closed:
        rows.append({'name': 'closed form: mpmath time / fast time', 'measured': closed['speedup'],
                     'target': '>= 100', 'unit': 'ratio',
                     'met': closed['speedup'] >= 100 and closed.get('max_rel_error', 1) <= 1e-10})
    results = {'short': args.short, 'machine': {'cpus': os.cpu_count()},
               'targets': rows, 'real_time_loop': loop, 'max_rtf': rtf,
               'max_rtf_realtime_priority': rtf_fifo, 'max_rtf_slow_wakeups': rtf_slow,
               'batch': batch,
               'closed_form': closed}
    Path(args.out).write_text(json.dumps(results, indent=1, default=float))
    print()
    print(table(rows))
    print(f'\nsim: cpu {sim_cpu:.1f} %, bare floor {floor_cpu:.1f} % '
          f'(CDR {cdr_floor_cpu:.1f} %), '
          f'SingleThreadedExecutor sim {loop["sim_single"]["cpu_percent"]["median"]:.1f} % '
          f'/ floor {loop["bare_single"]["cpu_percent"]["median"]:.1f} %; '
          f'period p50 {sim["period_ms"]["p50"]:.3f} ms max {sim["period_ms"]["max"]:.3f} ms; '
          f'timer floor p99 {timer_p99:.3f} ms; overruns {sim.get("overruns")}; '
          f'RSS {sim["rss_mib"]["end"]:.1f} MiB '
          f'(growth {sim["rss_mib"]["growth"]:+.2f} MiB, peak {sim["rss_mib"]["peak"]:.1f})')
    print(f'batch: simulate {batch["simulate"]["seconds"]["median"] * 1e3:.2f} ms '
          f'(error {batch["simulate"]["error"]:.1e}), DOP853 '
          f'{batch["DOP853"]["seconds"]["median"] * 1e3:.2f} ms (error '
          f'{batch["DOP853"]["error"]:.1e}), LSODA {batch["LSODA"]["seconds"]["median"] * 1e3:.2f}'
          f' ms (error {batch["LSODA"]["error"]:.1e})')
    print(f'written: {args.out}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
