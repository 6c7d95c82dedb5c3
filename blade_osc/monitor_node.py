"""blade_monitor: the rig's safety monitor over ROS 2 (executable `monitor`).

A thin adapter: the levels, the interlock and the forecast are in safety.py.
The same node as a lifecycle node: executable `monitor_lifecycle` (README: Managed bring-up).

Topics (relative names, like the simulator's; reliable, depth 10 unless said):
  subscribes  joint_states     sensor_msgs/JointState      the state (rotor, bead, lift joints);
                               depth 1000, as is reaction_wrench
              reaction_wrench  geometry_msgs/WrenchStamped R_y = force.y
              brake_torque     std_msgs/Float64            commands, for the forecast's omega law
              omega_cmd        std_msgs/Float64
              blade_sim/interlocked  std_msgs/Bool  (rig_interlock_topic) transient local: a
                               latch the sim obeys before this monitor has latched or been
                               reset is its predecessor's, and this monitor takes it over
              blade_sim/end_stop_hits  std_msgs/UInt32  transient local: the sim's impacts on
                               the end stops; a rise trips the interlock
  publishes   /diagnostics     diagnostic_msgs/DiagnosticArray  1 Hz and at once on a level change
              ~/safe           std_msgs/Bool  transient local, depth 1: on every change; false
                               until fresh data arrives, and while anything is ERROR or STALE
                               or the interlock is latched, or the sim reports a latch
              ~/interlock      std_msgs/Bool  transient local, depth 1: true on latching,
                               false on a ~/reset that releases it (nothing before the first
                               latch: a new monitor does not release its predecessor's); the
                               sim obeys it (interlock_topic: brakes, refuses drive commands);
                               its liveliness (interlock_lease) is asserted at each tick
                               while active, and the sim latches when it lapses
              brake_torque     max_brake_torque while the interlock is latched (interlock: brake),
                               for a rig that does not listen to ~/interlock
Service: ~/reset (Trigger) releases the interlock; it re-latches at once if the
condition still holds (success false, and the message says why).

The interlock (interlock: brake) latches on any ERROR and on STALE data, but
not before the first sample has arrived: a monitor started ahead of the rig
must not brake a rig that is not running yet. A sim that pauses (~/pause,
`duration`) stops publishing, so it goes STALE and trips the interlock too.
WARN is still safe. Freshness is judged on the steady clock, so it works
whatever /clock does; the forecast is in sim time (header stamps).
"""
from __future__ import annotations

import math
import time

from .dds import use_loopback_profile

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
    DurabilityPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy)
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Bool, Float64, UInt32  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from .node_runtime import (  # noqa: E402
    ConfigError, Entities, Managed, declare_checked, rig_parameter_specs, run_node,
    shared_parameter_names)
from .params import ALL_FIELDS  # noqa: E402
from .safety import OWN_PARAMETERS, MonitorConfig, RigState, SafetyMonitor  # noqa: E402
from .scenarios import config_dir, read_ros_parameters  # noqa: E402
from .sim_node import HARDWARE_ID, JOINT_NAMES, STREAM_DEPTH, STRUCTURAL_FIELDS  # noqa: E402

NODE_NAME = 'blade_monitor'
# The node's own parameters besides MonitorConfig's: (default, description, bounds, read-only).
TOPIC_PARAMETERS = {
    'rig_interlock_topic': ('blade_sim/interlocked', "the sim's report of the interlock it "
                            'obeys (std_msgs/Bool, transient local): a latch a previous monitor '
                            'left is taken over, reported and released by ~/reset ("": none)',
                            None, True),
    'interlock_lease': (1.0, 'liveliness lease offered on ~/interlock (manual by topic, '
                        'asserted at every 10 Hz tick while active), s: the sim latches its '
                        'interlock when it lapses; no longer than the sim\'s interlock_lease, '
                        'and 0 (none offered) or at least 3 ticks', (0.0, 60.0), True),
}
TICK_PERIOD = 0.1  # s, steady: forecast, freshness, and the latched brake re-sent at 10 Hz
DIAGNOSTICS_PERIOD = 1.0  # s, steady
# This monitor latched and the sim reports no latch for this long (DDS latency
# is ms): another writer released it, or the sim does not listen. The latch is
# then published again, every REASSERT_PERIOD while that lasts.
REASSERT_AFTER = 0.5  # s, steady
REASSERT_PERIOD = 1.0  # s, steady
# Fresh data for this long with nobody subscribed to ~/interlock all along: the
# rig's sim does not listen to this monitor's latch (a renamed or remapped node).
UNHEARD_AFTER = 5.0  # s, steady


