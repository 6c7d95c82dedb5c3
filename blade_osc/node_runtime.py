"""What every executable of the package does around its node: keep DDS on
loopback (before rclpy starts), init rclpy with the command line's --ros-args,
spin on the chosen executor, and shut down cleanly on Ctrl-C or SIGTERM.
"""
from __future__ import annotations

import sys
import threading
import time
import traceback

from .dds import use_loopback_profile


class ConfigError(Exception):
    """A parameter file or parameter the node cannot start with; says which and why."""


# Parameters rclpy declares itself.
BUILTIN_PARAMETERS = {'use_sim_time', 'start_type_description_service'}


def descriptor(name: str, description: str, bounds, read_only: bool, value):
    """A ParameterDescriptor with the type, range or choices of a parameter."""
    from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                    ParameterType)
    result = ParameterDescriptor(name=name, description=description, read_only=read_only)
    if isinstance(value, bool):
        result.type = ParameterType.PARAMETER_BOOL
    elif isinstance(value, int):
        result.type = ParameterType.PARAMETER_INTEGER
        result.integer_range = [IntegerRange(from_value=bounds[0], to_value=bounds[1], step=1)]
    elif isinstance(value, float):
        result.type = ParameterType.PARAMETER_DOUBLE
        result.floating_point_range = [FloatingPointRange(from_value=float(bounds[0]),
                                                          to_value=float(bounds[1]))]
    else:
        result.type = ParameterType.PARAMETER_STRING
        if bounds:  # choices; None: any string
            result.additional_constraints = 'one of: ' + ', '.join(bounds)
    return result


def rig_parameter_specs(defaults: dict, read_only: set) -> dict:
    """declare_checked specs of every RigParams field: the default from
    config/rig.yaml, description, unit and range from params.ALL_FIELDS (the
    paper's and the richer model's)."""
    from .params import ALL_FIELDS, RigParams
    return {name: (defaults.get(name, getattr(RigParams, name)),
                   f'{spec.description}, {spec.unit}', (spec.low, spec.high), name in read_only)
            for name, spec in ALL_FIELDS.items()}


def tool_parameter_names() -> set:
    """The parameters of the package's governor and player: a "/**" file
    shared by every node of the rig may hold them, which is no typo."""
    from .governor import parameter_defaults
    from .player import PARAMETERS
    return set(parameter_defaults()) | set(PARAMETERS)


def shared_parameter_names() -> set:
    """Keys a shared "/**" file may hold for the package's other nodes:
    config/rig.yaml's and the tools'. Not typos, whichever node reads them."""
    from .scenarios import config_dir, read_ros_parameters
    return set(read_ros_parameters(config_dir() / 'rig.yaml')) | tool_parameter_names()


def declare_checked(node, specs: dict, known_elsewhere: set = frozenset()) -> None:
    """Declare every parameter of specs {name: (default, description, bounds,
    read_only)}, refusing to start (ConfigError naming the key) on a
    parameter-file key nobody knows, a wrong type or an out-of-range value:
    rclpy would ignore the first and raise cryptically on the others."""
    from rclpy.exceptions import (InvalidParameterTypeException,
                                  InvalidParameterValueException, ParameterException)
    # rclpy offers no public accessor for the overrides it parsed.
    overrides = set(getattr(node, '_parameter_overrides', {}))
    # Keys the package's other nodes take (config/rig.yaml) are theirs, not typos.
    unknown = sorted(overrides - set(specs) - set(known_elsewhere) - BUILTIN_PARAMETERS)
    if unknown:
        raise ConfigError(f'unknown parameter(s) {", ".join(unknown)}; known: '
                          f'{", ".join(sorted(specs))}')
    for name, (value, description, bounds, read_only) in specs.items():
        if node.has_parameter(name):
            continue  # declared already: by a lifecycle node's constructor, or a configure before
        try:
            node.declare_parameter(name, value,
                                   descriptor(name, description, bounds, read_only, value))
        except InvalidParameterTypeException as error:
            raise ConfigError(f'parameter {name}: wrong type ({error}); '
                              f'expected a value like {value!r}') from None
        except (InvalidParameterValueException, ParameterException) as error:
            raise ConfigError(f'parameter {name}: {error}') from None


