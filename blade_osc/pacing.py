"""Real-time pacing: how many fixed steps are due at a wall-clock instant.

Sim time is step_count * dt. The schedule maps steady-clock time to a target
step count through an anchor (wall time, step) set at start, resume and
reset, and the real-time factor. A late wake-up integrates every missed step,
up to `max_catch_up` per wake-up, so sim time never drifts from the schedule
and never skips a step; wake-ups that miss their slot are counted as overruns.

It also keeps the distributions of the periods between wake-ups and of
each wake-up's work (the periodicity and execution-time statistics a
ros2_control controller manager reports), in 10 us bins since the schedule
last started.
"""
from __future__ import annotations

BIN_NS = 10_000


class DurationHistogram:
    """Durations in BIN_NS bins: percentiles (a bin's upper edge, so they err
    on the long side by at most BIN_NS) and the exact maximum."""

    def __init__(self):
        self.counts = {}  # duration // BIN_NS -> how many
        self.max_ns = 0

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def add(self, duration_ns: int) -> None:
        key = duration_ns // BIN_NS
        self.counts[key] = self.counts.get(key, 0) + 1
        self.max_ns = max(self.max_ns, duration_ns)

    def percentile(self, q: float) -> float | None:
        """The q-th percentile, s (None: nothing recorded yet)."""
        total = self.total
        if total == 0:
            return None
        rank, seen = q / 100.0 * total, 0
        for key in sorted(self.counts):
            seen += self.counts[key]
            if seen >= rank:
                break
        return (key + 1) * BIN_NS * 1e-9


class Pacer:
    def __init__(self, dt: float, real_time_factor: float, period: float,
                 max_catch_up: int):
        self.dt_ns = dt * 1e9
        self.real_time_factor = real_time_factor
        self.period_ns = period * 1e9  # of the wake-ups, wall time
        self.max_catch_up = max_catch_up
        # Wake-ups that ended a whole period or more after their deadline,
        # whoever delayed them (the OS, the host or this process): the next
        # slot is missed and its steps are caught up at the one after
        # (bench/timer_floor.py counts its missed slots alike).
        self.overruns = 0
        # Wake-ups whose own work (integrating and publishing) took longer
        # than their period or their steps' wall time, whichever is longer:
        # the rig cannot keep this rate.
        self.work_overruns = 0
        self.throttled = 0  # wake-ups that hit max_catch_up (sim time lags the wall)
        self.anchor_ns = 0
        self.anchor_step = 0
        self.periods = DurationHistogram()  # between wake-ups
        self.work = DurationHistogram()  # of the wake-ups that had steps due
        self._last_wakeup_ns = None
        self._first_of_schedule = True  # see work_done

    def work_done(self, started_ns: int, ended_ns: int, steps: int, deadline_ns: int) -> None:
        """Record a wake-up's work on `steps` steps, and count it if it took
        longer than its period or than the wall time its steps stand for,
        whichever is longer (a catch-up of several periods may take as long),
        or if it ended a period or more past `deadline_ns`, the deadline it
        was woken for. In time, not in steps: where a period is not a whole
        number of steps, punctual wake-ups find one step more or less in
        turn. The first wake-up of a schedule is not judged: it may come from
        a sleep begun for the schedule before (WakeupThread sleeps in slices)."""
        first = self._first_of_schedule
        self._first_of_schedule = False
        if steps > 0:
            self.work.add(ended_ns - started_ns)
            allowed = max(self.period_ns, steps * self.dt_ns / self.real_time_factor)
            if ended_ns - started_ns > allowed and not first:
                self.work_overruns += 1
        if ended_ns - deadline_ns >= self.period_ns and not first:
            self.overruns += 1

    def start(self, now_ns: int, step_count: int) -> None:
        self.anchor_ns, self.anchor_step = now_ns, step_count
        # A pause, or a new real_time_factor, is not a period of this schedule.
        self.periods, self.work, self._last_wakeup_ns = (DurationHistogram(),
                                                         DurationHistogram(), None)
        self._first_of_schedule = True

    def record_wakeup(self, now_ns: int) -> None:
        if self._last_wakeup_ns is not None:
            self.periods.add(now_ns - self._last_wakeup_ns)
        self._last_wakeup_ns = now_ns

    def target(self, now_ns: int) -> int:
        """The step count the schedule asks for at now_ns."""
        elapsed = (now_ns - self.anchor_ns) * self.real_time_factor
        return self.anchor_step + int(elapsed // self.dt_ns)

    def lag(self, now_ns: int, step_count: int) -> float:
        """How far sim time is behind the schedule, s of sim time (>= 0 when behind)."""
        return (self.target(now_ns) - step_count) * self.dt_ns * 1e-9

    def steps_due(self, now_ns: int, step_count: int) -> int:
        due = self.target(now_ns) - step_count
        if due > self.max_catch_up:
            self.throttled += 1
            return self.max_catch_up
        return max(due, 0)
