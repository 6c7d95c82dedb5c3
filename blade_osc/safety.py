"""The safety monitor's logic, without ROS (monitor_node.py is the ROS adapter).

From the state the rig publishes, `SafetyMonitor` rates four things:
  bead position   |x| against the end stops at +-L
  reaction R_y    |R_y| against ry_limit
  data freshness  age of the last joint_states and reaction_wrench (steady clock),
                  and samples missed between the received stamps
  forecast        the state integrated ahead under the last commanded omega law:
                  will |x| reach L or |R_y| exceed ry_limit within forecast_horizon?
and keeps the interlock, which latches on an ERROR or a STALE and holds until
reset_interlock() (the node's ~/reset).

Levels are diagnostic_msgs/DiagnosticStatus's, as plain ints, so that this
module needs no ROS. Times: `now` is steady-clock seconds (time.monotonic()),
`t` is the rig's sim time; the forecast works in sim time.
"""
from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass, field
from typing import NamedTuple

from scipy.optimize import brentq

from .integrator import RigIntegrator, step_problem
from .omega_law import OmegaRamp, setpoint_law, torque_law
from .params import ALL_FIELDS, RigParams, field_problem, starting_law_problem

OK, WARN, ERROR, STALE = 0, 1, 2, 3  # DiagnosticStatus.OK, WARN, ERROR, STALE
LEVEL_NAMES = {OK: 'OK', WARN: 'WARN', ERROR: 'ERROR', STALE: 'STALE'}
INTERLOCK_MODES = ('none', 'brake')
COMMAND_TOPICS = ('brake_torque', 'omega_cmd')
STREAMS = ('joint_states', 'reaction_wrench')
STATUS_NAMES = ('blade_monitor: bead position', 'blade_monitor: reaction R_y',
                'blade_monitor: data freshness', 'blade_monitor: forecast and interlock')
# Coarse on purpose: it keeps a 2 s forecast at 400 RK4 steps (a few ms of
# CPU). The bead's frequencies are ~3 rad/s, so RK4's error at 5 ms is far
# below what matters here, and brentq locates the crossing inside the step.
# A rig whose modes those steps would amplify is refused rather than forecast
# into noise: faster than STABLE_REACH / FORECAST_STEP = 500 1/s
# (integrator.step_problem; the default rig's are 3.2 1/s, the rotation's
# 100 1/s at max_omega).
FORECAST_STEP = 0.005  # s of sim time
# s, steady: how long a report of the rig's latch may hold true after this
# monitor released its own before it counts as a latch this monitor does not
# hold. An echo of its own (a report sent before the release, delivered after
# it) ends within DDS latency, when the sim reports the release; one that
# holds is the sim's own, latched on losing its monitor (interlock_lease).
# Two stale_timeouts: a stall of the sim that long trips STALE anyway, and
# ~/safe is false while the sim reports a latch, so waiting costs nothing.
ECHO_WINDOW = 1.0

# name: (default, unit, description, (low, high) or choices). The defaults
# match config/rig.yaml, which the node reads; these serve tests and scripts.
LIMIT_PARAMETERS = {
    'max_brake_torque': (10.0, 'N*m', 'brake torque the interlock commands (a sim listening '
                         "to ~/interlock brakes with its own); the simulator refuses larger "
                         '|brake_torque| commands', (1e-6, 1e6)),
    'max_angular_accel': (1.0, 'rad/s^2', 'slew rate at which omega tracks omega_cmd (the '
                          'forecast of an omega_cmd)', (1e-6, 1e6)),
    'max_omega': (100.0, 'rad/s', 'largest |omega_cmd| the simulator takes; the forecast '
                  'ignores larger ones, as the rig refuses them', (1e-6, 1e4)),
    'command_timeout': (0.0, 's', "the simulator's: it brakes with max_brake_torque when no valid "
                        'command came for this long in sim time, and the forecast assumes it '
                        '(0: off)', (0.0, 1e6)),
}
MONITOR_PARAMETERS = {
    'warn_fraction': (0.9, '', 'WARN from this fraction of L and of ry_limit', (0.01, 1.0)),
    'ry_limit': (10.0, 'N', 'ERROR when |R_y| exceeds this', (1e-6, 1e9)),
    'stale_timeout': (0.5, 's', 'STALE when joint_states or reaction_wrench has been silent '
                      'this long (steady clock)', (0.01, 60.0)),
    'interlock': ('brake', '', 'brake: on ERROR or STALE command max_brake_torque and latch '
                  'until ~/reset; none: report only', INTERLOCK_MODES),
    # Capped so that one forecast stays below ~2000 steps (~20 ms).
    'forecast_horizon': (2.0, 's', 'how far ahead in sim time the forecast looks; 0 turns '
                         'it off', (0.0, 10.0)),
    'publish_rate': (100, 'Hz', "the simulator's: its joint_states stamps are k/publish_rate "
                     's of sim time, so a longer step between two received ones is samples '
                     'this monitor never checked, counted with WARN (0: not checked)',
                     (0, 1_000_000)),
}
OWN_PARAMETERS = {**LIMIT_PARAMETERS, **MONITOR_PARAMETERS}


