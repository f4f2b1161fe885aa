"""
``ofc-compose``: the four nodes of one or more robots in a single process and executor.

As ROS 2 composition does, the nodes share one process, one context and one executor
(``EventsExecutor``, driven by ``spin_once``), so messages between them skip the process
boundary's scheduling. Each robot gets its own namespace (``robot0``, ``robot1``, ...), exactly
as ``ofc-loop --namespace`` gives it in separate processes. As ``ofc-loop``, it runs in lockstep
at the scenario file's rate and duration unless told otherwise.
"""

import argparse
import sys

from ofc_nodes.controller import ControllerNode
from ofc_nodes.observer import ObserverNode
from ofc_nodes.parameters import ConfigurationError
from ofc_nodes.plant_simulator import PlantSimulator
from ofc_nodes.realtime import priority_argument
from ofc_nodes.reference import ReferenceNode
from ofc_nodes.spinning import init, spin_nodes
from ofc_nodes.tools.loop import node_overrides
from ofc_robot.resources import resolve_config
from ofc_robot.scenario import load_scenario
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
    parser.add_argument('--clock', choices=('lockstep', 'realtime'), default='lockstep',
                        help='lockstep (default, as ofc-loop: the plant steps when the torque '
                             'arrives, on simulated time) or realtime (the wall clock)')
    parser.add_argument('--rate', type=float, default=None,
                        help="control rate [Hz] (default: the scenario file's rate_hz)")
    parser.add_argument('--duration', type=float, default=None,
                        help="scenario.duration [s] (default: the scenario file's; 0 runs "
                             'forever)')
    parser.add_argument('--nodes', nargs='+', choices=tuple(NODE_CLASSES),
                        default=list(NODE_CLASSES),
                        help='the nodes of each robot that this process hosts (default: all '
                             'four); e.g. observer controller, with the plant and the '
                             'reference in processes of their own')
    parser.add_argument('--realtime-priority', type=priority_argument, default=None,
                        metavar='N',
                        help="every node's realtime_priority: SCHED_FIFO at N (1-99) for this "
                        'process, 0 the ordinary scheduler (default: as the parameter file '
                        'says, 0 if it does not)')
    parser.add_argument('--lock-memory', action='store_const', const=True, default=None,
                        help="every node's lock_memory: this process locks its memory "
                        '(mlockall; default: as the parameter file says, unlocked if it does '
                        'not)')
    return parser


def node_arguments(params_file, namespace, clock, rate, duration, realtime_priority=None,
                   lock_memory=None):
    """Return the ``--ros-args`` of one node of one robot, and the overrides of each node."""
    arguments = ['--ros-args', '--params-file', str(params_file), '-r', f'__ns:=/{namespace}',
                 '-r', f'/clock:=/{namespace}/clock']
    return arguments, node_overrides(clock, rate, duration, recorded=False,
                                     realtime_priority=realtime_priority,
                                     lock_memory=lock_memory)


def node_settings(args):
    """
    Return what each node of a parsed command line is started with.

    The rate and the duration are the scenario file's unless ``--rate`` or ``--duration``
    gives them. Raises ``FileNotFoundError`` or ``ValueError`` for a scenario that cannot be
    read.

    Returns
    -------
    list of tuple
        ``(name, ros_arguments, overrides)`` of every node, robot by robot: the node's name in
        :data:`NODE_CLASSES`, its ``--ros-args``, and its parameter overrides by name.

    """
    params_file = resolve_config(args.scenario)
    scenario = load_scenario(args.scenario)
    rate = scenario.rate_hz if args.rate is None else args.rate
    duration = scenario.duration if args.duration is None else args.duration
    settings = []
    for index in range(args.first, args.first + args.robots):
        base, overrides = node_arguments(params_file, f'robot{index}', args.clock, rate,
                                         duration, args.realtime_priority, args.lock_memory)
        settings.extend((name, base, overrides[name]) for name in NODE_CLASSES
                        if name in args.nodes)
    return settings


def main(argv=None):
    """Run ``ofc-compose``; return the exit code."""
    args = build_parser().parse_args(argv)
    try:
        settings = node_settings(args)
    except (FileNotFoundError, ValueError) as error:
        print(f'ofc-compose: error: {error}', file=sys.stderr)
        return 2
    init(args=[])  # Ctrl-C: each node's shutdown (the controllers' zero torque), exit 0
    nodes = []
    try:
        for name, base, overrides in settings:
            # Constructor overrides win over every parameter file section; -p would lose to
            # the node's own section (docs/interfaces.md).
            values = [Parameter(key, value=value) for key, value in overrides.items()]
            nodes.append(NODE_CLASSES[name](args=base, cli_args=base, use_global_arguments=False,
                                            parameter_overrides=values))
    except ConfigurationError as error:
        print(f'ofc-compose: configuration error: {error}', file=sys.stderr)
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
        return 2
    plants = [node for node in nodes if isinstance(node, PlantSimulator)]
    # In lockstep a run ends, as ofc-loop's, when every plant hosted here has reached
    # scenario.duration; in real time, with duration 0 or with no plant here, Ctrl-C ends it.
    return spin_nodes(nodes, 'events',
                      done=(lambda: all(plant.finished for plant in plants)) if plants else None)


if __name__ == '__main__':
    sys.exit(main())
