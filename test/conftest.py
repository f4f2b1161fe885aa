"""
Test set-up: DDS stays on this host, and every test that uses ROS gets its own domain.

Domain ids come from ``OFC_DOMAIN_ID_RANGE`` (``LOW-HIGH``; 140-232 when it is unset), so two
suites on one machine, each given its own range, never share a domain. Under ``pytest -n N``
(pytest-xdist, as ``make test TEST_JOBS=N`` runs) each worker takes its own part of that
range, so two tests running at once never share one either.
"""

import gc
import os
from pathlib import Path

from node_harness import Harness, PAPER_1
from ofc_nodes.tools.processes import (allocate_domain_id, claim_share_of_domain_range,
                                       DOMAIN_ID_RANGE_VARIABLE, ros_environment)
import pytest

os.environ.setdefault(DOMAIN_ID_RANGE_VARIABLE, '140-232')
# The whole suite's range (test_processes checks this worker's part of it).
SUITE_RANGE_VARIABLE = 'OFC_TEST_SUITE_DOMAIN_ID_RANGE'
os.environ.setdefault(SUITE_RANGE_VARIABLE, os.environ[DOMAIN_ID_RANGE_VARIABLE])
# Where the workers of one run hold their parts (test_processes checks this worker's).
PARTS_FOLDER_VARIABLE = 'OFC_TEST_DOMAIN_PARTS'
HELD_PART = []

# Set once for the whole session: Fast DDS reads its profile when the first participant of
# the process is made.
os.environ.update({k: v for k, v in ros_environment(0).items()
                   if k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'FASTRTPS_DEFAULT_PROFILES_FILE')})


def pytest_configure(config):
    """In a pytest-xdist worker, claim a part of the domain id range for the worker's life."""
    if 'PYTEST_XDIST_WORKER' not in os.environ:
        return
    # The run's temporary folder (pytest's basetemp, whose popen-gwN this worker's is): pytest
    # removes it with the older runs'. A worker that replaces a dead one takes its part.
    folder = Path(config.option.basetemp).parent / 'domain-parts'
    os.environ[PARTS_FOLDER_VARIABLE] = str(folder)
    os.environ[DOMAIN_ID_RANGE_VARIABLE], held = claim_share_of_domain_range(
        int(os.environ['PYTEST_XDIST_WORKER_COUNT']), folder)
    HELD_PART.append(held)


@pytest.fixture(autouse=True)
def own_ros_home(tmp_path, monkeypatch):
    """
    Give every test its own ROS_HOME, which the nodes it starts inherit.

    The reference's record of its plan ($ROS_HOME/ofc, named by domain id) outlives a clean
    exit: another test's, or an earlier suite's on the same domain id, must not meet this
    one's (a reference that finds a record waits for the first pose to decide whether it
    resumes it, and announces its t = 0 only then).
    """
    monkeypatch.setenv('ROS_HOME', str(tmp_path / 'ros_home'))


@pytest.fixture
def ros_domain(request, monkeypatch):
    """Give the test its own ROS domain id (in the environment) and return it."""
    domain_id = allocate_domain_id(request.node.nodeid)
    for key, value in ros_environment(domain_id).items():
        if key.startswith(('ROS_', 'FASTRTPS')):
            monkeypatch.setenv(key, value)
    return domain_id


@pytest.fixture
def harness(ros_domain):
    """Return a maker of in-process nodes under test (node_harness.Harness), closed after."""
    made = []

    def make(node_class, overrides=None, params_file=PAPER_1):
        made.append(Harness(node_class, overrides, params_file))
        return made[-1]

    yield make
    for item in made:
        item.close()
    # Drop the nodes and finalize them now (node_harness.Harness.close says why).
    made.clear()
    gc.collect()