def parameter_problem(name: str, value) -> str | None:
    """Why `value` is not acceptable for monitor parameter `name`, or None."""
    if name in ALL_FIELDS:
        return field_problem(name, value)
    if name not in OWN_PARAMETERS:
        return f'{name}: unknown monitor parameter'
    _, unit, _, bounds = OWN_PARAMETERS[name]
    if isinstance(bounds[0], str):
        if value not in bounds:
            return f'{name} = {value!r}: must be one of {", ".join(bounds)}'
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return f'{name} = {value!r}: must be a real number' + (f' in {unit}' if unit else '')
    low, high = bounds
    if not (math.isfinite(value) and low <= value <= high):
        unit = f' {unit}' if unit else ''
        return f'{name} = {value}{unit}: must be a finite number in [{low:g}, {high:g}]{unit}'
    return None


@dataclass(frozen=True)
class MonitorConfig:
    """Everything the monitor is told about the rig and its limits, validated."""

    rig: RigParams = field(default_factory=RigParams)
    max_brake_torque: float = 10.0
    max_angular_accel: float = 1.0
    max_omega: float = 100.0
    command_timeout: float = 0.0
    warn_fraction: float = 0.9
    ry_limit: float = 10.0
    stale_timeout: float = 0.5
    interlock: str = 'brake'
    forecast_horizon: float = 2.0
    publish_rate: float = 100.0

    def __post_init__(self):
        for name in OWN_PARAMETERS:
            problem = parameter_problem(name, getattr(self, name))
            if problem:
                raise ValueError(problem)
            if name != 'interlock':
                object.__setattr__(self, name, float(getattr(self, name)))
        problem = starting_law_problem(self.rig, self.max_brake_torque, self.max_omega)
        if problem:
            raise ValueError(problem)
        problem = (self.forecast_horizon > 0.0 and step_problem(
            self.rig, FORECAST_STEP, max(self.rig.omega0, self.max_omega)))
        if problem:
            raise ValueError(f'{problem}: at the forecast\'s 5 ms steps (change the rig or '
                             'max_omega, or turn the forecast off with forecast_horizon 0)')
        # The sim's samples come every 1/publish_rate s of sim time, so at
        # least that far apart on the wall clock at real_time_factor <= 1:
        # below one period every sample is stale before the next comes (the
        # interlock latches for good), below two ordinary jitter trips it.
        if self.publish_rate > 0 and self.stale_timeout < 2.0 / self.publish_rate:
            raise ValueError(
                f'stale_timeout = {self.stale_timeout:g} s: must be at least two publish '
                f'periods (2/publish_rate = {2.0 / self.publish_rate:g} s); below one every '
                'sample is stale before the next comes, below two ordinary jitter trips it')

    @classmethod
    def from_values(cls, values: dict) -> 'MonitorConfig':
        """From flat parameter values (RigParams fields and the monitor's own)."""
        return cls().replace(**values)

    def replace(self, **changes) -> 'MonitorConfig':
        """A validated copy; RigParams fields go to `rig`, the rest to the monitor."""
        unknown = sorted(set(changes) - set(ALL_FIELDS) - set(OWN_PARAMETERS))
        if unknown:
            raise ValueError(f'unknown monitor parameter(s) {", ".join(unknown)}')
        rig = {name: value for name, value in changes.items() if name in ALL_FIELDS}
        own = {name: value for name, value in changes.items() if name in OWN_PARAMETERS}
        return dataclasses.replace(self, rig=self.rig.replace(**rig) if rig else self.rig,
                                   **own)


class RigState(NamedTuple):
    """One joint_states sample: sim time and the state the forecast starts from."""

    t: float  # s, sim time (header.stamp)
    theta: float
    x: float
    xdot: float
    z: float
    zdot: float
    omega: float


# -- levels -------------------------------------------------------------------

