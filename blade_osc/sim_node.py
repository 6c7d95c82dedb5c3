"""blade_sim: the rig in real time over ROS 2 (executable `sim`).

Integrates the bead with the core's fixed-step RK4 at `integration_rate` on
the steady clock, scaled by `real_time_factor`; sim time is step_count*dt and
stamps every message, and /clock carries it so that other nodes can run with
use_sim_time:=true (as with Gazebo).

Topics (relative names, so a namespace or remapping moves them together):
  subscribes  brake_torque  std_msgs/Float64  N*m   > 0 brakes, < 0 drives
              omega_cmd     std_msgs/Float64  rad/s setpoint, tracked at max_angular_accel
              blade_monitor/interlock  std_msgs/Bool  (interlock_topic) the monitor's latch:
                            while true, brake with max_brake_torque, refuse drive/omega;
                            the same, latched, once its writer was live and lets its
                            liveliness lease (interlock_lease) lapse, until a live
                            monitor sends false (its ~/reset)
  publishes   joint_states     sensor_msgs/JointState     rotor_joint, bead_joint, lift_joint
              reaction_wrench  geometry_msgs/WrenchStamped frame `bead`: force (0, R_y, R_z)
              /clock           rosgraph_msgs/Clock         when publish_clock
              /diagnostics     diagnostic_msgs/DiagnosticArray  diagnostics_rate Hz, and on
                               a change of level
              ~/interlocked    std_msgs/Bool  transient local, depth 1: whether the sim is
                               obeying an interlock now, from configure on, on every change and
                               in every lifecycle state (a restarted monitor takes over a latch
                               left by its predecessor)
              ~/end_stop_hits  std_msgs/UInt32  transient local, depth 1: impacts on the end
                               stops since the sim started, with the first sample after each
                               (in bounce mode no sample need show |x| >= L; the monitor trips)
              rig_markers      visualization_msgs/MarkerArray  frame `base`, marker_rate Hz
Services: ~/reset (Trigger), ~/pause (SetBool), ~/step (Trigger, only while paused).
The README documents the parameters, efforts, QoS and what applies when.
The same node as a lifecycle node: executable `sim_lifecycle` (README: Managed bring-up).
"""
from __future__ import annotations

import functools
import math
import threading
import time
import traceback

from .dds import package_profile_in_use, use_loopback_profile

# The hard rule: DDS on loopback, and on Fast DDS whatever RMW_IMPLEMENTATION
# says, before rclpy is even imported (rcl checks that variable on import).
use_loopback_profile()

import rclpy  # noqa: E402
from builtin_interfaces.msg import Time  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from rcl_interfaces.msg import SetParametersResult  # noqa: E402
from rclpy.duration import Duration  # noqa: E402
from rclpy.event_handler import SubscriptionEventCallbacks  # noqa: E402
from rclpy.exceptions import InvalidTopicNameException  # noqa: E402
from rclpy.lifecycle import LifecycleNode  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import (  # noqa: E402
    DurabilityPolicy, LivelinessPolicy, QoSPolicyKind, QoSProfile, ReliabilityPolicy)
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Bool, Float64, UInt32  # noqa: E402
from std_srvs.srv import SetBool, Trigger  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from .cdr_template import CdrTemplate  # noqa: E402
from .emulator import END_STOPS, Emulator, Faults, Limits, rig_problem  # noqa: E402
from .markers import VALUE_COUNT, fill_rig_markers, geometry_values, rig_geometry  # noqa: E402
from .node_runtime import (  # noqa: E402
    ConfigError, Entities, Managed, WakeupThread, declare_checked, rig_parameter_specs,
    run_node, shared_parameter_names, use_realtime_priority)
from .pacing import Pacer  # noqa: E402
from .params import ALL_FIELDS, RigParams  # noqa: E402
from .scenarios import config_dir, read_ros_parameters  # noqa: E402

JOINT_NAMES = ['rotor_joint', 'bead_joint', 'lift_joint']
HARDWARE_ID = 'blade_rig'
# Applied from the next step.
LIVE_FIELDS = {'damping', 'k1', 'k2', 'axial_force', 'gravity',
               'friction_static', 'friction_kinetic', 'incline'}
# Accepted at once, used from the next ~/reset: they define the start of a run
# (couple_shaft decides whether omega is a state of the integrator).
INITIAL_FIELDS = {'omega0', 'brake_torque', 'x0', 'v0', 'z0', 'zdot0', 'couple_shaft'}
# Read-only: they change what the monitor and the URDF assume about the rig.
STRUCTURAL_FIELDS = {'mass', 'half_length', 'shaft_inertia', 'shaft_height'}
assert LIVE_FIELDS | INITIAL_FIELDS | STRUCTURAL_FIELDS == set(ALL_FIELDS)

