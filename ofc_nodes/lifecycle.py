"""
The managed-node base of the four nodes: the ROS 2 lifecycle, after ros2/demos' lifecycle_py.

A :class:`ManagedNode` goes through the standard states (unconfigured, inactive, active,
finalized) on the standard ``lifecycle_msgs`` services (``~/change_state``, ``~/get_state``),
as Nav2's servers and ros2_control's controllers do:

- **configure** declares the parameters (once) and validates them into the node's
  configuration, and creates its publishers and diagnostics (:meth:`configure_node`). A bad
  parameter fails the transition with the reason in the log, and the node stays unconfigured.
- **activate** starts the run: a fresh run state, the subscriptions and the timers
  (:meth:`activate_node`), and enables the publishers. A node therefore starts from the next
  message it receives.
- **deactivate** first makes the outputs safe (:meth:`stop_outputs`: the controller publishes
  zero torque), then destroys what activate created and disables the publishers: rclpy manages
  lifecycle publishers, not subscriptions nor timers.
- **cleanup** and **shutdown** release everything that configure created; the parameters stay
  declared, with their values, for the next configure.
- An exception in one of the node's callbacks makes the outputs safe and takes the node through
  error processing (:meth:`on_error`) to unconfigured, with the traceback in the log: it does not
  restart by itself, since that could move the robot by surprise.

With ``autostart`` (default true) the constructor configures and activates the node, so that
``ros2 run``, the launch files, ``ofc-loop`` and the tests need no lifecycle manager; a bad
parameter then raises :class:`~ofc_nodes.parameters.ConfigurationError` from the constructor.
"""

from contextlib import contextmanager
import time
import traceback

from ofc_nodes.parameters import ConfigurationError, configure, declare, shared_specs
from ofc_robot.compiled import ENABLE_VARIABLE as COMPILE_VARIABLE
from ofc_robot.compiled import fallbacks as compile_fallbacks
from ofc_robot.compiled import prepare as prepare_compiled_loops
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn

# Read at construction, before any configure: whether to start, and how the process spins.
AT_CONSTRUCTION = [spec for spec in shared_specs()
                   if spec.name in ('autostart', 'executor', 'realtime_priority',
                                    'lock_memory')]
CONFIGURE, ACTIVATE = 'configure', 'activate'


