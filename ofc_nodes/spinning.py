"""
Spin one node or several in one executor, as the ros2/examples jazzy nodes do.

Ctrl-C (SIGINT) and SIGTERM end the spinning between two callbacks, never inside one: rclpy's
own handlers would shut the context down at once, so that a callback that was publishing
failed with a traceback, and a controller could not send its zero torque any more. Here the
first signal only asks for a stop (:data:`STOP`); the spinning ends, each managed node goes
through its shutdown transition (the controller publishes zero torque once), and the process
exits 0. A second signal interrupts whatever runs.
"""

import gc
import signal
import sys
import threading
import traceback

from ofc_nodes.parameters import ConfigurationError, params_files
from ofc_nodes.realtime import lock_memory, set_fifo_priority
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.signals import SignalHandlerOptions

SPINS_PER_OK_CHECK = 20
# Set by the first SIGINT or SIGTERM: the process is stopping (see the module's text).
STOP = threading.Event()


def _ask_to_stop(signum, frame):
    if STOP.is_set():
        raise KeyboardInterrupt  # a second Ctrl-C: the user insists
    STOP.set()


def init(args=None):
    """
    Initialize rclpy with the signal handling described above.

    Parameters
    ----------
    args : list of str, optional
        Command line arguments, as for ``rclpy.init``.

    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, _ask_to_stop)
        signal.signal(signal.SIGTERM, _ask_to_stop)


def spin_node(node_class, args=None):
    """
    Create a node (or several, one process) and spin until shutdown, as ros2/examples do.

    Parameters
    ----------
    node_class : type or tuple of type
        The node class, or the classes of the nodes that share the process, its context and
        one executor (as ROS 2 composition does); each is called with ``args``.
    args : list of str, optional
        Command line arguments.

    Returns
    -------
    int
        The exit code: 0, or 2 for a configuration error.

    """
    classes = node_class if isinstance(node_class, tuple) else (node_class,)
    try:
        init(args)
    except Exception as error:  # noqa: B902 rcl reports a malformed parameter file so
        print(f'[{classes[0].__name__}] configuration error: cannot read the arguments or '
              f'parameter file(s) {params_files(args)}: {error}', file=sys.stderr)
        return 2
    nodes = []
    try:
        for cls in classes:
            nodes.append(cls(args=args))
    except ConfigurationError as error:
        print(f'[{cls.__name__}] configuration error: {error}', file=sys.stderr)
        destroy_nodes(nodes)
        return 2
    node = nodes[0]
    kind = node.get_parameter('executor').value if node.has_parameter('executor') else 'single'
    return spin_nodes(nodes, kind)


def spin_nodes(nodes, kind, done=None):
    """
    Spin nodes in one executor until shutdown (or ``done()``), then destroy them.

    Parameters
    ----------
    nodes : list of rclpy.node.Node
        The nodes.
    kind : str
        ``single`` (``SingleThreadedExecutor``) or ``events`` (``EventsExecutor``).
    done : callable, optional
        ``done() -> bool``, asked as often as ``rclpy.ok()``: true ends the spinning (for
        example once every plant has finished its run). By default only a shutdown ends it.

    Returns
    -------
    int
        The exit code, 0.

    """
    try:
        if kind == 'events':
            # EventsExecutor.spin() never returns on shutdown; spin_once() does.
            executor = EventsExecutor()
        else:
            executor = SingleThreadedExecutor()
        for node in nodes:
            executor.add_node(node)
        # Locked first: reading every page in is work that must not run at SCHED_FIFO.
        use_memory_lock(nodes)
        use_realtime_priority(nodes)
        # What start-up allocated (rclpy, numpy, sympy, the nodes) lives as long as the
        # process: out of the collector's sight, a full collection no longer walks it.
        gc.freeze()
        while rclpy.ok() and not STOP.is_set() and not (done and done()):
            try:
                # rclpy.ok() costs 3 us, a tenth of a callback; after a shutdown spin_once
                # raises at once, so checking once every SPINS_PER_OK_CHECK delays nothing.
                for _ in range(SPINS_PER_OK_CHECK):
                    executor.spin_once(timeout_sec=0.1)
                    if STOP.is_set():
                        break
            except (KeyboardInterrupt, ExternalShutdownException):
                raise
            except Exception:  # noqa: B902 one bad callback must not stop the robot's loop
                if not rclpy.ok():
                    break  # a callback that raced the shutdown
                nodes[0].get_logger().error(f'callback failed, spinning on:\n'
                                            f'{traceback.format_exc()}')
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        destroy_nodes(nodes)
    return 0


def use_realtime_priority(nodes):
    """
    Run the process under SCHED_FIFO if a node's ``realtime_priority`` asks (the highest).

    Parameters
    ----------
    nodes : list of rclpy.node.Node
        The process's nodes; those without the parameter ask nothing.

    Returns
    -------
    int
        The priority the process runs at: 0 if none was asked or the system refused it (the
        first node's log then warns, with the reason and the fix).

    """
    asked = max((node.get_parameter('realtime_priority').value for node in nodes
                 if node.has_parameter('realtime_priority')), default=0)
    if asked <= 0:
        return 0
    logger = nodes[0].get_logger()
    try:
        count = set_fifo_priority(asked)
    except OSError as error:
        # A warning, not an error: the loop runs, with the default scheduler's latency.
        fix = (' It needs CAP_SYS_NICE, or an rtprio limit of at least '
               f'{asked} for this user (/etc/security/limits.conf: "USER - rtprio '
               f'{asked}"), as ros2_control\'s real-time set-up needs' if sys.platform == 'linux'
               else '')
        logger.warn(f'realtime_priority {asked}: not allowed here ({error}); running on the '
                    f'default scheduler.{fix}')
        return 0
    logger.info(f'real-time scheduling: SCHED_FIFO priority {asked} for the {count} threads '
                'of this process')
    return asked


def use_memory_lock(nodes):
    """
    Lock the process's memory if one of ``nodes`` asks (``lock_memory``), else nothing.

    As :func:`use_realtime_priority`, a refusal is a warning in the first node's log, with
    the reason and the fix. Returns whether the memory is locked.
    """
    if not any(node.has_parameter('lock_memory') and node.get_parameter('lock_memory').value
               for node in nodes):
        return False
    logger = nodes[0].get_logger()
    try:
        locked = lock_memory()
    except OSError as error:
        # A warning, not an error, as for the priority: the loop runs, pages may fault.
        fix = (' It needs CAP_IPC_LOCK, or memlock unlimited for this user '
               '(/etc/security/limits.conf: "USER - memlock unlimited"), as ros2_control\'s '
               'real-time set-up needs' if sys.platform == 'linux' else '')
        logger.warn(f'lock_memory: not allowed here ({error}); running unlocked.{fix}')
        return False
    logger.info(f'memory locked (mlockall MCL_CURRENT | MCL_FUTURE): {locked / 1024:.0f} MiB '
                'of this process')
    return True


def destroy_nodes(nodes):
    """Bring the nodes down and destroy them, then shut rclpy's default context down."""
    # Down in the reverse order of the start (ofc-robot: the controller first, with its
    # zero torque), as a lifecycle manager brings nodes down.
    for node in reversed(nodes):
        if rclpy.ok() and hasattr(node, 'shut_down'):
            node.shut_down()  # a managed node: safe outputs, then nothing
        node.destroy_node()
    rclpy.try_shutdown()
