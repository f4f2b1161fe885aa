"""Test set-up: DDS stays on this host, and every test that uses ROS gets its own domain."""

import os

from ofc_nodes.processes import allocate_domain_id, ros_environment
import pytest

# Set once for the whole session: Fast DDS reads its profile when the first participant of
# the process is made.
os.environ.update({k: v for k, v in ros_environment(0).items()
                   if k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'FASTRTPS_DEFAULT_PROFILES_FILE')})


@pytest.fixture
def ros_domain(request, monkeypatch):
    """Give the test its own ROS domain id (in the environment) and return it."""
    domain_id = allocate_domain_id(request.node.nodeid, 140, 232)
    for key, value in ros_environment(domain_id).items():
        if key.startswith(('ROS_', 'FASTRTPS')):
            monkeypatch.setenv(key, value)
    return domain_id
