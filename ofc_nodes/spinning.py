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
    Create a node and spin it until shutdown, as in the ros2/examples jazzy nodes.

    Parameters
    ----------
    node_class : type
        The node class; called with ``args``.
    args : list of str, optional
        Command line arguments.

    Returns
    -------
    int
        The exit code: 0, or 2 for a configuration error.

    """
    try:
        rclpy.init(args=args)
    except Exception as error:  # noqa: B902 rcl reports a malformed parameter file so
        print(f'[{node_class.__name__}] configuration error: cannot read the arguments or '
              f'parameter file(s) {params_files(args)}: {error}', file=sys.stderr)
        return 2
    try:
        node = node_class(args=args)
    except ConfigurationError as error:
        print(f'[{node_class.__name__}] configuration error: {error}', file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    kind = node.get_parameter('executor').value if node.has_parameter('executor') else 'single'
    return spin_nodes([node], kind)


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
