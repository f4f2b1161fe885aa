"""Spin one node or several in one executor, as the ros2/examples jazzy nodes do."""

import gc
import sys
import traceback

from ofc_nodes.parameters import ConfigurationError, params_files
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor

SPINS_PER_OK_CHECK = 20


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
        rclpy.init(args=args)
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
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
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
        # What start-up allocated (rclpy, numpy, sympy, the nodes) lives as long as the
        # process: out of the collector's sight, a full collection no longer walks it.
        gc.freeze()
        while rclpy.ok() and not (done and done()):
            try:
                # rclpy.ok() costs 3 us, a tenth of a callback; after a shutdown spin_once
                # raises at once, so checking once every SPINS_PER_OK_CHECK delays nothing.
                for _ in range(SPINS_PER_OK_CHECK):
                    executor.spin_once(timeout_sec=0.1)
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
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