def position_level(x: float, half_length: float, warn_fraction: float) -> int:
    """OK below warn_fraction*L, WARN from there, ERROR on the end stop (|x| >= L)
    and for a position that is not a number: where the bead is is unknown."""
    if not math.isfinite(x) or abs(x) >= half_length:
        return ERROR
    return WARN if abs(x) >= warn_fraction * half_length else OK


def reaction_level(r_y: float, ry_limit: float, warn_fraction: float) -> int:
    """OK below warn_fraction*ry_limit, WARN from there, ERROR above ry_limit."""
    if not math.isfinite(r_y) or abs(r_y) > ry_limit:
        return ERROR
    return WARN if abs(r_y) >= warn_fraction * ry_limit else OK


def freshness_level(silences, stale_timeout: float) -> int:
    """STALE if any stream has been silent longer than stale_timeout, or if
    nothing ever arrived (silence None)."""
    return STALE if any(s is None or s > stale_timeout for s in silences) else OK


# -- forecast ---------------------------------------------------------------------

def describe_command(command) -> str:
    kind, value = command
    return f'{kind} {value:g} ' + ('N*m' if kind == 'brake_torque' else 'rad/s')


def brake_command(config: MonitorConfig) -> tuple[str, float]:
    """The brake the rig falls back to (interlock, command timeout)."""
    return ('brake_torque', config.max_brake_torque)


def omega_law_for(config: MonitorConfig, command, omega: float, t: float) -> OmegaRamp:
    """The omega law from (t, omega) on under `command` ((topic, value), or None:
    the parameters' brake_torque, which the rig runs until its first command).

    Every law is a ramp that depends only on the current omega, so building it
    from the latest state gives the rest of the law the rig is following."""
    kind, value = command or ('brake_torque', config.rig.brake_torque)
    if kind == 'brake_torque':
        return torque_law(omega, value, config.rig.shaft_inertia, t)
    if kind == 'omega_cmd':
        return setpoint_law(omega, value, config.max_angular_accel, t)
    raise ValueError(f'unknown command topic {kind!r}')


@dataclass(frozen=True)
class Forecast:
    t_from: float  # sim time of the state it starts from, s
    horizon: float  # s
    law: str  # the command it assumed
    time_to_limit: float | None  # s of sim time after t_from; None: no crossing in the horizon
    limit: str | None  # 'position' (|x| reaches L) or 'reaction' (|R_y| exceeds ry_limit)
    steps: int  # RK4 steps it took

    @property
    def crossing_time(self) -> float | None:
        return None if self.time_to_limit is None else self.t_from + self.time_to_limit


def forecast(config: MonitorConfig, state: RigState, command=None,
             step: float = FORECAST_STEP, brake_from: float | None = None) -> Forecast:
    """Whether and when, within forecast_horizon, |x| reaches L or |R_y|
    exceeds ry_limit, integrating from `state` under `command`, and from sim
    time `brake_from` on (the sim's command timeout; None: never) under the
    brake at max_brake_torque, from the first step that starts at or after
    it. The rig's end stop is not modelled: the forecast ends at the first
    crossing."""
    horizon = config.forecast_horizon
    brake = brake_command(config)
    timed_out = brake_from is not None and brake_from <= state.t
    if timed_out:
        command, brake_from = brake, None  # the rig brakes already
    kind, value = command or ('brake_torque', config.rig.brake_torque)
    law_text = describe_command((kind, value))
    if timed_out:
        law_text += ' (command timeout)'
    elif brake_from is not None:
        law_text += (f', then {describe_command(brake)} from t = {brake_from:.3f} s '
                     '(command timeout)')
    law = omega_law_for(config, command, state.omega, state.t)
    integrator = RigIntegrator(config.rig, step, law)
    integrator.state[:5] = [state.theta, state.x, state.xdot, state.z, state.zdot]
    if integrator.coupled:
        # omega is a state of a coupled shaft: under a torque it turns with
        # the bead's reaction torque too, as in the sim, not along the
        # uncoupled torque ramp (the integrator starts it at the law's omega,
        # which is state.omega).
        if kind == 'brake_torque':
            integrator.apply_brake_torque(value)
    length, ry_limit = config.rig.half_length, config.ry_limit

    def position_excess(t, s):
        return abs(s[1]) - length

    def reaction_excess(t, s):
        return abs(integrator.reactions_at(t, s)[0]) - ry_limit

    def result(time_to_limit=None, limit=None):
        return Forecast(state.t, horizon, law_text, time_to_limit, limit, integrator.step_count)

    start = integrator.state
    # The position limit is reached at |x| = L; the reaction one is exceeded above ry_limit.
    if position_excess(state.t, start) >= 0.0:
        return result(0.0, 'position')
    if reaction_excess(state.t, start) > 0.0:
        return result(0.0, 'reaction')
    for _ in range(math.ceil(horizon / step - 1e-9)):
        # (1e-9 s: a brake_from on the step grid is not missed by rounding)
        if brake_from is not None and integrator.t >= brake_from - 1e-9:
            integrator.apply_brake_torque(config.max_brake_torque)
            brake_from = None
            # The brake changes omega' at once, and R_y = m (2 omega x' + omega' x)
            # jumps with it: past ry_limit, that instant is the crossing (and the
            # search below needs the excess below 0 at the step's start; a jump
            # past it made brentq raise and the monitor exit).
            if reaction_excess(integrator.t, integrator.state) > 0.0:
                return result(integrator.t - state.t, 'reaction')
        t_before, before = integrator.t, tuple(integrator.state)
        if integrator.step():
            break  # diverged without crossing: cannot happen for a finite horizon
        crossings = []
        for limit, excess in (('position', position_excess), ('reaction', reaction_excess)):
            if excess(integrator.t, integrator.state) >= 0.0:
                # Where inside this step: re-integrate the step with a shorter one.
                h = brentq(lambda h: excess(t_before + h, integrator.advance(t_before, before, h)),
                           0.0, step, xtol=1e-9)
                crossings.append((h, limit))
        if crossings:
            h, limit = min(crossings)
            time_to_limit = t_before + h - state.t
            return result(time_to_limit, limit) if time_to_limit <= horizon else result()
    return result()