def package_defaults() -> dict:
    """Defaults of config/rig.yaml (its `/**` section, and a blade_monitor one if any)."""
    return read_ros_parameters(config_dir() / 'rig.yaml', node_name=NODE_NAME)


def sim_time_of(stamp) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


class MonitorSteps(Entities):
    """The monitor's construction in the steps of a managed node: MonitorNode
    runs _configure() and _activate() in its constructor, MonitorLifecycleNode
    on the lifecycle transitions. While inactive the inputs still reach the
    core (so freshness is right at activation) but nothing is assessed,
    published or braked."""
    active = False

    def _configure(self) -> None:
        self._ready = False
        self._entities = []
        self._declare_all()
        try:
            config = MonitorConfig.from_values(
                {name: self.get_parameter(name).value for name in self._names})
        except ValueError as error:
            raise ConfigError(str(error)) from None
        self.core = SafetyMonitor(config)
        self._levels = None  # of the last published diagnostics
        self._safe = None  # last published ~/safe
        # Last published ~/interlock. False to start with, so that nothing is
        # published before the latch changes: a monitor started anew must not
        # release a latch its predecessor left in the sim; ~/reset does.
        self._interlocked = False
        self._unobeyed_since = None  # steady time the sim began reporting no latch while latched
        self._unheard_since = None  # steady time data flowed with nobody on ~/interlock
        self._unheard_warned = False
        self._reasserted_at = -math.inf

        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.diagnostics_pub = self._publisher(DiagnosticArray, '/diagnostics', reliable)
        self.safe_pub = self._publisher(Bool, '~/safe', latched)
        # The latch itself, for the sim to obey (its interlock_topic): the
        # re-sent brakes below leave a controller's command in force until
        # they arrive, the sim's own interlock not even for a step.
        # Its liveliness is this monitor's heartbeat for the sim's watchdog
        # (interlock_lease): asserted by hand at each tick, so it lapses when
        # the monitor stops assessing, whether it hangs, dies or is deactivated.
        lease = self.get_parameter('interlock_lease').value
        if 0 < lease < 3 * TICK_PERIOD:
            raise ConfigError(f'interlock_lease = {lease:g} s: 0 (none) or at least '
                              f'{3 * TICK_PERIOD:g} s, 3 ticks at which it is asserted')
        heartbeat = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.TRANSIENT_LOCAL)
        if lease > 0:
            heartbeat.liveliness = LivelinessPolicy.MANUAL_BY_TOPIC
            heartbeat.liveliness_lease_duration = Duration(seconds=lease)
        self.interlock_pub = self._publisher(Bool, '~/interlock', heartbeat)
        self.brake_pub = self._publisher(Float64, 'brake_torque', reliable)
        own = self._own
        # Every sample is checked, also after the OS stalls this process: with
        # depth 10 (0.1 s at publish_rate 100 Hz) a stall lost the oldest
        # samples, counted as missed though the sim sent them (seen in a full
        # test run). 1000 is the sim's own history with the package's DDS
        # profile (STREAM_DEPTH).
        stream = QoSProfile(depth=STREAM_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
        own(self.create_subscription(JointState, 'joint_states', self._on_joint_states, stream))
        own(self.create_subscription(WrenchStamped, 'reaction_wrench', self._on_reaction, stream))
        own(self.create_subscription(Float64, 'brake_torque',
                                     lambda msg: self._on_command('brake_torque', msg.data),
                                     reliable))
        own(self.create_subscription(Float64, 'omega_cmd',
                                     lambda msg: self._on_command('omega_cmd', msg.data),
                                     reliable))
        topic = self.get_parameter('rig_interlock_topic').value
        self._rig_interlock_sub = None
        if topic:
            try:
                self._rig_interlock_sub = own(self.create_subscription(
                    Bool, topic, self._on_rig_interlock, latched,
                    event_callbacks=SubscriptionEventCallbacks(
                        matched=self._on_rig_interlock_matched)))
            except InvalidTopicNameException as error:
                raise ConfigError(f'rig_interlock_topic = {topic!r}: {error}') from None
        # Remappable like any topic; the sim's ~/end_stop_hits.
        own(self.create_subscription(
            UInt32, 'blade_sim/end_stop_hits', self._on_end_stop_hits, latched,
            event_callbacks=SubscriptionEventCallbacks(matched=self._on_end_stop_hits_matched)))
        own(self.create_service(Trigger, '~/reset', self._on_reset))
        if not getattr(self, '_parameter_callbacks_added', False):
            self.add_on_set_parameters_callback(self._check_parameters)
            self.add_post_set_parameters_callback(self._apply_parameters)
            self._parameter_callbacks_added = True
        self._ready = True

    def _activate(self) -> None:
        steady = rclpy.clock.Clock(clock_type=rclpy.clock.ClockType.STEADY_TIME)
        self._timers_made = [
            self.create_timer(TICK_PERIOD, self._on_tick, clock=steady),
            self.create_timer(DIAGNOSTICS_PERIOD, lambda: self._evaluate(publish=True),
                              clock=steady)]
        self.active = True
        self._assert_liveliness()
        self._levels = self._safe = None  # publish both at once
        self._take_over_rig_latch()  # reported while this monitor was inactive
        self._evaluate(publish=True)
        config = self.core.config
        self.get_logger().info(
            f'monitoring: L = {config.rig.half_length:g} m, warn at {config.warn_fraction:g}, '
            f'ry_limit {config.ry_limit:g} N, stale after {config.stale_timeout:g} s, '
            f'interlock {config.interlock}, forecast {config.forecast_horizon:g} s')

    def _deactivate(self) -> None:
        for timer in getattr(self, '_timers_made', ()):  # none before a first activate
            self.destroy_timer(timer)
        self._timers_made = []
        self.active = False
        self.get_logger().info('monitor inactive: nothing assessed or published')

    # -- parameters -------------------------------------------------------
    def _declare_all(self) -> None:
        defaults = package_defaults()
        specs = rig_parameter_specs(defaults, STRUCTURAL_FIELDS)
        specs.update({name: (defaults.get(name, value),
                             f'{description}, {unit}' if unit else description, bounds, False)
                      for name, (value, unit, description, bounds) in OWN_PARAMETERS.items()})
        self._names = list(specs)  # MonitorConfig's
        specs.update({name: (defaults.get(name, value), *rest)
                      for name, (value, *rest) in TOPIC_PARAMETERS.items()})
        declare_checked(self, specs, known_elsewhere=shared_parameter_names())

    def _changed_config(self, changes) -> MonitorConfig:
        return self.core.config.replace(
            **{c.name: c.value for c in changes if c.name in self._names})

    @staticmethod
    def _config_value(config: MonitorConfig, name: str):
        return getattr(config.rig if name in ALL_FIELDS else config, name)

    def _check_parameters(self, changes) -> SetParametersResult:
        if not self._ready:
            return SetParametersResult(successful=True)
        try:
            config = self._changed_config(changes)
        except (ValueError, TypeError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        problem = self.core.config_problem(config)
        if problem:
            return SetParametersResult(successful=False, reason=problem)
        return SetParametersResult(successful=True)

    def _apply_parameters(self, changes) -> None:
        if self._ready:
            config = self._changed_config(changes)
            # What the interlock judges by, changed while it runs: in the log,
            # as a real rig's panel records a change of its trip settings.
            for name in self._names:
                old, new = self._config_value(self.core.config, name), \
                    self._config_value(config, name)
                if old != new:
                    self.get_logger().warning(f'{name} changed from {old!r} to {new!r} '
                                              '(a live change of what the monitor judges by)')
            self.core.set_config(config)
            if self.active:  # interlock none -> brake
                self._take_over_rig_latch()
            self._evaluate(publish=True)

    # -- inputs -------------------------------------------------------------
    def _on_joint_states(self, msg: JointState) -> None:
        index = {name: i for i, name in enumerate(msg.name)}
        try:
            rotor, bead, lift = (index[name] for name in JOINT_NAMES)
            state = RigState(sim_time_of(msg.header.stamp), msg.position[rotor],
                             msg.position[bead], msg.velocity[bead], msg.position[lift],
                             msg.velocity[lift], msg.velocity[rotor])
        except (KeyError, IndexError):
            self.get_logger().warning(
                f'joint_states without positions and velocities of {", ".join(JOINT_NAMES)}: '
                'ignored', throttle_duration_sec=5.0)
            return
        restarted = self.core.on_joint_state(time.monotonic(), state)
        self._evaluate()
        if restarted and self.core.interlock.latched:
            # A reset of the rig put it back on its initial torque: brake again now.
            self._brake()

    def _on_reaction(self, msg: WrenchStamped) -> None:
        self.core.on_reaction(time.monotonic(), msg.wrench.force.y, sim_time_of(msg.header.stamp))
        self._evaluate()

    # While inactive the reports are kept but latch nothing, as nothing is assessed.
    def _on_rig_interlock(self, msg: Bool) -> None:
        latched = self.core.on_rig_interlock(bool(msg.data), take_over=self.active,
                                             now=time.monotonic(),
                                             other_writers=self._other_interlock_writers())
        if latched:
            self._latched()
        self._evaluate(publish=latched)  # ~/safe may have waited for this report

    def _on_rig_interlock_matched(self, status) -> None:
        if status.current_count == 0:  # the sim is gone, and its report with it
            self.core.rig_interlocked = None

    def _take_over_rig_latch(self) -> None:
        """Take over a latch the sim reports that this monitor does not hold
        (SafetyMonitor.take_over_rig_latch: a previous monitor's, one reported
        while this monitor was inactive or in interlock none, or the sim's own
        on losing it), if a sim still publishes the report: the reader keeps a dead sim's last one,
        which is no latch anybody holds any more (asked here too, as the
        unmatched event may still be queued behind this call)."""
        subscription = self._rig_interlock_sub
        if subscription is not None and not subscription.get_publisher_count():
            self.core.rig_interlocked = None
        if self.core.take_over_rig_latch(time.monotonic(), self._other_interlock_writers()):
            self._latched()

    def _other_interlock_writers(self) -> bool:
        """Another writer (a second monitor) on this monitor's ~/interlock topic."""
        return self.count_publishers(self.interlock_pub.topic_name) > 1

    def _rig_data_fresh(self) -> bool:
        """The rig's data arrived within stale_timeout (a rig is running now)."""
        ages = self.core.ages(time.monotonic()).values()
        return any(age is not None and age <= self.core.config.stale_timeout for age in ages)

    def _on_end_stop_hits(self, msg: UInt32) -> None:
        if self.core.on_end_stop_hits(int(msg.data), trip=self.active):
            self._latched()
            self._evaluate(publish=True)

    def _on_end_stop_hits_matched(self, status) -> None:
        # The last writer gone (a sim that exited, or one killed, once its DDS
        # lease ran out): a new sim's impacts count from 0. Not when one of two
        # goes (a killed sim's writer outliving its successor's first count):
        # which count was whose is not known here, and the survivor's unchanged
        # count, served again, would read as impacts.
        if status.current_count == 0:
            self.core.on_end_stop_source_gone()

    def _latched(self) -> None:
        """The interlock just latched: brake, and say why."""
        self._brake()
        self.get_logger().error(f'interlock latched: {self.core.interlock.reason}; braking with '
                                f'{self.core.config.max_brake_torque:g} N*m until ~/reset')

    def _on_command(self, topic: str, value: float) -> None:
        self.core.on_command(topic, value)
        # Override at once any command but the brake itself (which is also
        # how the monitor's own brake comes back here), so that a controller
        # cannot drive the rig while the interlock holds.
        if self.core.interlock.latched and not (
                topic == 'brake_torque' and value == self.core.config.max_brake_torque):
            self._brake()

    # -- outputs ------------------------------------------------------------
    def _publish(self, publisher, msg) -> None:
        try:
            publisher.publish(msg)
        except Exception:
            if self.context.ok():
                raise
            # SIGINT/SIGTERM shut rclpy down under a running callback: nobody to tell.

    def _assert_liveliness(self) -> None:
        try:
            self.interlock_pub.assert_liveliness()
        except Exception:
            if self.context.ok():
                raise
            # Shut down under a running callback, as in _publish.

    def _brake(self) -> None:
        self._publish(self.brake_pub, Float64(data=self.core.config.max_brake_torque))

    def _on_tick(self) -> None:
        self._assert_liveliness()
        self._take_over_rig_latch()  # a report that held past the echo window
        self.core.update_forecast()
        self._evaluate()
        if self.core.interlock.latched:
            self._brake()
        self._reassert_unobeyed_latch()
        self._warn_if_unheard()

    def _warn_if_unheard(self) -> None:
        """The interlock pairs by name (the sim's interlock_topic is this node's
        ~/interlock): a renamed or remapped node unpairs it, and the sim, never
        having seen a monitor, reports nothing wrong. Say so once, here, where
        the rig's data shows a rig is running, until a subscriber appears."""
        now = time.monotonic()
        if (not self.active or self.core.config.interlock != 'brake'
                or not self._rig_data_fresh()
                or self.interlock_pub.get_subscription_count() > 0):
            self._unheard_since, self._unheard_warned = None, False
            return
        if self._unheard_since is None:
            self._unheard_since = now
        if now - self._unheard_since >= UNHEARD_AFTER and not self._unheard_warned:
            self._unheard_warned = True
            self.get_logger().warning(
                f'nobody subscribes to {self.interlock_pub.topic_name} although the rig '
                'publishes: its sim does not obey this latch (renamed or remapped? the sim '
                "listens on its interlock_topic); only the brake commands on "
                f'{self.brake_pub.topic_name} reach it')

    def _reassert_unobeyed_latch(self) -> None:
        """This monitor holds its latch and the sim reports none: the sim takes
        a release from any live writer on its interlock topic (a second
        monitor's ~/reset, a user's node), or does not listen. Publish the
        latch again (the sim latches on it; a repeat changes nothing there),
        so that a release needs every monitor's ~/reset, not just one."""
        now = time.monotonic()
        # (With the data stale the sim may be dead, its last report kept.)
        if not (self.active and self.core.interlock.latched
                and self.core.rig_interlocked is False and self._rig_data_fresh()):
            self._unobeyed_since = None
            return
        if self._unobeyed_since is None:
            self._unobeyed_since = now
        if (now - self._unobeyed_since < REASSERT_AFTER
                or now - self._reasserted_at < REASSERT_PERIOD):
            return
        if self._reasserted_at < self._unobeyed_since:  # once an episode
            self.get_logger().warning(
                f'the sim reports no interlock while this monitor holds its latch '
                f'({self.core.interlock.reason}): another writer released it, or the sim '
                'does not listen; publishing the latch again')
        self._reasserted_at = now
        self._publish(self.interlock_pub, Bool(data=True))

    def _evaluate(self, publish: bool = False) -> None:
        """Assess now; publish the diagnostics if asked or if a level changed,
        ~/safe if it changed, and brake if the interlock just latched."""
        if not self.active:
            return
        assessment = self.core.assess(time.monotonic())
        if assessment.tripped:
            self._latched()
        if publish or assessment.levels != self._levels:
            array = DiagnosticArray(status=[
                DiagnosticStatus(level=bytes([status.level]), name=status.name,
                                 message=status.message, hardware_id=HARDWARE_ID,
                                 values=[KeyValue(key=key, value=value)
                                         for key, value in status.values.items()])
                for status in assessment.statuses])
            # Sim time, as the sim stamps its own /diagnostics: one time base on the topic.
            state = self.core.state
            if state is None:
                array.header.stamp = Time()  # no sample yet: sim time has not started
            else:
                nanoseconds = round(state.t * 1e9)
                array.header.stamp = Time(sec=nanoseconds // 1_000_000_000,
                                          nanosec=nanoseconds % 1_000_000_000)
            self._publish(self.diagnostics_pub, array)
            self._levels = assessment.levels
        # Not safe while the sim's report of its latch may still be on its
        # way: DDS does not order topics, and the state may arrive before a
        # latch a previous monitor left, which this one is about to take over.
        # Nor while the sim reports a latch, whoever's: after a ~/reset, until
        # the sim has released it; one this monitor does not hold yet (within
        # the echo window), until it takes it over.
        safe = (assessment.safe and not self._awaiting_rig_report()
                and not self.core.rig_interlocked)
        if safe != self._safe:
            self._publish(self.safe_pub, Bool(data=safe))
            self._safe = safe
        if self.core.interlock.latched != self._interlocked:
            self._interlocked = self.core.interlock.latched
            self._publish(self.interlock_pub, Bool(data=self._interlocked))

    def _awaiting_rig_report(self) -> bool:
        """No report of the sim's latch yet, within stale_timeout of the first
        data: the sim publishes it from configure on, so it comes with the
        state; a rig without it (not this package's sim) is safe that much
        later. A bound in time, not the graph, which may list a publisher
        that never delivers."""
        core = self.core
        return (self._rig_interlock_sub is not None and core.rig_interlocked is None
                and core.first_received is not None
                and time.monotonic() - core.first_received <= core.config.stale_timeout)

    def _on_reset(self, request, response):
        if not self.active:
            # An inactive monitor publishes nothing, and a release it recorded
            # would go out at its activation unchecked against the rig's latch.
            response.success = False
            response.message = 'refused: the monitor is not active (activate it, then reset)'
            self.get_logger().warning(f'~/reset: {response.message}')
            return response
        response.success, response.message = self.core.reset_interlock(time.monotonic())
        # Two call sites: rclpy refuses one call site logging at two severities.
        if response.success:
            self.get_logger().info(f'~/reset: {response.message}')
        else:
            self.get_logger().warning(f'~/reset: {response.message}')
        if self.core.interlock.latched:
            self._brake()
        if self.core.config.interlock == 'brake':  # 'none' commands no interlock
            self._interlocked = None  # published whatever it is: the reset of a latch left behind
        self._evaluate(publish=True)
        return response


class MonitorNode(MonitorSteps, Node):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self._configure()
        self._activate()


class MonitorLifecycleNode(Managed, MonitorSteps, LifecycleNode):
    """blade_monitor as a managed node (executable `monitor_lifecycle`)."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self._declare_all()  # listed and settable while unconfigured (as SimLifecycleNode)


def main(args=None):
    raise SystemExit(run_node(MonitorNode, args))


def lifecycle_main(args=None):
    raise SystemExit(run_node(MonitorLifecycleNode, args))


if __name__ == '__main__':
    main()
