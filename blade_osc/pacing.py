"""Real-time pacing: how many fixed steps are due at a wall-clock instant.

Sim time is step_count * dt. The schedule maps steady-clock time to a target
step count through an anchor (wall time, step) set at start, resume and
reset, and the real-time factor. A late wake-up integrates every missed step,
up to `max_catch_up` per wake-up, so sim time never drifts from the schedule
and never skips a step; late wake-ups are counted as overruns.
"""
from __future__ import annotations


class Pacer:
    def __init__(self, dt: float, real_time_factor: float, steps_per_wakeup: int,
                 max_catch_up: int):
        self.dt_ns = dt * 1e9
        self.real_time_factor = real_time_factor
        self.steps_per_wakeup = steps_per_wakeup
        self.max_catch_up = max_catch_up
        # Wake-ups that found a whole extra period of steps due (a missed
        # slot, whoever was late: the OS, the host or this process).
        self.overruns = 0
        # Wake-ups whose own work (integrating and publishing) took longer
        # than the wall time its steps stand for: the rig cannot keep this rate.
        self.work_overruns = 0
        self.throttled = 0  # wake-ups that hit max_catch_up (sim time lags the wall)
        self.anchor_ns = 0
        self.anchor_step = 0

    def work_done(self, started_ns: int, ended_ns: int, steps: int) -> None:
        """Count a wake-up whose work on `steps` steps took longer than the wall
        time they stand for (a catch-up of several periods may take as long)."""
        if steps > 0 and ended_ns - started_ns > steps * self.dt_ns / self.real_time_factor:
            self.work_overruns += 1

    def start(self, now_ns: int, step_count: int) -> None:
        self.anchor_ns, self.anchor_step = now_ns, step_count

    def target(self, now_ns: int) -> int:
        """The step count the schedule asks for at now_ns."""
        elapsed = (now_ns - self.anchor_ns) * self.real_time_factor
        return self.anchor_step + int(elapsed // self.dt_ns)

    def lag(self, now_ns: int, step_count: int) -> float:
        """How far sim time is behind the schedule, s of sim time (>= 0 when behind)."""
        return (self.target(now_ns) - step_count) * self.dt_ns * 1e-9

    def steps_due(self, now_ns: int, step_count: int) -> int:
        due = self.target(now_ns) - step_count
        if due >= 2 * self.steps_per_wakeup:
            self.overruns += 1
        if due > self.max_catch_up:
            self.throttled += 1
            return self.max_catch_up
        return max(due, 0)
