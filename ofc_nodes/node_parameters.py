"""
Read back the parameters that running nodes hold, through their parameter services.

``ofc-loop`` compares its run with the library's simulation, and recomputes the controller's
signals, with the parameters that the nodes actually run with (the file, the command-line
overrides and the defaults together), not with its own reading of the scenario file. This module
asks each node for all of them (``rcl_interfaces/srv/ListParameters`` then ``GetParameters``,
through rclpy's public :class:`~rclpy.parameter_client.AsyncParameterClient`) without blocking,
so that the caller can go on taking messages meanwhile.
"""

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

    """

    def __init__(self, node, remote_nodes):
        self.executor = SingleThreadedExecutor(context=node.context)
        self.executor.add_node(node)
        self.clients = {key: AsyncParameterClient(node, name)
                        for key, name in remote_nodes.items()}
        self.names = {}
        self.pending = {}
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
            future = self.pending.get(key)
            if future is None:
                if client.services_are_ready():
                    self.pending[key] = client.list_parameters()
            elif future.done():
                result = future.result()
                if key not in self.names:
                    self.names[key] = list(result.result.names)
                    self.pending[key] = client.get_parameters(self.names[key])
                else:
                    self.values[key] = dict(zip(self.names[key], (
                        parameter_value_to_python(value) for value in result.values)))
                    del self.pending[key]
        self.executor.spin_once(timeout_sec=0.0)

    def close(self):
        """Release the executor (the node stays the caller's)."""
        self.executor.shutdown(timeout_sec=0.0)
