"""The benchmarks run (a benchmark never fails on a slow machine, so this only
checks that the code runs and returns figures)."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'bench'))


def test_batch_and_closed_form_benchmarks_run():
    import closed_form_bench
    import run
    batch = run.bench_batch(short=True)
    assert batch['simulate']['error'] < 1e-9
    assert batch['DOP853']['seconds']['median'] > 0
    closed = closed_form_bench.run(short=True)
    assert closed['speedup'] > 0 and closed['max_rel_error'] < 1e-9


def test_real_time_loop_and_timer_floor_measurements_run():
    """A short sim + probe run and the timer floor give figures (no timing is
    asserted: that is the benchmark's job, on a quiet machine)."""
    import run
    sim = run.run_loop(run.sim_command('events', 'integration_rate:=1000', 'publish_rate:=1000',
                                       'publish_clock:=false', 'marker_rate:=0.0'),
                       2.0, warmup=2.0, commands=True)
    assert sim['messages'] > 500  # ~2000 published in the window
    assert sim['wrenches'] > 500
    # The counts came from the sim's diagnostics (run_loop leaves them out without any).
    assert isinstance(sim['overruns'], int) and isinstance(sim['catch_up_throttled'], int)
    assert abs(sim['drift_ms']) < 1000.0 and sim['rss_mib']['peak'] > 0
    assert sim['command_latency_ms']['count'] >= 3  # commands every 0.2 s, each seen
    periods = sim['wakeup_period_ms']  # the sim's own, from its diagnostics
    # p99 is a bin's upper edge (10 us, 2 decimals), max the exact value (3 decimals)
    assert 0.5 < periods['p50'] <= periods['p99'] <= periods['max'] + 0.0105
    work = sim['wakeup_work_ms']  # each wake-up's own work (upper bin edges, exact max)
    assert work['p50'] <= work['p99'] <= work['max'] + 0.0105
    assert 0.0 < work['p50'] < periods['p50']  # the median wake-up's work fits in its period
    # The bare floor shows each command in its next tick, as the sim does.
    bare = run.run_loop([sys.executable, str(run.HERE / 'bare_node.py'), 'events', 'cdr'],
                        2.0, warmup=2.0, commands=True)
    assert bare['messages'] > 500 and bare['command_latency_ms']['count'] >= 3
    floor = run.timer_floor(0.5, 1e-3)
    assert 0 <= floor['missed_slots'] < floor['wakeups'] <= 500
    assert floor['period_ms']['p50'] > 0.5
    busy = run.timer_floor(0.5, 1e-3, work=2e-4)  # with the sim's duty cycle
    assert busy['work_s'] == 2e-4 and 0 <= busy['work_overruns'] <= busy['wakeups'] <= 500
    assert 0 <= busy['missed_slots'] <= busy['wakeups']
    # It did work in each wake-up (how long it took is the bench's to report).
    assert busy['work_iterations'] > 0 and busy['work_ms']['p50'] > 0.0
    assert floor['work_iterations'] == 0 and floor['work_ms'] is None


def test_loaded_floor_runs():
    """The faster-than-real-time peer with the sim's load: its publishes reach
    the probe and it counts by the sim's criteria (no timing is asserted)."""
    import run
    loaded = run.loaded_floor(0.5, 1e-3, 2, work=3e-4)
    assert loaded['samples'] == 2 and loaded['work_s'] == 3e-4
    assert 0 <= loaded['missed_slots'] <= loaded['wakeups'] <= 500
    assert 0 <= loaded['work_overruns'] <= loaded['wakeups']
    # It published (calibrated on its publish time) and computed for the rest.
    assert loaded['publish_ms'] > 0.0 and loaded['work_iterations'] > 0
    assert loaded['work_ms']['p50'] > 0.0
    assert loaded['matched'] and loaded['probe_messages'] > 500  # ~2 per ms for 0.5 s and more
