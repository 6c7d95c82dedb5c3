"""WakeupThread, the sim's real-time loop: calls on a fixed grid of absolute
deadlines, never before one, skipping the ones that passed, under the lock,
and none after stop(). Properties of the schedule, not timings: how late a
wake-up is belongs to the benchmark."""
import ctypes
import math
import threading
import time

import pytest

from blade_osc.node_runtime import WakeupThread

PERIOD_NS = 5_000_000
PR_GET_TIMERSLACK = 30  # <linux/prctl.h>


def run_thread(calls: int, slow_call: int | None = None):
    lock = threading.Lock()
    seen, done = [], threading.Event()

    def callback():
        seen.append((thread.next_call_ns, time.monotonic_ns(), lock.locked()))
        if len(seen) == slow_call:
            time.sleep(2.5 * PERIOD_NS * 1e-9)  # a call that outlasts two periods
        if len(seen) == calls:
            done.set()
    thread = WakeupThread(PERIOD_NS * 1e-9, callback, lock, 'test wake-ups')
    thread.start()
    first = thread.next_call_ns
    assert done.wait(10.0)
    thread.stop()
    return first, seen


def test_calls_fall_on_the_grid_never_early_and_under_the_lock():
    first, seen = run_thread(20)
    deadlines = [deadline for deadline, _, _ in seen]
    assert deadlines[0] == first
    assert all((d - first) % PERIOD_NS == 0 for d in deadlines)
    assert all(b > a for a, b in zip(deadlines, deadlines[1:]))
    assert all(called >= deadline for deadline, called, _ in seen)
    assert all(held for _, _, held in seen)


def test_the_wakeup_thread_sleeps_with_no_timer_slack_and_leaves_others_alone():
    # PR_GET_TIMERSLACK returns the calling thread's slack, ns. Only the loop's
    # thread is tightened: Linux's default 50 us stays on every other one.
    libc = ctypes.CDLL(None)
    before = libc.prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0)
    lock, slack, done = threading.Lock(), [], threading.Event()

    def callback():
        slack.append(libc.prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0))
        done.set()
    thread = WakeupThread(PERIOD_NS * 1e-9, callback, lock, 'test wake-ups')
    thread.start()
    assert done.wait(10.0)
    thread.stop()
    assert slack[0] == 1
    assert libc.prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0) == before


def test_deadlines_that_passed_during_a_long_call_are_skipped():
    first, seen = run_thread(8, slow_call=3)
    (slow_deadline, slow_start, _), (next_deadline, _, _) = seen[2], seen[3]
    # The next call is on the grid, at the first deadline after the long call
    # ended: the deadlines that passed are not called late, one by one.
    assert (next_deadline - first) % PERIOD_NS == 0
    assert next_deadline > slow_start + 2.5 * PERIOD_NS
    assert next_deadline - slow_deadline >= 3 * PERIOD_NS


def start_counting():
    lock, calls = threading.Lock(), []
    thread = WakeupThread(PERIOD_NS * 1e-9, lambda: calls.append(time.monotonic_ns()),
                          lock, 'test wake-ups')
    thread.start()
    while len(calls) < 3:
        time.sleep(0.001)
    return thread, lock, calls


def test_set_period_moves_the_next_deadline():
    thread, lock, calls = start_counting()
    with lock:
        before = time.monotonic_ns()
        thread.set_period(10.0)
        assert thread.next_call_ns >= before + 10_000_000_000
        count = len(calls)
    time.sleep(0.2)  # 40 periods of the old rate, far before the new deadline
    assert len(calls) == count
    thread.stop()  # in a 10 s sleep: stop() ends it within one slice
    assert not thread._thread.is_alive()


def test_no_call_after_stop():
    thread, lock, calls = start_counting()
    thread.stop()
    stopped = len(calls)
    time.sleep(0.1)  # 20 periods
    assert len(calls) == stopped and not thread._thread.is_alive()


def test_a_callback_that_raises_ends_the_loop_with_the_error_kept():
    lock = threading.Lock()

    def callback():
        raise KeyError('injected')
    thread = WakeupThread(PERIOD_NS * 1e-9, callback, lock, 'test wake-ups')
    thread.start()
    thread._thread.join(10.0)
    assert not thread._thread.is_alive()
    assert isinstance(thread.error, KeyError)
    assert not lock.locked()  # released on the way out
    thread.stop()  # harmless after the end


