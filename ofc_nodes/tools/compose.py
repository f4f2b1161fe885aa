"""
``ofc-compose``: the four nodes of one or more robots in a single process and executor.

As ROS 2 composition does, the nodes share one process, one context and one executor
(``EventsExecutor``, driven by ``spin_once``), so messages between them skip the process
boundary's scheduling. Each robot gets its own namespace (``robot0``, ``robot1``, ...), exactly
as ``ofc-loop --namespace`` gives it in separate processes.
"""

import argparse
import sys

from ofc_nodes.controller import ControllerNode
from ofc_nodes.observer import ObserverNode
from ofc_nodes.parameters import ConfigurationError
from ofc_nodes.plant_simulator import PlantSimulator
from ofc_nodes.reference import ReferenceNode
from ofc_nodes.spinning import spin_nodes
from ofc_nodes.tools.loop import node_overrides
from ofc_robot.resources import resolve_config
import rclpy
from rclpy.parameter import Parameter

NODE_CLASSES = {'reference': ReferenceNode, 'controller': ControllerNode,
                'observer': ObserverNode, 'plant_simulator': PlantSimulator}


def build_parser():
    """Return the argument parser of ``ofc-compose``."""
    parser = argparse.ArgumentParser(prog='ofc-compose', description=__doc__.splitlines()[1])
    parser.add_argument('--scenario', required=True, help='scenario name or YAML path')
    parser.add_argument('--robots', type=int, default=1, help='number of robots')
    parser.add_argument('--first', type=int, default=0, help='index of the first robot')
    parser.add_argument('--clock', choices=('lockstep', 'realtime'), default='realtime')
    parser.add_argument('--rate', type=float, default=None, help='control rate [Hz]')
    parser.add_argument('--duration', type=float, default=None, help='scenario.duration [s]')
    parser.add_argument('--nodes', nargs='+', choices=tuple(NODE_CLASSES),
                        default=list(NODE_CLASSES),
                        help='the nodes of each robot that this process hosts (default: all '
                             'four); e.g. observer controller, with the plant and the '
                             'reference in processes of their own')
    return parser


def node_arguments(params_file, namespace, clock, rate, duration):
    """Return the ``--ros-args`` of one node of one robot."""
    arguments = ['--ros-args', '--params-file', str(params_file), '-r', f'__ns:=/{namespace}',
                 '-r', f'/clock:=/{namespace}/clock']
    return arguments, node_overrides(clock, rate, duration or 0.0, recorded=False)


def main(argv=None):
    """Run ``ofc-compose``; return the exit code."""
    args = build_parser().parse_args(argv)
    try:
        params_file = resolve_config(args.scenario)
    except FileNotFoundError as error:
        print(f'ofc-compose: error: {error}', file=sys.stderr)
        return 2
    rclpy.init(args=[])
    nodes = []
    try:
        for index in range(args.first, args.first + args.robots):
            namespace = f'robot{index}'
            base, overrides = node_arguments(params_file, namespace, args.clock,
                                             args.rate or 100.0, args.duration)
            for name, node_class in NODE_CLASSES.items():
                if name not in args.nodes:
                    continue
                # Constructor overrides win over every parameter file section; -p would
                # lose to the node's own section (docs/interfaces.md).
                values = [Parameter(key, value=value) for key, value in overrides[name].items()]
                nodes.append(node_class(args=base, cli_args=base, use_global_arguments=False,
                                        parameter_overrides=values))
    except ConfigurationError as error:
        print(f'ofc-compose: configuration error: {error}', file=sys.stderr)
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
        return 2
    return spin_nodes(nodes, 'events')


if __name__ == '__main__':
    sys.exit(main())