class MatchGate:
    """Whether a volatile command writer may publish: a command sent before a
    reader has matched is lost to it, and the graph can show the sim's reader
    while the writer has matched only another one (a recorder's, a probe's).
    Open once every subscriber the graph shows has matched; a reader DDS never
    matches (an incompatible QoS) holds it for at most `grace` s (steady time,
    from the first call that finds some matched and some not), then a warning."""

    def __init__(self, node, publisher, grace: float = 1.0):
        self.node, self.publisher, self.grace = node, publisher, grace
        self.partly_matched_at = None

    def open(self) -> bool:
        topic = self.publisher.topic_name
        matched = self.publisher.get_subscription_count()
        known = self.node.count_subscribers(topic)
        if matched == 0:
            self.partly_matched_at = None
            self.node.get_logger().info(f'waiting for a subscriber on {topic}', once=True)
            return False
        if matched >= known:
            return True
        now = time.monotonic()
        if self.partly_matched_at is None:
            self.partly_matched_at = now
        if now - self.partly_matched_at < self.grace:
            return False
        self.node.get_logger().warning(
            f'{known - matched} of the {known} subscribers on {topic} not matched after '
            f'{self.grace:g} s (an incompatible QoS?): publishing without them', once=True)
        return True


class Entities:
    """Records what a node's construction makes (self._entities, a list the
    construction starts), so that a lifecycle cleanup can destroy it."""

    def _own(self, entity):
        self._entities.append(entity)
        return entity

    def _publisher(self, *args):
        return self._own(self.create_publisher(*args))


class Managed:
    """The lifecycle callbacks of a LifecycleNode over the steps that the plain
    node runs in its constructor: _configure() (raises ConfigError; makes its
    publishers with _publisher() and records the rest with _own()),
    _activate() and _deactivate(). Listed before the steps' mixin and
    LifecycleNode: class X(Managed, Steps, LifecycleNode)."""
    active = False
    _entities = ()

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        # A ChangeState request by an id with no transition from the current
        # state (a raw request: `ros2 lifecycle set` checks first) raises
        # RCLError inside rclpy 7.1.6's service callback, which ended the
        # process (ros2/rclpy#1209, fixed upstream after these wheels). The
        # state has not changed when it raises: answer success false instead.
        from rclpy.impl.implementation_singleton import rclpy_implementation
        service = self._service_change_state
        change_state = service.callback

        def refuse_unknown_transitions(request, response):
            try:
                return change_state(request, response)
            except rclpy_implementation.RCLError as error:
                self.get_logger().warning(
                    f'change_state refused: transition id {request.transition.id} is not '
                    f'available from {self._state_machine.current_state[1]} ({error})')
                response.success = False
                return response
        service.callback = refuse_unknown_transitions

    def _publisher(self, *args):
        # Publishes only while active (rclpy enables it in on_activate).
        return self._own(self.create_lifecycle_publisher(*args))

    def on_configure(self, state):
        from rclpy.lifecycle import TransitionCallbackReturn
        try:
            self._configure()
        except ConfigError as error:
            self.get_logger().error(f'configure failed: {error}')
            self._release()
            return TransitionCallbackReturn.FAILURE
        except Exception:
            self._log_failure('configure')
            raise  # rclpy: ERROR, then on_error below
        self.get_logger().info('configured')
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state):
        result = super().on_activate(state)  # enables the lifecycle publishers first
        try:
            self._activate()
        except Exception:
            self._log_failure('activate')
            raise
        return result

    def on_deactivate(self, state):
        try:
            self._deactivate()
        except Exception:
            self._log_failure('deactivate')
            raise
        return super().on_deactivate(state)

    def _log_failure(self, transition: str) -> None:
        # rclpy turns an exception in a transition callback into ERROR and
        # logs nothing of it (LifecycleNode.__execute_callback): say what it was.
        self.get_logger().error(f'{transition} failed:\n{traceback.format_exc()}')

    def on_error(self, state):
        """After a transition callback raised: stop what runs (the wake-up
        thread included) and release what configure made, so that the
        'unconfigured' state that follows holds nothing."""
        from rclpy.lifecycle import TransitionCallbackReturn
        try:
            if getattr(self, '_ready', False):  # configured: stop what a failed activate started
                self._deactivate()
        except Exception:
            self._log_failure('deactivate after the error')
        finally:
            self._release()
        self.get_logger().error(f'a transition from {state.label} failed: everything released, '
                                'unconfigured')
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state):
        self._release()
        self.get_logger().info('cleaned up: unconfigured')
        return super().on_cleanup(state)

    def on_shutdown(self, state):
        from rclpy.lifecycle import TransitionCallbackReturn
        if self.active:
            self._deactivate()
            super().on_deactivate(state)
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def _release(self) -> None:
        from rclpy.lifecycle.publisher import LifecyclePublisher
        from rclpy.publisher import Publisher
        from rclpy.service import Service
        from rclpy.subscription import Subscription
        from rclpy.timer import Timer
        entities, self._entities = list(self._entities), []
        for entity in entities:
            if isinstance(entity, LifecyclePublisher):
                self.destroy_lifecycle_publisher(entity)
            elif isinstance(entity, Publisher):
                self.destroy_publisher(entity)
            elif isinstance(entity, Subscription):
                self.destroy_subscription(entity)
            elif isinstance(entity, Service):
                self.destroy_service(entity)
            elif isinstance(entity, Timer):
                self.destroy_timer(entity)
        self._ready = False