# -- the interlock and the monitor ----------------------------------------------------

class Interlock:
    """Latches on trip() (in mode 'brake') and stays latched until release()."""

    def __init__(self):
        self.latched = False
        self.reason: str | None = None
        self.trips = 0

    def trip(self, reason: str) -> bool:
        """Latch; True if it was not latched before."""
        if self.latched:
            return False
        self.latched, self.reason = True, reason
        self.trips += 1
        return True

    def release(self) -> None:
        self.latched, self.reason = False, None


@dataclass(frozen=True)
class Status:
    name: str
    level: int
    message: str
    values: dict  # key -> value, both str


@dataclass(frozen=True)
class Assessment:
    statuses: tuple  # of Status, in STATUS_NAMES order
    safe: bool  # no ERROR or STALE, interlock not latched
    tripped: bool  # the interlock latched during this assessment

    @property
    def levels(self) -> tuple:
        return tuple(status.level for status in self.statuses)


def _number(value: float | None, digits: int = 6) -> str:
    return '' if value is None else f'{value:.{digits}g}'


def _time(value: float | None) -> str:
    return '' if value is None else f'{value:.6f}'


class SafetyMonitor:
    def __init__(self, config: MonitorConfig):
        self.config = config
        self.interlock = Interlock()
        self.state: RigState | None = None
        self.r_y: float | None = None
        self.received = dict.fromkeys(STREAMS)  # stream -> steady time of its last message
        self.first_received: float | None = None  # steady time of the first message of any stream
        # Consecutive joint_states that repeat the previous state while something
        # moves: a frozen sensor (new stamps, old values). theta, x or z must
        # change wherever omega, x' or z' moves it by more than rounding (see
        # on_joint_state), so repeats then are no new data, and the stream is
        # treated as silent since its last changing sample.
        self.frozen_samples = 0
        # joint_states the sim published and this monitor never got (from the
        # stamps' steps; a reader that falls behind loses the oldest): the
        # limits were not checked there. WARN for stale_timeout after a gap.
        self.missed_samples = 0
        self.last_gap: tuple[float, int] | None = None  # (steady time, samples skipped)
        # Samples whose stamp repeats the previous one: no new data, so they
        # do not count as fresh (a stream re-sent or stuck on one stamp).
        self.repeated_samples = 0
        self.reaction_t: float | None = None  # stamp of the last reaction_wrench
        self.command = None  # (topic, value) last seen; None: the parameters' brake_torque
        self.last_forecast: Forecast | None = None
        self._forecast_due = False
        # The sim takes a new couple_shaft at its next ~/reset only, so the
        # forecast does too (on_joint_state sees the reset).
        self.couple_shaft = config.rig.couple_shaft
        # Sim time the sim's command timeout counts from: its last valid
        # command (as seen here, at the latest state's time) or reset (t = 0).
        # None: a command came before any state (the first state's time then).
        self.command_at: float | None = 0.0
        # Whether this monitor has latched or been reset yet: until then a
        # latch the rig reports is a previous monitor's (on_rig_interlock).
        self.interlock_decided = False
        # The rig's last report of the latch it obeys (on_rig_interlock); None before any.
        self.rig_interlocked: bool | None = None
        # When that report last turned true, and when this monitor last sent a
        # release (reset_interlock): steady seconds, for ECHO_WINDOW.
        self.rig_interlocked_since: float | None = None
        self.released_at: float | None = None
        # The rig's count of end-stop impacts last seen (on_end_stop_hits); None before any.
        self.end_stop_hits: int | None = None

    def config_problem(self, config: MonitorConfig) -> str | None:
        """Why the monitor refuses to switch to `config` now, or None."""
        if config.interlock == 'none' and self.interlock.latched:
            # Otherwise turning the interlock off would bypass ~/reset.
            return (f'interlock is latched ({self.interlock.reason}): call ~/reset before '
                    'setting interlock to none')
        if self.interlock.latched and config.max_brake_torque != self.config.max_brake_torque:
            # The latch brakes with it: no weaker brake while it holds.
            return (f'interlock is latched ({self.interlock.reason}) and brakes with '
                    'max_brake_torque: call ~/reset before changing it')
        return None

    def set_config(self, config: MonitorConfig) -> None:
        problem = self.config_problem(config)
        if problem:
            raise ValueError(problem)
        self.config = config
        if self.interlock.latched:
            self.command = self._latched_command()  # the brake the node now re-sends
        self._forecast_due = self.state is not None

    # -- inputs ------------------------------------------------------------
    def on_joint_state(self, now: float, state: RigState) -> bool:
        """Take a joint_states sample. True if sim time went backwards: the rig
        was reset, which puts it back on the parameters' brake_torque law."""
        previous = self.state
        restarted = previous is not None and state.t < previous.t
        if restarted:
            # A reset puts the rig back on the parameters' brake_torque, but
            # keeps the interlock's brake while the latch holds.
            self.command = self._latched_command()
            self.couple_shaft = self.config.rig.couple_shaft
            self.command_at = 0.0
            self.last_forecast = None
        advanced = previous is not None and state.t > previous.t
        # Where a speed moves its position by more than rounding over the interval
        # (shaft, bead or hub), equal samples are a frozen sensor. At rest, or with a
        # speed that has settled to a few ulps (a damped bead's x' ~ 1e-15 m/s, its x
        # a floating-point fixed point), they are the truth.
        frozen = advanced and state[1:] == previous[1:] and any(
            abs(speed) * (state.t - previous.t) > 1e-12 * max(1.0, abs(position))
            for position, speed in ((state.theta, state.omega), (state.x, state.xdot),
                                    (state.z, state.zdot)))
        self.frozen_samples = self.frozen_samples + 1 if frozen else 0
        repeated = previous is not None and state.t == previous.t
        self.repeated_samples += repeated
        rate = self.config.publish_rate
        if advanced and rate > 0.0 and math.isfinite(state.t):
            # The stamps' indices on the k/publish_rate grid, each rounded to
            # the nearest: the sim truncates a stamp to whole nanoseconds
            # (up to rate * 1e-9 of a period off), and a sample off the grid
            # (at a duration) rounds onto a neighbour, so neither is a gap.
            skipped = round(state.t * rate) - round(previous.t * rate) - 1
            if skipped > 0:
                self.missed_samples += skipped
                self.last_gap = (now, skipped)
        self.state = state
        if self.command_at is None:
            self.command_at = state.t
        if not (frozen or repeated):
            self._received('joint_states', now)
            self._forecast_due = True
        return restarted

    def on_reaction(self, now: float, r_y: float, t: float | None = None) -> None:
        """Take a reaction_wrench sample (t: its stamp, s of sim time). One
        that repeats the previous stamp is checked but is no new data."""
        repeated = t is not None and t == self.reaction_t
        self.r_y = r_y
        if t is not None:
            self.reaction_t = t
        self.repeated_samples += repeated
        if not repeated:
            self._received('reaction_wrench', now)

    def _received(self, stream: str, now: float) -> None:
        self.received[stream] = now
        if self.first_received is None:
            self.first_received = now

    def on_command(self, topic: str, value: float) -> bool:
        """Remember a command for the forecast; False if the rig would not
        follow it and so it is ignored: not finite, |brake_torque| above
        max_brake_torque, |omega_cmd| above max_omega, or any command while the
        interlock holds (the rig then brakes with max_brake_torque: a sim that
        obeys ~/interlock refuses drives and setpoints, and this monitor
        overrides them by re-sending its brake)."""
        if topic not in COMMAND_TOPICS:
            raise ValueError(f'unknown command topic {topic!r}')
        limit = self.config.max_brake_torque if topic == 'brake_torque' else self.config.max_omega
        if not math.isfinite(value) or abs(value) > limit or self.interlock.latched:
            return False
        self.command = (topic, float(value))
        self.command_at = self.state.t if self.state is not None else None
        self._forecast_due = True
        return True

    def on_rig_interlock(self, engaged: bool, take_over: bool = True,
                         now: float | None = None, other_writers: bool = False) -> bool:
        """The rig's own report of its interlock (the sim's ~/interlocked) at
        steady time `now`, kept, and with take_over the latch taken over if it
        is not this monitor's (take_over_rig_latch). True if it was."""
        if engaged and not self.rig_interlocked:
            self.rig_interlocked_since = now
        self.rig_interlocked = bool(engaged)
        return take_over and self.take_over_rig_latch(now, other_writers)

    def take_over_rig_latch(self, now: float | None = None, other_writers: bool = False) -> bool:
        """Take over a latch the rig reports that this monitor does not hold,
        so that this monitor reports it latched, its forecast assumes the
        brake, and its ~/reset releases it, as a restarted panel shows a
        safety relay's latch. Before this monitor has latched or been reset,
        any such report is a previous monitor's latch. After that a report
        may be an echo of this monitor's own latch (sent before a ~/reset,
        delivered after it), which must not latch again: it is taken over
        once it has held for ECHO_WINDOW after the later of its start and
        this monitor's last release (the sim's own latch, on losing this
        monitor while it hung or was inactive). Call it again as time passes
        (the node does at each tick). In interlock mode 'none' nothing is
        taken over (until the mode is 'brake': the node asks again then, and
        on activation). With other_writers (another monitor writes the rig's
        interlock topic), a report after this monitor has decided is that
        one's latch, not the rig's own: it is left to that monitor's reset
        (taken over, two monitors each re-publishing the latch the other just
        released could never be released one after the other). True if the
        latch was taken over."""
        if (not self.rig_interlocked or self.interlock.latched
                or self.config.interlock != 'brake'):
            return False
        if not self.interlock_decided:
            return self._trip("the rig was already interlocked (a previous monitor's latch)")
        if other_writers:
            return False
        since = max(t for t in (self.rig_interlocked_since, self.released_at, -math.inf)
                    if t is not None)
        if now is None or now - since < ECHO_WINDOW:
            return False
        return self._trip("the rig reports a latch this monitor does not hold (the sim's own, "
                          'latched when it lost this monitor: hung, inactive, or gone)')

    def on_end_stop_hits(self, hits: int, trip: bool = True) -> bool:
        """The rig's count of impacts on the end stops (the sim's
        ~/end_stop_hits). A new count above 0 is an impact, |x| = L within a
        step, and trips the interlock like a sample at |x| >= L: in bounce
        mode the bead leaves the stop within the step, so no sample need show
        it. That holds for a count that rises and for one that falls, which
        is a new sim that has already counted impacts since this monitor last
        heard (a reader keeps only the latest count). The first count seen is
        the baseline: impacts before this monitor ran are history, and a
        latch they caused is taken over by on_rig_interlock. Without trip
        (an inactive monitor) only the count is kept. True if it tripped."""
        previous, self.end_stop_hits = self.end_stop_hits, hits
        if not trip or previous is None or hits == previous or hits == 0:
            return False
        return self.config.interlock == 'brake' and self._trip(
            f'end stop hit: |x| reached L ({hits} impact(s) since the sim started; '
            f'{previous} before)')

    def on_end_stop_source_gone(self) -> None:
        """The sim that published the count is gone. A new one's impacts
        happen while this monitor watches, so its first count is compared
        with 0, not with the last count heard: a new sim that reached that
        same count before it was heard would otherwise pass unseen."""
        if self.end_stop_hits is not None:
            self.end_stop_hits = 0

    def update_forecast(self) -> Forecast | None:
        """Re-run the forecast if the state or the command changed since the last."""
        config = self.config
        if self.state is not None and not all(map(math.isfinite, self.state)):
            self.last_forecast = None  # nothing to forecast from (the interlock trips)
        elif self._forecast_due and self.state is not None and config.forecast_horizon > 0.0:
            if config.rig.couple_shaft != self.couple_shaft:
                config = config.replace(couple_shaft=self.couple_shaft)
            brake_from = None
            # Under the interlock's brake (latched, or kept after the release)
            # a timeout would brake the same.
            if config.command_timeout > 0.0 and self.command != brake_command(config):
                brake_from = self.command_at + config.command_timeout
            self.last_forecast = forecast(config, self.state, self.command, brake_from=brake_from)
        elif self.config.forecast_horizon == 0.0:
            self.last_forecast = None
        self._forecast_due = False
        return self.last_forecast

    # -- outputs -------------------------------------------------------------
    def ages(self, now: float) -> dict:
        """stream -> s since its last message, None if it never arrived."""
        return {stream: None if at is None else now - at for stream, at in self.received.items()}

    def silences(self, now: float) -> dict:
        """stream -> s it has been silent: since its last message, or for one
        that never arrived, since the first message of any (the rig's two
        streams start a few ms apart). All None before any data."""
        if self.first_received is None:
            return dict.fromkeys(STREAMS)
        return {stream: now - (at if at is not None else self.first_received)
                for stream, at in self.received.items()}

    def latch_condition(self, now: float) -> str | None:
        """Why the interlock must hold, or None: an ERROR, or data that stopped.
        Before any data has arrived there is nothing to protect yet (the rig may
        not be running), so silence then does not count."""
        config = self.config
        # Whatever publishes joint_states (the sim never publishes NaN; a
        # driver, a bag or a bridge may), a state that is not finite is unknown.
        if self.state is not None and not all(map(math.isfinite, self.state)):
            return 'joint_states not finite: the state of the rig is unknown'
        if self.state is not None and position_level(
                self.state.x, config.rig.half_length, config.warn_fraction) == ERROR:
            return f'bead position ERROR: |x| = {abs(self.state.x):g} m >= L'
        if self.r_y is not None and reaction_level(
                self.r_y, config.ry_limit, config.warn_fraction) == ERROR:
            return f'reaction ERROR: |R_y| = {abs(self.r_y):g} N > {config.ry_limit:g} N'
        silences = self.silences(now)
        if self.first_received is not None and freshness_level(
                silences.values(), config.stale_timeout) == STALE:
            silent = ' or '.join(self._stream_label(stream) for stream, silence
                                 in silences.items() if silence > config.stale_timeout)
            return f'data STALE: no {silent} for more than {config.stale_timeout:g} s'
        return None

    def assess(self, now: float) -> Assessment:
        """Rate everything now, and trip the interlock if it must hold."""
        reason = self.latch_condition(now)
        tripped = bool(reason) and self.config.interlock == 'brake' and self._trip(reason)
        statuses = (self._position_status(), self._reaction_status(),
                    self._freshness_status(now), self._forecast_status())
        safe = not self.interlock.latched and all(s.level in (OK, WARN) for s in statuses)
        return Assessment(statuses, safe, tripped)

    def reset_interlock(self, now: float) -> tuple[bool, str]:
        """Release the interlock; it re-latches at once if its condition holds,
        or if it (or the rig) is latched and no joint_states sample has arrived
        yet (a latch taken over before any state: nothing shows the rig is safe).
        Returns (released, message). In interlock mode 'none' the monitor does
        not command the interlock, so it refuses and changes nothing: its
        reset used to publish a release that freed a latch it never checked."""
        if self.config.interlock == 'none':
            return False, ('refused: interlock is none, so this monitor does not command the '
                           "rig's interlock (set interlock to brake, which takes a latch the "
                           'rig reports over, then reset)')
        # The node publishes the latch after a reset whatever it is: from now
        # on the rig's latch is this monitor's.
        self.interlock_decided = True
        self.released_at = now
        was_latched = self.interlock.latched
        self.interlock.release()
        reason = self.latch_condition(now)
        if reason is None and (was_latched or self.rig_interlocked) and self.state is None:
            reason = 'no joint_states received yet: the state of the rig is unknown'
        if reason:
            self._trip(reason)
            return False, f're-latched at once: {reason}'
        return True, 'interlock released' if was_latched else 'interlock was not latched'

    def _trip(self, reason: str) -> bool:
        """Latch the interlock. From then on the rig brakes with
        max_brake_torque (the sim's own, the same value when both nodes read
        one rig.yaml), and it keeps that brake after a release until a new
        command comes: the forecast assumes it."""
        tripped = self.interlock.trip(reason)
        if tripped:
            self.interlock_decided = True
            self.command = self._latched_command()
            self._forecast_due = self.state is not None
        return tripped

    def _latched_command(self):
        return brake_command(self.config) if self.interlock.latched else None

    # -- statuses ------------------------------------------------------------------
    def _position_status(self) -> Status:
        config, state = self.config, self.state
        length = config.rig.half_length
        values = {'half_length': _number(length),
                  'warn_at': _number(config.warn_fraction * length),
                  'end_stop_hits': '' if self.end_stop_hits is None else str(self.end_stop_hits)}
        if state is None:
            return Status(STATUS_NAMES[0], STALE, 'no joint_states yet', values)
        level = position_level(state.x, length, config.warn_fraction)
        if not all(map(math.isfinite, state)):
            level, message = ERROR, 'not finite: the state is unknown'
        else:
            message = {OK: 'inside', WARN: 'near the end stop', ERROR: 'on the end stop'}[level]
        values.update(x=_number(state.x, 9), abs_x_over_L=_number(abs(state.x) / length),
                      xdot=_number(state.xdot), sim_time=_time(state.t))
        return Status(STATUS_NAMES[0], level, f'{message}: x = {state.x:+.4f} m', values)

    def _reaction_status(self) -> Status:
        config = self.config
        values = {'ry_limit': _number(config.ry_limit),
                  'warn_at': _number(config.warn_fraction * config.ry_limit)}
        if self.r_y is None:
            return Status(STATUS_NAMES[1], STALE, 'no reaction_wrench yet', values)
        level = reaction_level(self.r_y, config.ry_limit, config.warn_fraction)
        values['R_y'] = _number(self.r_y)
        message = {OK: 'below the limit', WARN: 'near the limit', ERROR: 'above the limit'}[level]
        return Status(STATUS_NAMES[1], level, f'{message}: R_y = {self.r_y:+.3f} N', values)

    def _freshness_status(self, now: float) -> Status:
        timeout = self.config.stale_timeout
        ages, silences = self.ages(now), self.silences(now)
        values = {f'age_{stream}': _number(age, 3) for stream, age in ages.items()}
        values['stale_timeout'] = _number(timeout)
        values['sim_time'] = _time(self.state.t if self.state else None)
        level = freshness_level(silences.values(), timeout)
        if self.first_received is None:
            message = 'no data yet'
        elif level == STALE:
            message = 'silent: ' + ', '.join(
                f'{self._stream_label(stream)} for {silence:.2f} s'
                + (' (never arrived)' if ages[stream] is None else '')
                for stream, silence in silences.items() if silence > timeout)
        else:
            message = 'fresh'
            if self.last_gap is not None and now - self.last_gap[0] <= timeout:
                level = WARN
                message = (f'fresh, but samples missed: {self.last_gap[1]} joint_states '
                           f'skipped {now - self.last_gap[0]:.2f} s ago ({self.missed_samples} '
                           'in all): the limits were not checked there (publish_rate '
                           f'{self.config.publish_rate:g} Hz: is it the sim\'s?)')
        values['frozen_samples'] = str(self.frozen_samples)
        values['missed_samples'] = str(self.missed_samples)
        values['repeated_samples'] = str(self.repeated_samples)
        return Status(STATUS_NAMES[2], level, message, values)

    def _stream_label(self, stream: str) -> str:
        if stream == 'joint_states' and self.frozen_samples:
            return (f'changing joint_states ({self.frozen_samples} frozen samples: the same '
                    'state with new stamps while the rig moves)')
        return stream

    def _forecast_status(self) -> Status:
        config, interlock, result = self.config, self.interlock, self.last_forecast
        values = {'interlock': config.interlock,
                  'interlock_latched': 'true' if interlock.latched else 'false',
                  'latch_reason': interlock.reason or '',
                  'trips': str(interlock.trips),
                  # The sim's own report (~/interlocked): '' before any.
                  'rig_interlocked': ('' if self.rig_interlocked is None
                                      else 'true' if self.rig_interlocked else 'false'),
                  'brake_torque_on_trip': _number(config.max_brake_torque),
                  'forecast_horizon': _number(config.forecast_horizon),
                  'forecast_from_sim_time': _time(result.t_from if result else None),
                  'assumed_command': result.law if result else '',
                  'time_to_limit': _time(result.time_to_limit if result else None),
                  'predicted_limit_sim_time': _time(result.crossing_time if result else None),
                  'predicted_limit': (result.limit or '') if result else ''}
        if result is None:
            level = OK if config.forecast_horizon == 0.0 else STALE
            message = 'forecast off' if level == OK else 'no state to forecast from yet'
        elif result.limit:
            level = WARN
            message = (f'{result.limit} limit predicted in {result.time_to_limit:.3f} s '
                       f'under {result.law}')
        else:
            level = OK
            message = f'no limit within {config.forecast_horizon:g} s under {result.law}'
        if interlock.latched:
            level, message = ERROR, f'interlock latched ({interlock.reason}); {message}'
        return Status(STATUS_NAMES[3], level, message, values)