# name: (default, description, range or choices, read_only)
SIM_PARAMETERS = {
    'integration_rate': (1000, 'integration steps per second of sim time, Hz', (10, 100000), True),
    'publish_rate': (100, 'state publications per second of sim time, Hz; must divide '
                     'integration_rate', (1, 100000), True),
    'real_time_factor': (1.0, 'sim seconds per wall-clock second', (0.01, 1000.0), False),
    'start_paused': (False, 'start paused (call ~/pause with false to run), so that '
                     'subscribers can connect before t = 0', None, True),
    'publish_clock': (True, 'publish /clock with the sim time', None, True),
    'max_catch_up': (0.1, 'most wall-clock time worth of steps (times real_time_factor) '
                     'integrated in one wake-up after a late one, s (never less than three '
                     'wake-up periods)',
                     (0.001, 10.0), False),
    'max_wakeup_rate': (1000.0, 'most wake-ups of the real-time loop per second of wall-clock '
                        'time, Hz: where publications fall due faster (a high real_time_factor) '
                        'each wake-up publishes every sample due at once', (1.0, 10000.0), False),
    'max_brake_torque': (10.0, 'largest |brake_torque| command accepted, N*m', (1e-6, 1e6), False),
    'max_omega': (100.0, 'largest |omega_cmd| accepted, rad/s', (1e-6, 1e4), False),
    'max_angular_accel': (1.0, 'slew rate at which omega tracks omega_cmd, rad/s^2',
                          (1e-6, 1e6), False),
    'duration': (0.0, 'pause when sim time reaches this, s (0: run until stopped)',
                 (0.0, 1e9), False),
    'end_stop': ('halt', 'at |x| = L the bead halts there (halt) or rebounds (bounce)',
                 END_STOPS, False),
    'restitution': (0.5, 'rebound speed / impact speed for end_stop = bounce', (0.0, 1.0), False),
    'realtime_priority': (0, 'SCHED_FIFO priority of the whole sim process (0: the default '
                          'scheduling); needs CAP_SYS_NICE or an rtprio limit', (0, 99), True),
    'interlock_topic': ('blade_monitor/interlock', "the safety monitor's interlock "
                        '(std_msgs/Bool, transient local): while true the sim brakes with '
                        'max_brake_torque and refuses drive and omega commands ("": none)', None,
                        True),
    'interlock_lease': (1.0, 'watchdog on the monitor: once a live writer on interlock_topic '
                        'was heard, the sim brakes with max_brake_torque and refuses drive and '
                        'omega commands while none asserts its liveliness within this lease (a '
                        'monitor that hangs, is killed, exits or is deactivated), s of wall-clock '
                        'time; writers must offer a lease no longer than this (0: no watchdog, '
                        'any writer; a lost monitor is only reported)', (0.0, 60.0), True),
    'command_timeout': (0.0, 'brake with max_brake_torque when no valid command came for this '
                        'long, s of sim time (0: off)', (0.0, 1e6), False),
    'marker_rate': (20.0, 'rig_markers publications per second of wall-clock time (a view, '
                    'not data: the latest published state), Hz (0: off)', (0.0, 100.0), True),
    'diagnostics_rate': (1.0, '/diagnostics publications per second of wall-clock time besides '
                         'the ones on a change of level, Hz', (0.1, 100.0), True),
    'marker_force_scale': (0.05, 'length of the reaction arrow in rig_markers per newton, m/N',
                           (0.0, 100.0), False),
    # Fault injection: what is published, never the integrator's state.
    'fault_freeze': (False, 'publish the last published state again (new stamps)', None, False),
    'fault_drop_fraction': (0.0, 'fraction of joint_states/reaction_wrench publications '
                            'dropped (seeded)', (0.0, 1.0), False),
    'fault_noise_std': (0.0, 'std of Gaussian noise on published positions and velocities '
                        '(m, rad, m/s, rad/s) and reaction forces (N)', (0.0, 1e3), False),
    'fault_seed': (0, 'seed of the fault injection (drops and noise)', (0, 2**31 - 1), False),
}
FAULT_NAMES = {'fault_freeze': 'freeze', 'fault_drop_fraction': 'drop_fraction',
               'fault_noise_std': 'noise_std'}
LIMIT_NAMES = ('max_brake_torque', 'max_omega', 'max_angular_accel', 'end_stop', 'restitution')


def package_defaults() -> dict:
    """Defaults of config/rig.yaml, the one place the rig's defaults are set."""
    return read_ros_parameters(config_dir() / 'rig.yaml')