def use_realtime_priority(priority: int) -> tuple[bool, str]:
    """Run every thread of this process under SCHED_FIFO at `priority`
    (1-99; 0 leaves the default scheduling), so that the rig's wake-ups
    preempt the other processes on a loaded machine, as a real-time control
    loop is run. Threads started later inherit it. (done, what is in force)."""
    import os
    if priority == 0:
        return True, 'SCHED_OTHER (default)'
    threads = [int(thread) for thread in os.listdir('/proc/self/task')]
    try:
        for thread in threads:
            try:
                os.sched_setscheduler(thread, os.SCHED_FIFO, os.sched_param(priority))
            except ProcessLookupError:
                pass  # the thread ended meanwhile
    except OSError as error:
        for thread in threads:  # all or nothing, so `scheduling` tells the truth
            try:
                os.sched_setscheduler(thread, os.SCHED_OTHER, os.sched_param(0))
            except OSError:
                pass
        return False, (f'SCHED_OTHER (default): SCHED_FIFO {priority} refused ({error}); '
                       'it needs CAP_SYS_NICE or an rtprio limit (/etc/security/limits.conf)')
    return True, f'SCHED_FIFO {priority}'


PR_SET_TIMERSLACK = 29  # <linux/prctl.h>


def tighten_timer_slack() -> bool:
    """Let the calling thread's sleeps end at their deadlines. Linux lets the
    timers of a SCHED_OTHER thread fire up to its timer slack late (50 us by
    default), to batch wake-ups; on this VM a 1 kHz sleep loop's median
    wake-up went from ~95 to ~45 us late with a slack of 1 ns (SCHED_FIFO
    threads have none anyway). True if it took."""
    import ctypes
    try:
        return ctypes.CDLL(None, use_errno=True).prctl(PR_SET_TIMERSLACK, 1, 0, 0, 0) == 0
    except (OSError, AttributeError):  # not Linux
        return False


