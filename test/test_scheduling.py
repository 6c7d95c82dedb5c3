"""realtime_priority: SCHED_FIFO for every thread of the sim process, or a
clear reason why not (it needs CAP_SYS_NICE or an rtprio limit)."""
import json
import os
import subprocess
import sys

import conftest

PROBE = '''
import json, os, threading, time
from blade_osc.node_runtime import use_realtime_priority
early = threading.Thread(target=time.sleep, args=(2,)); early.start()  # running before
granted, text = use_realtime_priority(PRIORITY)
late = threading.Thread(target=time.sleep, args=(1,)); late.start()  # started after
policies = {tid: os.sched_getscheduler(int(tid)) for tid in os.listdir('/proc/self/task')}
print(json.dumps({'granted': granted, 'text': text, 'policies': list(policies.values()),
                  'fifo': os.SCHED_FIFO, 'other': os.SCHED_OTHER}))
'''


def run_probe(priority: int) -> dict:
    output = subprocess.run([sys.executable, '-c', PROBE.replace('PRIORITY', str(priority))],
                            capture_output=True, text=True, check=True, cwd=conftest.REPO,
                            env=os.environ).stdout
    return json.loads(output)


def test_zero_leaves_the_default_scheduling():
    result = run_probe(0)
    assert result['granted'] and result['text'].startswith('SCHED_OTHER')
    assert set(result['policies']) == {result['other']}


def test_a_priority_applies_to_every_thread_or_says_why_not():
    result = run_probe(7)
    assert len(result['policies']) >= 3  # main, early, late (and numpy's BLAS threads)
    if result['granted']:
        assert result['text'] == 'SCHED_FIFO 7'
        assert set(result['policies']) == {result['fifo']}
    else:  # an unprivileged CI runner: nothing changed, and the reason is given
        assert 'refused' in result['text'] and 'CAP_SYS_NICE' in result['text']
        assert set(result['policies']) == {result['other']}
