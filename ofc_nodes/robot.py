"""
``ofc-robot``: the reference, observer and controller of one robot in one process.

As ROS 2 composition does, the three nodes share one process, one context and one executor
(the ``executor`` parameter, ``events`` by default), so a pose, an estimate and a torque cross
no process boundary's scheduling: the pick for a fast torque loop (BENCHMARKS.md). They stay
separate nodes, named ``reference``, ``observer`` and ``controller``, with the parameters and
topics that they have as separate processes; the command line's arguments (a parameter file,
remappings, a namespace) apply to all three, as they would to each of
``launch/robot.launch.xml``'s processes. From the repository root, or with ``ros2 run``::

    ofc-robot --ros-args --params-file config/paper_1.yaml -p clock_mode:=realtime
    ros2 launch ofc robot_composed.launch.xml params_file:=/path/to/my_robot.yaml
"""

import sys

from ofc_nodes.controller import ControllerNode
from ofc_nodes.observer import ObserverNode
from ofc_nodes.reference import ReferenceNode
from ofc_nodes.spinning import spin_node

# The reference first: it answers the controller's wait for a trajectory.
NODE_CLASSES = (ReferenceNode, ObserverNode, ControllerNode)


def main(args=None):
    """Run the three nodes of one robot in one process and executor."""
    return spin_node(NODE_CLASSES, args)


if __name__ == '__main__':
    sys.exit(main())
