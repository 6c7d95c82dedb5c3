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