class WakeupThread:
    """Calls `callback()` in a thread of its own at absolute deadlines
    `period_s` apart on the steady clock, skipping the deadlines that have
    passed (as an rcl timer does), the way a real-time control loop is run
    (ros2_control's controller manager sleeps to its deadlines in a thread of
    its own too), so that the 1 kHz loop does not queue behind the executor's
    other callbacks (README, Performance: what it changed). The callback
    shares state with the executor's callbacks: it runs holding `lock`, which
    they take too (and set_period's caller, so that the next deadline is
    never computed across a change). If the callback raises, the loop ends
    and `error` holds the exception, for the owner's diagnostics to report."""
    # Sleep in slices no longer than this, so that stop() and a shorter
    # period take effect soon even when the period is long.
    SLICE_NS = 50_000_000

    def __init__(self, period_s: float, callback, lock, name: str):
        self._period_ns = round(period_s * 1e9)
        self._callback = callback
        self._lock = lock
        self._stopping = threading.Event()
        self.next_call_ns = None
        self.error = None
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> None:
        self.next_call_ns = time.monotonic_ns() + self._period_ns
        self._thread.start()

    def set_period(self, period_s: float) -> None:
        """The new period from now on: the next call one new period from now."""
        self._period_ns = round(period_s * 1e9)
        self.next_call_ns = time.monotonic_ns() + self._period_ns

    def stop(self) -> None:
        """Stop and wait for a call under way to end (not from the callback)."""
        self._stopping.set()
        if self._thread.is_alive():
            self._thread.join()

    def _run(self) -> None:
        tighten_timer_slack()  # every wake-up is due at a deadline, not "about then"
        while not self._stopping.is_set():
            deadline = self.next_call_ns
            remaining = deadline - time.monotonic_ns()
            if remaining > 0:
                # Python 3.11 sleeps with clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME).
                time.sleep(min(remaining, self.SLICE_NS) * 1e-9)
                continue
            with self._lock:
                if self._stopping.is_set():
                    return
                if self.next_call_ns != deadline:
                    continue  # set_period() moved it while this waited for the lock
                try:
                    self._callback()
                except Exception as error:
                    traceback.print_exc()
                    self.error = error
                    return
                if self.next_call_ns == deadline:  # else set_period() moved it
                    late = time.monotonic_ns() - deadline
                    self.next_call_ns = deadline + self._period_ns * (1 + late // self._period_ns)


def make_executor(kind: str = 'events'):
    """'events': rclpy's EventsExecutor (measured at about a third of the
    SingleThreadedExecutor's CPU for a 1 kHz timer here); 'single': the
    SingleThreadedExecutor."""
    import rclpy.executors
    if kind == 'events':
        from rclpy.experimental.events_executor import EventsExecutor
        return EventsExecutor()
    if kind == 'single':
        return rclpy.executors.SingleThreadedExecutor()
    raise ValueError(f'executor {kind!r}: must be "events" or "single"')


def spin(executor, stop_requested=lambda: False) -> None:
    """Spin until shutdown or stop_requested(). The EventsExecutor of these
    wheels busy-loops in spin() without ever firing timers, and in an untimed
    spin_until_future_complete() it misses the shutdown on SIGINT/SIGTERM; a
    timed wait in a loop does neither (measured: ~3 % CPU for a 1 kHz timer)."""
    import rclpy
    import rclpy.task
    never = rclpy.task.Future()
    while rclpy.ok() and not stop_requested():
        try:
            executor.spin_until_future_complete(never, timeout_sec=0.25)
        except Exception:
            # A callback that raced the shutdown (publishing on a context that
            # was already shut down) is no error; anything else is.
            if rclpy.ok():
                raise


def run_node(node_class, args=None, executor: str | None = None) -> int:
    argv = sys.argv if args is None else args
    # -h/--help among the arguments before --ros-args: print the executable's
    # module docstring (its topics, parameters and services) and exit 0 instead
    # of starting a node, as a command-line tool does; rcl would ignore the flag.
    own = argv[1:argv.index('--ros-args')] if '--ros-args' in argv else argv[1:]
    if '-h' in own or '--help' in own:
        print(sys.modules[node_class.__module__].__doc__ or node_class.__name__)
        print('ROS arguments go after --ros-args: -p name:=value, --params-file FILE, '
              '-r __ns:=/rig1 (ros2 run blade_osc <executable> --ros-args ...).')
        raise SystemExit(0)  # not a return: a caller's "ran to its end" check would fail
    use_loopback_profile()
    import os
    import signal

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.impl.implementation_singleton import rclpy_implementation
    from rclpy.signals import SignalHandlerOptions

    # SIGINT/SIGTERM only set a flag that the spin loop reads between waits,
    # so no callback is cut off half-way and nothing publishes on a context
    # that is already shut down; rclpy's own handler would do both.
    stop = []
    try:
        rclpy.init(args=argv,
                   signal_handler_options=SignalHandlerOptions.NO)
    except (rclpy_implementation.RCLError,  # e.g. a -p rule rcl cannot parse
            rclpy_implementation.UnknownROSArgsError) as error:  # e.g. --ros-args --help
        print(f'{node_class.__name__}: bad ROS arguments: {error}', file=sys.stderr)
        return 2
    for signal_number in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signal_number, lambda *_: stop.append(True))
    try:
        node = node_class()
    except ConfigError as error:
        print(f'{node_class.__name__}: {error}', file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    spinner = make_executor(executor or os.environ.get('BLADE_OSC_EXECUTOR', 'events'))
    spinner.add_node(node)
    try:
        spin(spinner, lambda: bool(stop))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        spinner.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
