"""
Read back the parameters that running nodes hold, through their parameter services.

``ofc-loop`` compares its run with the library's simulation, and recomputes the controller's
signals, with the parameters that the nodes actually run with (the file, the command-line
overrides and the defaults together), not with its own reading of the scenario file. This module
asks each node for all of them (``rcl_interfaces/srv/ListParameters`` then ``GetParameters``,
through rclpy's public :class:`~rclpy.parameter_client.AsyncParameterClient`) without blocking,
so that the caller can go on taking messages meanwhile.

A node's parameter services answer from the moment ``rclpy.node.Node.__init__`` returns, before
the node has declared its own parameters: ask only once the node has shown that it is built
(it published something).
"""

from rcl_interfaces.msg import ParameterType
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient


class ParameterReadback:
    """
    Every parameter of some nodes, read once, as soon as their services answer.

    Parameters
    ----------
    node : rclpy.node.Node
        A node of the caller's own that hosts the service clients; nothing else should spin it.
    remote_nodes : dict
        ``{key: fully qualified node name}``, e.g. ``{'controller': '/robot1/controller'}``.

    Attributes
    ----------
    values : dict
        ``{key: {parameter name: value}}`` of the nodes that have answered; a parameter
        declared without a value is ``None``.

    """

    def __init__(self, node, remote_nodes):
        self.executor = SingleThreadedExecutor(context=node.context)
        self.executor.add_node(node)
        self.clients = {key: AsyncParameterClient(node, name)
                        for key, name in remote_nodes.items()}
        self.stages = {}
        self.values = {}

    @property
    def done(self):
        """Whether every node has answered."""
        return len(self.values) == len(self.clients)

    def poll(self):
        """Send the next request of each node whose services are up; take the answers."""
        for key, client in self.clients.items():
            if key in self.values:
                continue
            stage = self.stages.get(key)
            if stage is None:
                if client.services_are_ready():
                    self.stages[key] = ('list', None, client.list_parameters(), ())
                continue
            kind, names, future, unset = stage
            if not future.done():
                continue
            answer = future.result()
            if kind == 'list':
                names = list(answer.result.names)
                self.stages[key] = ('types', names, client.get_parameter_types(names), ())
            elif kind == 'types':
                # rclpy's service answers nothing at all when one of the names is declared
                # without a value (an array declared by type only): those are not asked.
                unset = [name for name, type_ in zip(names, answer.types)
                         if type_ == ParameterType.PARAMETER_NOT_SET]
                names = [name for name in names if name not in unset]
                self.stages[key] = ('get', names, client.get_parameters(names), unset)
            elif len(answer.values) != len(names):
                del self.stages[key]  # the parameters changed in between: ask again
            else:
                self.values[key] = dict.fromkeys(unset)
                self.values[key].update(zip(names, map(parameter_value_to_python,
                                                       answer.values)))
        self.executor.spin_once(timeout_sec=0.0)

    def close(self):
        """Release the executor (the node stays the caller's)."""
        self.executor.shutdown(timeout_sec=0.0)
