"""The fault injector in process: what it reads once at start-up cannot be changed later."""

from ofc_nodes.tools.fault_injector import FaultInjector, injector_specs
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter


def test_every_parameter_is_read_only_and_a_set_is_refused_with_a_reason(harness):
    # It reads its parameters once, in __init__: a set that succeeded would change nothing.
    h = harness(FaultInjector, {'drop_probability': 0.25}, params_file=None)
    names = [spec.name for spec in injector_specs()]
    assert all(descriptor.read_only for descriptor in h.node.describe_parameters(names))
    # As ros2 param set does it: through the node's parameter service.
    client = h.probe.create_client(SetParameters, '/fault_injector/set_parameters')
    assert h.spin_until(client.service_is_ready)
    future = client.call_async(SetParameters.Request(
        parameters=[Parameter('drop_probability', value=0.5).to_parameter_msg()]))
    assert h.spin_until(future.done)
    (result,) = future.result().results
    assert not result.successful
    assert 'read-only' in result.reason
    assert h.node.get_parameter('drop_probability').value == 0.25
    assert h.node.config.drop == 0.25