def test_an_error_in_a_wakeup_halts_the_sim_and_destroy_node_ends_the_thread():
    """In the sim: a bug in a wake-up halts the rig loudly (ERROR diagnostics,
    as a diverged state does) instead of ending the thread unseen, and
    destroy_node() stops the thread before the publishers go."""
    import rclpy
    from rclpy.context import Context

    from blade_osc.sim_node import SimNode
    context = Context()
    rclpy.init(context=context, args=[])
    try:
        node = SimNode(context=context)

        def broken(steps):
            raise ZeroDivisionError('injected')
        with node.lock:
            node.emulator.advance = broken
        deadline = time.monotonic() + 10.0
        while node.halt_reason is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert node.halt_reason is not None and 'ZeroDivisionError' in node.halt_reason
        thread = node.wakeups._thread
        assert thread.is_alive()  # idle while halted; ~/reset would run it again
        # ~/pause(false) does not claim to run it (~/step refuses alike).
        from std_srvs.srv import SetBool
        response = node._on_pause(SetBool.Request(data=False), SetBool.Response())
        assert not response.success and response.message.startswith('refused: halted'), \
            response.message
        node.destroy_node()
        assert not thread.is_alive()
    finally:
        rclpy.try_shutdown(context=context)


@pytest.mark.parametrize('failure', ['diverged', 'non-finite'])
def test_a_wakeup_that_fails_midway_publishes_the_samples_taken_before_it(failure):
    """A wake-up takes its samples while it integrates and publishes them after
    (sim_node._integrate_and_publish). If it fails midway, by a diverged step
    or a non-finite sample, the samples it had taken still go out, in order,
    and none after: the stream ends on the last good sample, the sim halts."""
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    from blade_osc.sim_node import SimNode
    context = Context()
    rclpy.init(context=context, args=[])
    try:
        # RTF 5 at 1 kHz publishing and integration: five samples a wake-up.
        node = SimNode(context=context, parameter_overrides=[
            Parameter('real_time_factor', value=5.0), Parameter('publish_rate', value=1000),
            Parameter('integration_rate', value=1000), Parameter('marker_rate', value=0.0)])
        assert node.steps_per_publish == 1
        published, injected = [], {}

        class Recorder:  # joint_states' publisher, keeping what it is given
            def __init__(self, publisher):
                self.publisher = publisher

            def publish(self, cdr):
                published.append(deserialize_message(bytes(cdr), JointState))
                self.publisher.publish(cdr)

            def __getattr__(self, name):
                return getattr(self.publisher, name)

        emulator = node.emulator
        advance, reactions = emulator.advance, emulator.reactions

        def pending(taking: int) -> bool:
            """A sample taken in this wake-up and not yet sent, besides any
            being taken now (`taking` 1; advance() is called after a sample)."""
            return emulator.step_count > 200 and emulator.step_count - taking > node._published_step

        def failing_advance(steps):
            if failure == 'diverged' and not injected and pending(0):
                injected['at'] = emulator.step_count
                emulator.failure = 'injected divergence'
                return False
            return advance(steps)

        def failing_reactions():
            if failure == 'non-finite' and not injected and pending(1):
                injected['at'] = emulator.step_count
                return math.nan, 0.0
            return reactions()
        with node.lock:
            node.joint_pub = Recorder(node.joint_pub)
            emulator.advance, emulator.reactions = failing_advance, failing_reactions
        deadline = time.monotonic() + 20.0
        while node.halt_reason is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert node.halt_reason is not None and injected, 'no failure with samples pending'
        with node.lock:
            stamps = [j.header.stamp.sec * 10**9 + j.header.stamp.nanosec for j in published]
            values = [v for j in published for v in (*j.position, *j.velocity, *j.effort)]
        assert len(stamps) > 1
        assert stamps == [stamps[0] + k * 1_000_000 for k in range(len(stamps))], 'a sample lost'
        # A divergence fails the step after the last good state, a non-finite
        # sample is that state itself: neither is published.
        last = injected['at'] if failure == 'diverged' else injected['at'] - 1
        assert stamps[-1] == last * 1_000_000
        assert all(map(math.isfinite, values))
        expected = 'injected divergence' if failure == 'diverged' else 'non-finite state'
        assert expected in node.halt_reason
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