def stamp_parts(step_count: int, integration_rate: int) -> tuple[int, int]:
    """(sec, nanosec) of the sim time step_count / integration_rate."""
    return divmod(step_count * 1_000_000_000 // integration_rate, 1_000_000_000)


def stamp_of(step_count: int, integration_rate: int) -> Time:
    sec, nanosec = stamp_parts(step_count, integration_rate)
    return Time(sec=sec, nanosec=nanosec)


# What the published messages hold; cdr_template packs the same layout fast.
def fill_joint_state(msg: JointState, stamp: Time, values) -> None:
    """values: positions (theta, x, z), velocities (omega, xdot, zdot), efforts."""
    msg.header.stamp = stamp
    msg.name = list(JOINT_NAMES)
    msg.position, msg.velocity, msg.effort = values[0:3], values[3:6], values[6:9]


def fill_reaction_wrench(msg: WrenchStamped, stamp: Time, values) -> None:
    """values: (R_y, R_z), the rod's reaction on the bead in frame `bead` (the
    URDF's bead link: the rod's axes, its origin at the bead). A wrench is
    taken about its frame's origin, and the force acts at the bead, so the
    torque is zero there (about the hub it would be x * (0, -R_z, R_y))."""
    msg.header.stamp = stamp
    msg.header.frame_id = 'bead'
    msg.wrench.force.y, msg.wrench.force.z = values


def fill_clock(msg: Clock, stamp: Time, values) -> None:
    msg.clock = stamp


# joint_states, reaction_wrench, /clock keep this many samples for a reliable
# reader that has not acknowledged them yet (README, QoS): 1 s at 1 kHz with
# the package's profile, whose 20 ms heartbeats keep so deep a history from
# blocking writes; 0.2 s with any other (Fast DDS's 3 s heartbeats).
STREAM_DEPTH, STREAM_DEPTH_OTHER_PROFILE = 1000, 200


def locked(method):
    """Run `method` holding the node's lock: the wake-up thread integrates
    and publishes while the executor runs the commands, services, parameter
    changes and diagnostics, all on the same rig."""
    @functools.wraps(method)
    def run(self, *args):
        with self.lock:
            return method(self, *args)
    return run


class SimRig(Entities):
    """The simulator's construction in the steps of a managed node: SimNode
    runs _configure() and _activate() in its constructor, SimLifecycleNode on
    the lifecycle transitions."""
    wakeups = None  # the WakeupThread of the real-time loop, while active
    diagnostics_timer = None
    markers_timer = None
    active = False

    def _configure(self) -> None:
        """Read and check the parameters (ConfigError says which and why), build
        the rig and its publishers, subscriptions and services."""
        self._ready = False
        self._entities = []
        if not hasattr(self, 'lock'):
            self.lock = threading.RLock()
        self._declare_all()
        get = self._value
        rate = get('integration_rate')
        publish_rate = get('publish_rate')
        if publish_rate > rate or rate % publish_rate:
            raise ConfigError(f'publish_rate = {publish_rate} Hz must divide integration_rate '
                              f'= {rate} Hz (states are published on whole steps)')
        self.integration_rate = rate
        self.steps_per_publish = rate // publish_rate
        granted, self.scheduling = use_realtime_priority(get('realtime_priority'))
        if not granted:
            self.get_logger().warning(f'realtime_priority: {self.scheduling}')
        dt = 1.0 / rate
        try:
            params = RigParams(**{name: get(name) for name in ALL_FIELDS})
            limits = Limits(**{name: get(name) for name in LIMIT_NAMES})
            self.emulator = Emulator(params, dt, limits)  # refuses a starting law past them
        except ValueError as error:
            raise ConfigError(str(error)) from None
        self.emulator.set_command_timeout(get('command_timeout'))
        self.faults = Faults(**{key: get(name) for name, key in FAULT_NAMES.items()},
                             seed=get('fault_seed'))
        self._timeout_logged = 0
        # The period and max_catch_up are set by _wakeup_period() on activation.
        self.pacer = Pacer(dt, get('real_time_factor'), dt, 1)
        self.paused = get('start_paused')
        self.halt_reason = None
        self._last_level = None
        self._refusals_since_log = 0

        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        # A recorder whose process the OS stalls for longer than the history
        # loses the oldest samples (depth 10: 10 ms, seen in the soak under
        # load; 200 at RTF 10: a 0.5 s stop lost 156 of 500); a KEEP_LAST
        # writer never blocks on a slow reader either way.
        self.stream_depth = (STREAM_DEPTH if package_profile_in_use()
                             else STREAM_DEPTH_OTHER_PROFILE)
        stream = QoSProfile(depth=self.stream_depth, reliability=ReliabilityPolicy.RELIABLE)
        self.joint_pub = self._publisher(JointState, 'joint_states', stream)
        self.wrench_pub = self._publisher(WrenchStamped, 'reaction_wrench', stream)
        self.diagnostics_pub = self._publisher(DiagnosticArray, '/diagnostics', reliable)
        self.clock_pub = (self._publisher(Clock, '/clock', stream)
                          if get('publish_clock') else None)
        latest = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
        self.markers_pub = (self._publisher(MarkerArray, 'rig_markers', latest)
                            if get('marker_rate') > 0.0 else None)
        self._last_published = None  # (sec, nanosec, theta, x, z, R_y, R_z) for rig_markers
        self._own(self.create_subscription(Float64, 'brake_torque', self._on_brake_torque,
                                           reliable))
        self._own(self.create_subscription(Float64, 'omega_cmd', self._on_omega_cmd, reliable))
        self.interlock_sub = None
        # The monitor's latch as last sent, and the watchdog on it: whether a
        # writer on interlock_topic is matched and (with a lease) alive now,
        # whether one was since configure, and whether it is gone (it exited,
        # hangs, was killed or deactivated). Without a lease that is only
        # reported (WARN); with one it latches the interlock (_lost_latch)
        # until a live monitor sends false, since a rig whose interlock is
        # gone is not safe.
        # A loss's latch outlives a cleanup and a new configure (like the lock):
        # nothing but a live monitor's false may release it.
        self._monitor_latch = False
        self._lost_latch = getattr(self, '_lost_latch', False)
        self._monitor_matched = self._monitor_alive = self._monitor_seen = False
        self._monitor_lost = False
        # A writer DDS will not match (no lease, or a longer one): its latch
        # would never be heard, so with a lease it latches like a monitor lost.
        self._monitor_incompatible = None
        self.interlock_lease = get('interlock_lease')
        if get('interlock_topic'):
            # Transient local: a sim started after the monitor latched gets the latch.
            # The lease is requested of any writer: the monitor asserts its
            # liveliness by hand (manual by topic) from its 10 Hz tick, so a
            # monitor whose executor hangs lets it lapse, which an automatic
            # one, asserted by the DDS threads, would not.
            qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
            if self.interlock_lease > 0:
                qos.liveliness = LivelinessPolicy.AUTOMATIC  # the weakest kind a writer may offer
                qos.liveliness_lease_duration = Duration(seconds=self.interlock_lease)
            try:
                self.interlock_sub = self._own(self.create_subscription(
                    Bool, get('interlock_topic'), self._on_interlock, qos,
                    event_callbacks=SubscriptionEventCallbacks(
                        matched=self._on_interlock_matched,
                        liveliness=self._on_interlock_liveliness,
                        incompatible_qos=self._on_interlock_incompatible)))
            except InvalidTopicNameException as error:
                raise ConfigError(f'interlock_topic = {get("interlock_topic")!r}: {error}') \
                    from None
        # What the sim obeys now, for a monitor started after a latch that its
        # predecessor left (it has no other way to learn of it). Not a
        # lifecycle publisher: an inactive sim still obeys and releases the
        # latch, and a report dropped then would leave a stale one cached.
        self.interlocked_pub = self._own(self.create_publisher(
            Bool, '~/interlocked', QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                              durability=DurabilityPolicy.TRANSIENT_LOCAL)))
        if self._lost_latch:
            self.emulator.set_interlock(True)
            self.get_logger().warning('the interlock latched when the monitor was lost still '
                                      "holds: braking until a live monitor's ~/reset")
        self.interlocked_pub.publish(Bool(data=self.emulator.interlocked))
        # An impact, which in bounce mode no published sample need show (the
        # bead leaves the stop within the step): the monitor's interlock trips on it.
        self.end_stop_hits_pub = self._publisher(
            UInt32, '~/end_stop_hits', QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                                  durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self._hits_published = None
        self._own(self.create_service(Trigger, '~/reset', self._on_reset))
        self._own(self.create_service(SetBool, '~/pause', self._on_pause))
        self._own(self.create_service(Trigger, '~/step', self._on_step))

        # Published as patched CDR bytes: this runs at up to max_wakeup_rate, and rclpy's
        # message conversion was half the cost of a publish (cdr_template.py).
        self.joint_cdr = CdrTemplate(JointState, fill_joint_state, 9)
        self.wrench_cdr = CdrTemplate(WrenchStamped, fill_reaction_wrench, 2)
        self.clock_cdr = CdrTemplate(Clock, fill_clock, 0)
        self.markers_cdr = CdrTemplate(MarkerArray, fill_rig_markers, VALUE_COUNT)

        if not getattr(self, '_parameter_callbacks_added', False):
            self.add_on_set_parameters_callback(self._check_parameters)
            self.add_post_set_parameters_callback(self._apply_parameters)
            self._parameter_callbacks_added = True
        self._published_step = None
        self._ready = True

    @locked
    def _activate(self) -> None:
        """Start the clock (from the current sim time) and the publishing."""
        steady = rclpy.clock.Clock(clock_type=rclpy.clock.ClockType.STEADY_TIME)
        # Its first call waits for the lock, so for the pacer's start below.
        self.wakeups = WakeupThread(self._wakeup_period(), self._on_wakeup, self.lock,
                                    'blade_sim wake-ups')
        self.wakeups.start()
        self.diagnostics_timer = self.create_timer(1.0 / self._value('diagnostics_rate'),
                                                   self._publish_diagnostics, clock=steady)
        if self.markers_pub is not None:
            self.markers_timer = self.create_timer(1.0 / self._value('marker_rate'),
                                                   self._publish_markers, clock=steady)
        self.active = True
        # A lifecycle publisher dropped whatever came while inactive: the
        # end-stop count, and the diagnostics (the next sample publishes them,
        # as a change of level from none).
        self._publish_end_stop_hits()
        self._last_level = None
        self._start_pacer()
        # The first sample (t = 0, or the initial state of a configure): not a
        # step off the publish grid, where a late wake-up's catch-up may have
        # left a deactivated rig; its next sample is the next publish instant.
        step = self.emulator.step_count
        if not self.paused and self._published_step != step and step % self.steps_per_publish == 0:
            self._publish_state()
        self.get_logger().info(
            f'rig running: {self.integration_rate} Hz integration, '
            f'{self.integration_rate // self.steps_per_publish} Hz publishing, '
            f'real_time_factor {self.pacer.real_time_factor}')

    def _deactivate(self) -> None:
        """Stop the clock: sim time stays where it is until _activate()."""
        self._stop_wakeups()  # not under the lock: its last call may be waiting for it
        for timer in (self.diagnostics_timer, self.markers_timer):
            if timer is not None:
                self.destroy_timer(timer)
        self.diagnostics_timer = self.markers_timer = None
        self.active = False
        self.get_logger().info(f'rig inactive: sim time frozen at t = {self.emulator.t:.6f} s')

    def _stop_wakeups(self) -> None:
        if self.wakeups is not None:
            self.wakeups.stop()
            self.wakeups = None

    def destroy_node(self):
        self._stop_wakeups()  # nothing publishes on entities being destroyed
        return super().destroy_node()

    def _refused_inactive(self, response):
        """The response of a service that would run the rig while inactive, else None."""
        if self.active:
            return None
        response.success, response.message = False, 'refused: the node is not active'
        return response

    def _start_pacer(self) -> None:
        """Run the schedule from the wake-up thread's next call on, from the
        current step: wake-ups then land just after step boundaries, so their
        ordinary jitter never shows as an extra step due, and an overrun is a
        wake-up late by a whole period. (Anchored anywhere else, a wake-up a
        few us early finds one step less due and the next one an extra step:
        one period's worth at 1 kHz publishing, an overrun for nothing.)"""
        self.pacer.start(self.wakeups.next_call_ns if self.wakeups is not None
                         else time.monotonic_ns(), self.emulator.step_count)

    def _wakeup_period(self) -> float:
        """Wall-clock period of the loop: one publish period of sim time, but
        no more than max_wakeup_rate wake-ups per second. Past it, a fast
        real_time_factor publishes several samples per wake-up: each wake-up
        has a fixed cost (70-90 us here: the thread's wake-up, cold caches),
        and a longer period leaves more slack for a late one to catch up in
        at the same duty cycle (README, Performance)."""
        factor = self.pacer.real_time_factor
        period = max(self.steps_per_publish / (self.integration_rate * factor),
                     1.0 / self._value('max_wakeup_rate'))
        self.pacer.period_ns = period * 1e9
        # In wall time, so that a fast real_time_factor does not turn an
        # ordinary few-ms hiccup into throttling; and never less than three
        # wake-ups' steps (the one after a missed slot is due two periods and
        # its own lateness), or a period longer than max_catch_up (a low
        # publish_rate or real_time_factor, a low max_wakeup_rate) would
        # throttle every wake-up and sim time would fall behind for good.
        self.pacer.max_catch_up = max(
            round(self._value('max_catch_up') * factor * self.integration_rate),
            3 * math.ceil(period * factor * self.integration_rate - 1e-9))
        return period

    # -- parameters -------------------------------------------------------
    def _declare_all(self) -> None:
        defaults = package_defaults()
        specs = rig_parameter_specs(defaults, STRUCTURAL_FIELDS)
        specs.update({name: (defaults.get(name, value), description, bounds, read_only)
                      for name, (value, description, bounds, read_only)
                      in SIM_PARAMETERS.items()})
        declare_checked(self, specs, known_elsewhere=shared_parameter_names())

    def _value(self, name: str):
        return self.get_parameter(name).value

    def _check_parameters(self, changes) -> SetParametersResult:
        if not self._ready:
            return SetParametersResult(successful=True)
        rig = {c.name: c.value for c in changes if c.name in ALL_FIELDS}
        try:
            params = self.emulator.params.replace(**rig)
            limits = {c.name: c.value for c in changes if c.name in LIMIT_NAMES}
            limits = Limits(**{**vars(self.emulator.limits), **limits})
            problem = (rig_problem(params, self.emulator.dt, limits)
                       or self.emulator.command_problem(limits))
            if problem:
                raise ValueError(problem)
            if (self.emulator.interlocked
                    and limits.max_brake_torque != self.emulator.limits.max_brake_torque):
                # The interlock brakes with it: no weaker brake while it holds.
                raise ValueError('max_brake_torque: the interlock holds and brakes with it; '
                                 "release it (the monitor's ~/reset) before changing it")
            for change in changes:
                if change.name in FAULT_NAMES:
                    reason = Faults.problem(FAULT_NAMES[change.name], change.value)
                    if reason:
                        raise ValueError(reason)
        except (ValueError, TypeError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    @locked
    def _apply_parameters(self, changes) -> None:
        if not self._ready:
            return
        # The limits first: the new rig was checked against them (an atomic change of
        # both), and set_params checks it again, against the limits in force.
        for change in changes:
            if change.name == 'max_angular_accel':
                self.emulator.set_max_angular_accel(change.value)
            elif change.name in LIMIT_NAMES:
                setattr(self.emulator.limits, change.name, change.value)
        rig = {c.name: c.value for c in changes if c.name in ALL_FIELDS}
        if rig:
            self.emulator.set_params(self.emulator.params.replace(**rig))
            waiting = sorted(set(rig) & INITIAL_FIELDS)
            if waiting:
                self.get_logger().info(f'{", ".join(waiting)} apply from the next ~/reset')
        for change in changes:
            if change.name in ('real_time_factor', 'max_wakeup_rate'):
                if change.name == 'real_time_factor':
                    self.pacer.real_time_factor = change.value
                if self.wakeups is not None:
                    self.wakeups.set_period(self._wakeup_period())
                self._start_pacer()
            elif change.name == 'max_catch_up':
                self._wakeup_period()  # recomputes the bound
            elif change.name == 'command_timeout':
                self.emulator.set_command_timeout(change.value)
            elif change.name in FAULT_NAMES:
                self.faults.configure(**{FAULT_NAMES[change.name]: change.value})
            elif change.name == 'fault_seed':
                self.faults.reseed(change.value)
        if any(change.name.startswith('fault_') for change in changes):
            active = self.faults.active()
            # WARN while faults are injected; their end is news, not a warning.
            if active == 'none':
                self.get_logger().info('fault injection: none (ended)')
            else:
                self.get_logger().warning(f'fault injection: {active}')
            self._publish_diagnostics()

    # -- commands -----------------------------------------------------------
    @locked
    def _on_brake_torque(self, msg: Float64) -> None:
        self._log_refusal(self.emulator.command_brake_torque(float(msg.data)))

    @locked
    def _on_omega_cmd(self, msg: Float64) -> None:
        self._log_refusal(self.emulator.command_omega(float(msg.data)))

    @locked
    def _on_interlock(self, msg: Bool) -> None:
        self._monitor_latch = bool(msg.data)
        if not msg.data and self._lost_latch and not self._monitor_alive:
            # Not from a live monitor: a sample kept by a writer that hangs, served
            # again to this subscription (transient local) after a new configure.
            self.get_logger().warning(
                f'a release on {self.interlock_sub.topic_name} from a writer not live: the '
                "interlock latched on losing the monitor holds until a live monitor's ~/reset")
        elif not msg.data:  # a live monitor's release (its ~/reset) ends a loss's latch too
            self._lost_latch = False
            self._monitor_incompatible = None
        if self._obey_interlock():
            self._publish_diagnostics()

    @locked
    def _on_interlock_matched(self, status) -> None:
        self._monitor_matched = status.current_count > 0
        self._watch_monitor()

    @locked
    def _on_interlock_liveliness(self, status) -> None:
        self._monitor_alive = status.alive_count > 0
        # A lapse counts even if the writer is alive again by the time the
        # event is taken (the counts are read then, the changes accumulated).
        self._watch_monitor(lapsed=status.not_alive_count_change > 0)

    @locked
    def _on_interlock_incompatible(self, status) -> None:
        try:
            self._monitor_incompatible = QoSPolicyKind(status.last_policy_kind).name
        except ValueError:
            self._monitor_incompatible = str(status.last_policy_kind)
        why = (f'a writer on {self.interlock_sub.topic_name} offers a QoS this sim cannot '
               f'match ({self._monitor_incompatible}; a writer must offer a liveliness lease no '
               f'longer than interlock_lease = {self.interlock_lease:g} s): its latch is not heard')
        if self.interlock_lease:
            self._latch_on_loss(why)
        else:
            self.get_logger().error(why)
        self._publish_diagnostics()

    def _latch_on_loss(self, why: str) -> None:
        """Latch the interlock on losing the monitor (interlock_lease > 0)."""
        self._lost_latch = True
        self.get_logger().error(f"{why}: braking with max_brake_torque until a live "
                                "monitor's ~/reset")
        self._obey_interlock()

    def _watch_monitor(self, lapsed: bool = False) -> None:
        present = self._monitor_matched and (self._monitor_alive or not self.interlock_lease)
        if lapsed and present and self.interlock_lease and not self._lost_latch:
            # Lapsed and alive again before the event was taken: lost all the same.
            self._latch_on_loss(f'a writer on {self.interlock_sub.topic_name} let its liveliness '
                                f'lapse (interlock_lease = {self.interlock_lease:g} s)')
            self._publish_diagnostics()
        self._monitor_seen = self._monitor_seen or present
        lost = self._monitor_seen and not present
        if lost == self._monitor_lost:
            return
        self._monitor_lost = lost
        topic = self.interlock_sub.topic_name
        if not lost:
            self.get_logger().info(
                f'a live monitor is back on {topic}' + (
                    ": the interlock holds until its ~/reset" if self._lost_latch else ''))
        elif self.interlock_lease:
            # Latched, not just held while it is gone: a monitor back (restarted, or one
            # that hung and resumed) takes the latch over from ~/interlocked, as after
            # any latch, and its ~/reset releases it; nothing releases it unseen.
            # Either way round: DDS may report a writer that left (an exit) as not alive
            # before it reports it unmatched, well within the lease.
            self._latch_on_loss(f'the monitor is gone (no live writer on {topic}: it left, or '
                                'did not assert its liveliness within interlock_lease = '
                                f'{self.interlock_lease:g} s)')
        else:
            self.get_logger().error(f'the monitor is gone (no writer on {topic}): nothing '
                                    'interlocks the rig until one is back (interlock_lease 0)')
        self._obey_interlock()
        self._publish_diagnostics()

    def _obey_interlock(self) -> bool:
        """Engage the emulator's interlock while the monitor's latch or a
        monitor loss's holds; release it when neither does. True if that
        changed it."""
        engaged = self._monitor_latch or self._lost_latch
        if engaged == self.emulator.interlocked:
            return False
        self.emulator.set_interlock(engaged)
        if engaged:
            self.get_logger().warning(
                f'interlock engaged: braking with max_brake_torque = '
                f'{self.emulator.limits.max_brake_torque:g} N*m, refusing drive and omega '
                'commands')
        else:
            self.get_logger().info('interlock released: the brake holds until the next command')
        self.interlocked_pub.publish(Bool(data=self.emulator.interlocked))
        return True

    def _log_refusal(self, reason: str | None) -> None:
        if reason is None:
            return
        # Throttled, so a flood of bad commands cannot flood the log; the
        # count of every refusal is in the diagnostics.
        self._refusals_since_log += 1
        counts = self.emulator.counters()
        if self.get_logger().warning(
                f'{reason} ({self._refusals_since_log} refused since the last such message; '
                f'in all commands_refused {counts["commands_refused"]}, interlock_refused '
                f'{counts["interlock_refused"]})',
                throttle_duration_sec=1.0):
            self._refusals_since_log = 0  # logged: count afresh up to the next one

    # -- the real-time loop ---------------------------------------------------
    def _on_wakeup(self) -> None:  # in the wake-up thread, holding the lock
        if self.paused or self.halt_reason:
            return
        started, steps_before = time.monotonic_ns(), self.emulator.step_count
        self.pacer.record_wakeup(started)
        try:
            self._integrate_and_publish(started)
        except Exception as error:
            # A bug: halt loudly, as for a diverged state (ERROR diagnostics,
            # the monitor's interlock), rather than end the thread unseen.
            self.get_logger().error(traceback.format_exc())
            self._halt(f'internal error in a wake-up: {error!r}')
            return
        # next_call_ns is the deadline of this call until the call returns.
        self.pacer.work_done(started, time.monotonic_ns(), self.emulator.step_count - steps_before,
                             self.wakeups.next_call_ns)

    def _integrate_and_publish(self, now: int) -> None:
        emulator = self.emulator
        due = self.pacer.steps_due(now, emulator.step_count)
        duration = self._value('duration')
        if duration > 0.0:
            left = round(duration * self.integration_rate) - emulator.step_count
            # Not `due` <= 0: a wake-up within a step of a resume has nothing due yet.
            if left <= 0:
                if self._published_step != emulator.step_count:
                    self._publish_state()  # a duration off the publish grid still ends in a sample
                self.paused = True
                self.get_logger().info(f'duration reached: paused at t = {emulator.t:.6f} s')
                self._publish_diagnostics()
                return
            due = min(due, left)
        # Integrate up to each publication instant and take its sample, so a
        # late wake-up publishes every sample it missed, at its own sim time.
        # The samples go out together after the integration: each write wakes
        # the subscribers' receive threads, which on two cores preempted the
        # integration between writes (at RTF 50, five samples a wake-up: 4-7x
        # fewer preemptions and ~10x fewer work overruns; README, Performance).
        samples = []
        while due > 0:
            chunk = min(due, self.steps_per_publish - emulator.step_count % self.steps_per_publish)
            if not emulator.advance(chunk):
                self._send_samples(samples)
                self._halt(emulator.failure)
                return
            due -= chunk
            if emulator.command_timeouts != self._timeout_logged:
                self._log_command_timeout()
            if emulator.step_count % self.steps_per_publish == 0:
                sample = self._take_sample()
                if isinstance(sample, str):
                    self._send_samples(samples)
                    self._halt(sample)
                    return
                samples.append(sample)
        self._send_samples(samples)

    def _publish_end_stop_hits(self, hits: int | None = None) -> None:
        """Publish `hits` (a sample's count), or else the emulator's count now;
        log a rise: each halt (one per ~/reset at most), a bounce at most once a second
        (a bouncing bead hits many times)."""
        emulator = self.emulator
        hits = emulator.end_stop_hits if hits is None else hits
        if self._hits_published is not None and hits > self._hits_published:
            # t_end_stop is since the last reset; None if that reset came
            # before the impact's sample went out (the run halted with it).
            first = ('' if emulator.t_end_stop is None else
                     f', the first since the start or reset at t = {emulator.t_end_stop:.6f} s')
            said = f'the bead hit the end stop: {hits} impact(s) since the sim started{first}; '
            # rclpy throttles per call site: a halt is never hidden behind a bounce's line.
            if emulator.halted:
                self.get_logger().warning(said + 'held there until ~/reset (end_stop halt)')
            elif emulator.limits.end_stop == 'bounce':
                self.get_logger().warning(
                    said + 'it rebounds or rests there (end_stop bounce)',
                    throttle_duration_sec=1.0)
            else:
                self.get_logger().warning(said + 'released by a ~/reset since',
                                          throttle_duration_sec=1.0)
        self._hits_published = hits
        self.end_stop_hits_pub.publish(UInt32(data=hits))

    def _log_command_timeout(self) -> None:
        self._timeout_logged = self.emulator.command_timeouts
        self.get_logger().warning(
            f'no valid command for command_timeout = {self.emulator.timed_out_after:g} s: '
            f'braking with max_brake_torque = {self.emulator.limits.max_brake_torque:g} N*m '
            f'from t = {self.emulator.timed_out_at:.6f} s until the next valid command '
            f'(timeout #{self._timeout_logged})')
        self._publish_diagnostics()

    def _publish_state(self) -> None:
        sample = self._take_sample()
        if isinstance(sample, str):
            self._halt(sample)
        else:
            self._send_samples((sample,))

    def _take_sample(self):
        """(step_count, end_stop_hits, values) of the state now, or the reason
        to halt if a value is not finite (the sim never publishes NaN)."""
        emulator = self.emulator
        theta, x, xdot, z, zdot = emulator.state
        omega, _ = emulator.omega()
        r_y, r_z = emulator.reactions()
        efforts = emulator.efforts()
        values = (theta, x, xdot, z, zdot, omega, r_y, r_z) + efforts
        if not all(map(math.isfinite, values)):
            return f'non-finite state at t = {emulator.t:.6f} s: {values}'
        return emulator.step_count, emulator.end_stop_hits, values

    def _send_samples(self, samples) -> None:
        for sample in samples:
            self._send_sample(*sample)

    def _send_sample(self, step_count: int, end_stop_hits: int, values: tuple) -> None:
        theta, x, xdot, z, zdot, omega, r_y, r_z = values[:8]
        efforts = values[8:]
        if end_stop_hits != self._hits_published:
            self._publish_end_stop_hits(end_stop_hits)
        sec, nanosec = stamp_parts(step_count, self.integration_rate)
        self._published_step = step_count
        if self.clock_pub is not None:
            self.clock_pub.publish(self.clock_cdr.pack(sec, nanosec, ()))
        faults = self.faults
        if faults.freeze or faults.drop_fraction > 0.0 or faults.noise_std > 0.0:
            published = faults.apply((theta, x, z, omega, xdot, zdot, r_y, r_z), efforts)
            if published is not None:
                (theta, x, z, omega, xdot, zdot, r_y, r_z), efforts = published
        else:
            published = True
        if published is not None:  # a dropped publication: /clock still runs
            self.joint_pub.publish(self.joint_cdr.pack(
                sec, nanosec, (theta, x, z, omega, xdot, zdot) + tuple(efforts)))
            self.wrench_pub.publish(self.wrench_cdr.pack(sec, nanosec, (r_y, r_z)))
            self._last_published = (sec, nanosec, theta, x, z, r_y, r_z)
        if self._level() != self._last_level:  # e.g. the bead reached an end stop
            self._publish_diagnostics()

    def _publish_markers(self) -> None:
        # Needs no lock: the tuple and the parameters are replaced whole,
        # never changed in place.
        last = self._last_published
        if last is None:
            return
        sec, nanosec, theta, x, z, r_y, r_z = last
        geometry = rig_geometry(self.emulator.params, theta, x, z, r_y, r_z,
                                self._value('marker_force_scale'))
        self.markers_pub.publish(self.markers_cdr.pack(sec, nanosec, geometry_values(geometry)))

    def _halt(self, reason: str) -> None:
        self.halt_reason = reason
        self.get_logger().error(f'halted: {reason}; call ~/reset to start again')
        self._publish_diagnostics()

    # -- services ---------------------------------------------------------------
    @locked
    def _on_reset(self, request, response):
        if not self.active:
            return self._refused_inactive(response)
        self.emulator.reset()
        self.halt_reason = None
        self._start_pacer()
        self._publish_state()
        self._publish_diagnostics()
        response.success, response.message = True, 'reset to t = 0 and the initial state'
        return response

    @locked
    def _on_pause(self, request, response):
        if not self.active:
            return self._refused_inactive(response)
        refusal = None if request.data else self._resume_refusal()
        if refusal:
            # Answering 'running' would claim a run that is not happening.
            response.success, response.message = False, refusal
            return response
        if not request.data and self.paused:
            self._start_pacer()
            if self._published_step != self.emulator.step_count:
                self._publish_state()  # the t = 0 sample of a paused start
        self.paused = request.data
        response.success = True
        response.message = 'paused' if self.paused else 'running'
        return response

    def _resume_refusal(self) -> str | None:
        """Why pause(false) cannot make the sim run, or None."""
        if self.halt_reason:
            return f'refused: halted ({self.halt_reason}); ~/reset first'
        duration = self._value('duration')
        if duration > 0.0 and self.emulator.step_count >= round(duration * self.integration_rate):
            return (f'refused: at the duration ({duration:g} s); raise duration or ~/reset '
                    'first')
        return None

    @locked
    def _on_step(self, request, response):
        if not self.active:
            return self._refused_inactive(response)
        if not self.paused:
            response.success, response.message = False, 'refused: ~/step works only while paused'
            return response
        if self.halt_reason:
            response.success, response.message = False, f'refused: halted ({self.halt_reason})'
            return response
        steps = self.steps_per_publish - self.emulator.step_count % self.steps_per_publish
        if self.emulator.advance(steps):
            self._publish_state()
        else:
            self._halt(self.emulator.failure)
        response.success = self.halt_reason is None
        response.message = f't = {self.emulator.t:.6f} s'
        return response

    # -- diagnostics --------------------------------------------------------------
    def _level(self) -> bytes:
        if self.halt_reason or self._wakeup_error():
            return DiagnosticStatus.ERROR
        if (self.emulator.latched_at or self.emulator.timed_out or self.emulator.interlocked
                or self._monitor_lost or self._monitor_incompatible
                or self.faults.active() != 'none'):
            return DiagnosticStatus.WARN
        return DiagnosticStatus.OK

    def _wakeup_error(self):
        return self.wakeups.error if self.wakeups is not None else None

    @locked  # whole: a snapshot published after a newer one would undo an ERROR
    def _publish_diagnostics(self) -> None:
        emulator = self.emulator
        status = DiagnosticStatus(name='blade_sim: simulator', hardware_id=HARDWARE_ID,
                                  level=self._level())
        if self._wakeup_error():
            status.message = f'wake-up loop ended: {self._wakeup_error()!r}; restart the node'
        elif self.halt_reason:
            status.message = f'halted: {self.halt_reason}'
        elif emulator.latched_at:
            status.message = f'bead on the end stop at x = {emulator.latched_at:+g} m'
        elif emulator.interlocked:
            status.message = ('interlock engaged: braking with max_brake_torque, drive and '
                              'omega commands refused')
        elif emulator.timed_out:
            status.message = (f'command timeout: braking with max_brake_torque since no valid '
                              f'command came for {emulator.timed_out_after:g} s')
        else:
            status.message = 'paused' if self.paused else 'running'
        if self._monitor_lost and self.interlock_lease:
            status.message += (' (monitor gone: no live writer on interlock_topic; latched until '
                               "a live monitor's ~/reset)")
        elif self._monitor_lost:
            status.message += (' (monitor gone: no writer on interlock_topic, nothing interlocks '
                               'the rig)')
        elif self._lost_latch:
            status.message += (" (latched when the monitor was gone: the monitor's ~/reset "
                               'releases it)')
        if self._monitor_incompatible:
            status.message += (f' (a writer on interlock_topic is not matched: incompatible '
                               f'{self._monitor_incompatible}, its latch is not heard)')
        if self.faults.active() != 'none':
            status.message += f' (fault injection: {self.faults.active()})'
        now = time.monotonic_ns()
        # Behind the schedule only while it runs: paused, halted or inactive
        # there is none (it restarts from the current step).
        running = self.active and not self.paused and not self.halt_reason
        lag = max(0.0, self.pacer.lag(now, emulator.step_count)) if running else 0.0

        def ms(histogram, q):
            duration = histogram.percentile(q)
            return '' if duration is None else f'{duration * 1e3:.2f}'
        periods, work = self.pacer.periods, self.pacer.work
        values = {'sim_time': f'{emulator.t:.6f}', 'mode': emulator.mode,
                  'command': f'{emulator.command:g}',
                  'overruns': str(self.pacer.overruns),
                  'work_overruns': str(self.pacer.work_overruns),
                  'catch_up_throttled': str(self.pacer.throttled),
                  # Since the schedule last started (activation, resume, reset, a new RTF).
                  'wakeup_period_p50_ms': ms(periods, 50),
                  'wakeup_period_p99_ms': ms(periods, 99),
                  'wakeup_period_max_ms': f'{periods.max_ns * 1e-6:.3f}',
                  # Each wake-up's integrating and publishing (its execution time).
                  'wakeup_work_p50_ms': ms(work, 50),
                  'wakeup_work_p99_ms': ms(work, 99),
                  'wakeup_work_max_ms': f'{work.max_ns * 1e-6:.3f}',
                  'lag_s': f'{lag:.6f}',
                  'real_time_factor': f'{self.pacer.real_time_factor:g}',
                  'scheduling': self.scheduling,
                  'stream_depth': str(self.stream_depth),
                  # Subscriptions each writer has matched in DDS (not just seen
                  # in the ROS graph): what a launcher waits for before t = 0.
                  'subscribers_joint_states': str(self.joint_pub.get_subscription_count()),
                  'subscribers_reaction_wrench': str(self.wrench_pub.get_subscription_count()),
                  'subscribers_clock': (str(self.clock_pub.get_subscription_count())
                                        if self.clock_pub is not None else ''),
                  't_end_stop': ('' if emulator.t_end_stop is None
                                 else f'{emulator.t_end_stop:.6f}')}
        values.update({name: str(count) for name, count in emulator.counters().items()})
        values.update({'command_timeout': f'{emulator.command_timeout:g}',
                       'timed_out': str(emulator.timed_out).lower(),
                       'interlocked': str(emulator.interlocked).lower(),
                       # The interlock's two causes: the monitor's latch, and the
                       # monitor's loss (with interlock_lease > 0); and the monitor gone now.
                       'monitor_latch': str(self._monitor_latch).lower(),
                       'monitor_lost_latch': str(self._lost_latch).lower(),
                       'monitor_lost': str(self._monitor_lost).lower(),
                       # A monitor renamed or remapped away from interlock_topic shows here as 0.
                       'interlock_publishers': (
                           str(self.count_publishers(self.interlock_sub.topic_name))
                           if self.interlock_sub is not None else ''),
                       'faults': self.faults.active(),
                       'fault_seed': str(self.faults.seed),
                       'publications_dropped': str(self.faults.dropped_publications),
                       'publications_frozen': str(self.faults.frozen_publications)})
        status.values = [KeyValue(key=key, value=value) for key, value in values.items()]
        array = DiagnosticArray(status=[status])
        array.header.stamp = stamp_of(emulator.step_count, self.integration_rate)
        self.diagnostics_pub.publish(array)
        self._last_level = status.level


class SimNode(SimRig, Node):
    def __init__(self, **kwargs):
        super().__init__('blade_sim', **kwargs)
        self._configure()
        self._activate()


class SimLifecycleNode(Managed, SimRig, LifecycleNode):
    """blade_sim as a managed node (executable `sim_lifecycle`): configure reads
    and checks the parameters, activate starts the clock and the publishing,
    deactivate freezes both, cleanup releases everything."""

    def __init__(self, **kwargs):
        super().__init__('blade_sim', **kwargs)
        # Declared now, as ROS 2's managed nodes do: listed and settable while
        # unconfigured, and configure reads what was set (ConfigError here
        # for a parameter file it cannot start with).
        self._declare_all()


def main(args=None):
    raise SystemExit(run_node(SimNode, args))


def lifecycle_main(args=None):
    raise SystemExit(run_node(SimLifecycleNode, args))


if __name__ == '__main__':
    main()