class ManagedNode(LifecycleNode):
    """
    A lifecycle node whose entities are created by configure or activate and released by them.

    Subclasses implement :meth:`configure_node` and :meth:`activate_node`, and may implement
    :meth:`stop_outputs`. Every subscription, timer, service and publisher that they create
    (directly or through helpers such as :class:`ofc_nodes.qos.StreamPublisher`) is recorded
    with the transition that created it, and destroyed by the opposite one.

    Parameters
    ----------
    node_name : str
        The node's name.
    args : list of str, optional
        The node's command line, to name the parameter files in errors.
    **kwargs
        Passed to :class:`rclpy.lifecycle.LifecycleNode`.

    Attributes
    ----------
    configured : bool
        Whether the node is configured (inactive or active).
    active : bool
        Whether the node is active: its callbacks run and its publishers publish.
    failure : str or None
        Why the last transition failed, or None.
    durations : dict
        Duration of the last transition of each kind (``configure``, ``activate``,
        ``deactivate``, ``cleanup``, ``shutdown``, ``error``) inside the node [s].

    """

    # Where the entities created now are recorded: None outside configure and activate (and
    # while rclpy's Node.__init__ creates its own, before this class has set anything).
    _recording = None

    def __init__(self, node_name, args=None, **kwargs):
        super().__init__(node_name, **kwargs)
        self.args = args
        self.configured = False
        self.active = False
        self.failure = None
        self.durations = {}
        self._entities = {CONFIGURE: [], ACTIVATE: []}
        self._watching_parameters = False
        self._failing = False
        if declare(self, AT_CONSTRUCTION, args, check_unknown=False)['autostart']:
            self.start()

    # -- what a node implements ------------------------------------------------------------
    def configure_node(self):
        """Validate the parameters and create the publishers; raise ConfigurationError."""
        raise NotImplementedError

    def activate_node(self):
        """Start a run: a fresh run state, the subscriptions and the timers."""
        raise NotImplementedError

    def stop_outputs(self, final=False):
        """
        Publish what leaves the robot safe (the controller's zero torque); default nothing.

        ``final``: the publishers are destroyed next (shutdown, error), so wait (bounded) for
        the readers to have it.
        """

    # -- helpers for the nodes -------------------------------------------------------------
    def prepare_compiled(self):
        """
        Compile the library's flat hot loops now, not in the first period (``ofc_robot.compiled``).

        Called in ``configure_node`` by the nodes that run them every period (the plant, the
        controller): in real time a first compilation (a second or two; then numba's cache,
        about half a second) would delay the first torque or pose by as much.
        """
        started = time.monotonic()
        failed = None if prepare_compiled_loops() else compile_fallbacks()
        if failed is None:
            how = 'compiled by numba'
        elif failed:
            how = f'as Python: numba failed ({failed})'
        else:
            how = f'as Python (numba not installed, or {COMPILE_VARIABLE}=0)'
        self.get_logger().info(f'hot loops {how}, ready in {time.monotonic() - started:.2f} s')

    def configure_parameters(self, specs, build, apply):
        """
        Declare the parameters (the first time), and build the configuration from them.

        Parameters
        ----------
        specs : list of ofc_nodes.parameters.ParameterSpec
            The node's parameters.
        build : callable
            ``build(values) -> config``; raises ``ValueError`` naming the bad parameter.
        apply : callable
            ``apply(config)`` for an accepted change at run time; called only while the
            node is configured (inactive or active).

        Returns
        -------
        object
            The configuration.

        Raises
        ------
        ConfigurationError
            If a parameter is bad.

        """
        def apply_if_configured(config):
            if self.configured:
                apply(config)

        config = configure(self, specs, build, apply_if_configured, self.args,
                           watch=not self._watching_parameters)
        self._watching_parameters = True
        return config

    def start(self):
        """
        Configure and activate the node (autostart).

        Raises
        ------
        ConfigurationError
            If configure or activate fails, with the reason.

        """
        if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            raise ConfigurationError(self.failure)
        if self.trigger_activate() != TransitionCallbackReturn.SUCCESS:
            # Often a parameter too (a qos_overrides value): exit 2 with the reason, as for
            # configure, not a traceback that leaves the process's other nodes up.
            raise ConfigurationError(f'activate failed: {self.failure}')

    # -- the transitions -------------------------------------------------------------------
    def on_configure(self, state):
        """Validate the parameters and create the publishers (unconfigured -> inactive)."""
        def work():
            with self._record(CONFIGURE):
                self.configure_node()
            self.configured = True
        return self._transition(CONFIGURE, work, undo=lambda: self._release(CONFIGURE))

    def on_activate(self, state):
        """Start the subscriptions and timers, enable the publishers (inactive -> active)."""
        def work():
            # The publishers first: what activate starts may publish at once.
            super(ManagedNode, self).on_activate(state)
            with self._record(ACTIVATE):
                self.activate_node()
            self.active = True

        def undo():
            self._release(ACTIVATE)
            super(ManagedNode, self).on_deactivate(state)
        return self._transition(ACTIVATE, work, undo=undo)

    def on_deactivate(self, state):
        """Make the outputs safe, stop the subscriptions and timers (active -> inactive)."""
        if self._failing:
            # A callback failed: on to error processing, which makes the outputs safe.
            return TransitionCallbackReturn.ERROR
        return self._transition('deactivate', self._deactivate)

    def on_cleanup(self, state):
        """Release everything that configure created (inactive -> unconfigured)."""
        return self._transition('cleanup', self._unconfigure)

    def on_shutdown(self, state):
        """Make the outputs safe if active, and release everything (-> finalized)."""
        def work():
            if self.active:
                self._deactivate(final=True)
            self._unconfigure()
        return self._transition('shutdown', work)

    def on_error(self, state):
        """Make the outputs safe and release everything (error processing -> unconfigured)."""
        def work():
            try:
                self._deactivate(final=True)
            finally:
                self._failing = False
                self._unconfigure()
        return self._transition('error', work)

    def shut_down(self):
        """Take the node to finalized from any primary state (Ctrl-C); return the outcome."""
        try:
            return self.trigger_shutdown()
        except Exception as error:  # noqa: B902 rclpy raises RCLError: already finalized
            self.get_logger().debug(f'no shutdown transition: {error}')
            return None

    # -- the machinery ---------------------------------------------------------------------
    def _transition(self, label, work, undo=None):
        """
        Run one transition's work, timed; a failure is logged, undone, and returns FAILURE.

        A ConfigurationError is a FAILURE (the node stays where it was); any other exception
        an ERROR (rclpy then runs :meth:`on_error`).
        """
        began = time.perf_counter()
        try:
            work()
        except ConfigurationError as error:
            result = TransitionCallbackReturn.FAILURE
            self.failure = str(error)
            self.get_logger().error(f'{label} failed: {error}')
        except Exception as error:  # noqa: B902 a transition that raises goes to error processing
            result = TransitionCallbackReturn.ERROR
            self.failure = f'{type(error).__name__}: {error}'
            self.get_logger().error(f'{label} failed:\n{traceback.format_exc()}')
        else:
            result = TransitionCallbackReturn.SUCCESS
            if label != 'error':
                # Error processing that succeeded keeps the reason that led to it: start()
                # reports it (it said "None").
                self.failure = None
        if result != TransitionCallbackReturn.SUCCESS and undo is not None:
            undo()
        self.durations[label] = time.perf_counter() - began
        self.get_logger().info(f'{label}: {result.to_label()} in '
                               f'{self.durations[label] * 1e3:.1f} ms')
        return result

    def _deactivate(self, final=False):
        was_active, self.active = self.active, False
        if was_active:
            self.stop_outputs(final)
        self._release(ACTIVATE)
        super().on_deactivate(None)  # the publishers: rclpy's managed entities

    def _unconfigure(self):
        self.configured = False
        self._release(CONFIGURE)

    @contextmanager
    def _record(self, phase):
        outer, self._recording = self._recording, self._entities[phase]
        try:
            yield
        finally:
            self._recording = outer

    def _release(self, phase):
        """Destroy the entities that a phase created, newest first."""
        entities = self._entities[phase]
        while entities:
            destroy, entity = entities.pop()
            destroy(entity)

    def own(self, resource, release):
        """
        Return ``resource``, released by ``release(resource)`` with what the phase made.

        The subscriptions, timers, services and publishers are recorded so by themselves;
        a node calls this for what is not a ROS entity (a worker thread pool).
        """
        if self._recording is not None:
            self._recording.append((release, resource))
        return resource

    def _guarded(self, callback, respond=None):
        """
        Return ``callback`` with a failure turned into error processing.

        What the callback creates (a timer started on demand) belongs to the same phase as
        the callback's own entity, and goes with it.
        """
        phase = self._recording
        if phase is None:
            return callback  # not ours: rclpy's own (the /clock of use_sim_time)

        def guarded(*args):
            outer, self._recording = self._recording, phase
            try:
                return callback(*args)
            except Exception:  # noqa: B902 whatever a callback raises stops the node safely
                self._callback_failed(getattr(callback, '__name__', repr(callback)))
                return respond(*args) if respond else None
            finally:
                self._recording = outer
        return guarded

    def _callback_failed(self, name):
        self.get_logger().error(f'callback {name} failed: outputs made safe, node going '
                                f'through error processing to unconfigured (configure and '
                                f'activate it to go on):\n{traceback.format_exc()}')
        if self.active and not self._failing:
            self._failing = True
            self.trigger_deactivate()

    # -- rclpy's factories, recorded -------------------------------------------------------
    def create_subscription(self, msg_type, topic, callback, *args, **kwargs):
        """Create a subscription (see rclpy), recorded and with its failures handled."""
        return self.own(super().create_subscription(
            msg_type, topic, self._guarded(callback), *args, **kwargs),
            self.destroy_subscription)

    def create_timer(self, timer_period_sec, callback, *args, **kwargs):
        """Create a timer (see rclpy), recorded and with its failures handled."""
        return self.own(super().create_timer(
            timer_period_sec, self._guarded(callback), *args, **kwargs), self.destroy_timer)

    def create_service(self, srv_type, srv_name, callback, *args, **kwargs):
        """Create a service (see rclpy), recorded; a failure answers the default response."""
        return self.own(super().create_service(
            srv_type, srv_name, self._guarded(callback, lambda request, response: response),
            *args, **kwargs), self.destroy_service)

    def create_publisher(self, *args, **kwargs):
        """Create a publisher (see rclpy), recorded."""
        return self.own(super().create_publisher(*args, **kwargs), self.destroy_publisher)

    def create_lifecycle_publisher(self, *args, **kwargs):
        """Create a lifecycle publisher (see rclpy), recorded."""
        return self.own(super().create_lifecycle_publisher(*args, **kwargs),
                        self.destroy_lifecycle_publisher)
