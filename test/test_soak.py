"""The soak's short version: sim + monitor + record at real_time_factor 3 for
10 s of wall time (30 s of sim time). At RTF 10 the Python recorder falls behind
on a loaded machine (README, Soak: the full run at RTF 10 does not pass yet), so
CI runs the pipeline at a rate the recorder sustains. The long one is `python bench/soak.py`
(600 s, 100 sim-minutes). Budgets: RSS growth < 5 MiB per process, every
sample in the bag with exact stamps, no catch-up throttling, and overruns (a
wake-up at least one 1 ms slot late, caught up) on at most 25 % of the
wake-ups."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'bench'))

import soak  # noqa: E402


def test_short_soak(tmp_path):
    result = soak.soak(10.0, 3.0, tmp_path / 'bag')
    assert all(result['alive'].values()), result
    assert result['exit_codes'] == {'sim': 0, 'monitor': 0, 'record': 0}, result
    assert result['bag']['complete'] and result['bag']['stamps_exact'], result['bag']
    for name, rss in result['rss_mib'].items():
        assert rss['growth'] < 5.0, (name, rss)
    wakeups = result['wall_seconds'] * 1000  # the sim wakes at most at 1 kHz of wall time
    assert result['catch_up_throttled'] == 0, result
    assert 0 <= result['overruns'] <= 0.25 * wakeups, result
