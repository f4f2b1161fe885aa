"""
One definition of each default: the nodes and the library's scenario agree on every parameter.

Each node is started from a file that leaves every parameter out but ``profile.type``, and the
library's scenario is built from the same file. For every entry of the schema and every node
that declares it, the node's value is compared with the scenario's field (or, for what only the
nodes read, with the schema's default). Nothing here lists a default by hand.
"""

from dataclasses import fields
import math

import numpy as np
from ofc_nodes.controller import ControllerNode
from ofc_nodes.observer import ObserverNode
from ofc_nodes.parameters import ConfigurationError
from ofc_nodes.plant_simulator import PlantSimulator
from ofc_nodes.reference import ReferenceNode
from ofc_robot import parameters
from ofc_robot.adaptation import AdaptationSettings
from ofc_robot.model import RobotParameters
from ofc_robot.reference import make_profile
from ofc_robot.scenario import scenario_from_parameters
import pytest
from rclpy.exceptions import ParameterUninitializedException
from rclpy.parameter import Parameter
import yaml

NODE_CLASSES = {'plant_simulator': PlantSimulator, 'observer': ObserverNode,
                'controller': ControllerNode, 'reference': ReferenceNode}
# The reference's profile is compared over this grid of times [s].
TIMES = np.linspace(0.0, 60.0, 121)


def document(profile_type):
    """Return a parameter file that sets the profile type and leaves every other one out."""
    return {'/**/reference': {'ros__parameters': {'profile': {'type': profile_type}}}}


def write(tmp_path, profile_type):
    path = tmp_path / f'{profile_type}.yaml'
    path.write_text(yaml.safe_dump(document(profile_type)))
    return str(path)


def declared(node, name):
    """Return a declared value, or None for one declared by type only and not set."""
    if not node.has_parameter(name):
        return '(not declared)'
    try:
        return node.get_parameter(name).value
    except ParameterUninitializedException:
        return None


def scenario_value(scenario, entry):
    """Return the scenario's value of an entry (``robot.r``: a field of a field)."""
    value = scenario
    for part in entry.scenario.split('.'):
        value = getattr(value, part)
    return value


def as_plain(value):
    """Return a tuple or array parameter as a list, so that both sides compare."""
    return list(value) if isinstance(value, (tuple, list)) else value


def compared_entries(node):
    """Return the entries of one node that a single value describes (not the profile's)."""
    return [entry for entry in parameters.entries(node) if entry.scenario != 'profile']


@pytest.mark.parametrize('node', parameters.NODES)
def test_every_node_default_is_the_library_scenario_default(harness, tmp_path, node):
    path = write(tmp_path, 'parking')
    scenario = scenario_from_parameters(document('parking'))
    h = harness(NODE_CLASSES[node], params_file=path)
    checked, different = 0, {}
    for entry in compared_entries(node):
        value = declared(h.node, entry.name)
        if entry.scenario == 'events':
            column = entry.name.split('.', 1)[1]
            expected = [getattr(event, column) for event in scenario.events]
            value = value or []
        elif entry.scenario:
            expected = as_plain(scenario_value(scenario, entry))
        else:
            expected = entry.default
        if isinstance(expected, parameters.NoDefault):
            expected = None
        if as_plain(value) != expected:
            different[entry.name] = (as_plain(value), expected)
        checked += 1
    assert checked == len(compared_entries(node)) > 0
    assert different == {}, f'{node}: (node, library): {different}'


@pytest.mark.parametrize('kind', parameters.PROFILE_TYPES)
def test_every_profile_field_left_out_is_the_same_profile_in_node_and_library(
        harness, tmp_path, kind):
    defaults = parameters.profile_defaults(kind)
    path = write(tmp_path, kind)
    if parameters.REQUIRED in defaults.values():
        needed = sorted(k for k, v in defaults.items() if v == parameters.REQUIRED)
        with pytest.raises(ValueError, match=f'needs {needed[0]}'):
            scenario_from_parameters(document(kind))
        with pytest.raises(ConfigurationError, match=f'needs {needed[0]}'):
            harness(ReferenceNode, params_file=path)
        return
    if kind == 'goals':
        # Planned: the same reference (holding the initial pose until a goal), sampled.
        library = scenario_from_parameters(document(kind)).make_reference()
        node = harness(ReferenceNode, params_file=path).node.config.robot
        assert type(node) is type(library)
        np.testing.assert_allclose([node.sample(t) for t in TIMES],
                                   [library.sample(t) for t in TIMES], rtol=0, atol=0)
        return
    library = make_profile(scenario_from_parameters(document(kind)).profile)
    node = harness(ReferenceNode, params_file=path).node.config.robot.profile
    assert type(node) is type(library)
    np.testing.assert_allclose([node.evaluate(t) for t in TIMES],
                               [library.evaluate(t) for t in TIMES], rtol=0, atol=0)


def test_the_shared_entries_are_declared_by_every_node_that_the_schema_names(harness, tmp_path):
    path = write(tmp_path, 'parking')
    for node in parameters.NODES:
        h = harness(NODE_CLASSES[node], params_file=path)
        missing = [entry.name for entry in parameters.entries(node)
                   if not h.node.has_parameter(entry.name)]
        assert missing == [], node


def own_section(node, name, value):
    """Return a parameter file that sets one parameter in one node's own section."""
    *parents, leaf = name.split('.')
    nested = {leaf: value}
    for parent in reversed(parents):
        nested = {parent: nested}
    return {f'/**/{node}': {'ros__parameters': nested}}


ONE_VALUE = [(entry, node) for entry in parameters.SCHEMA if entry.one_value
             for node in entry.nodes]


def test_the_observer_gains_are_one_value_of_the_observer_and_the_controller():
    names = [f'observer_gains.{name}' for name in ('k01', 'p01', 'p02')] + [
        f'adaptation.{item.name}' for item in fields(AdaptationSettings)]
    assert {(entry.name, node) for entry, node in ONE_VALUE} == {
        (name, node) for name in names for node in ('observer', 'controller')}
    assert all(entry.read_only and entry.shared for entry, _ in ONE_VALUE)


def own_value(entry):
    """Return a valid value other than an entry's default."""
    if isinstance(entry.default, list):
        return [2.0] * len(entry.default)
    if entry.choices:
        return next(choice for choice in entry.choices if choice != entry.default)
    return 2.0 * entry.default or 1.0


@pytest.mark.parametrize('entry, node', ONE_VALUE, ids=[f'{e.name}-{n}' for e, n in ONE_VALUE])
def test_a_one_value_parameter_set_for_one_node_is_refused(harness, tmp_path, entry, node):
    value = own_value(entry)
    document = own_section(node, entry.name, value)
    with pytest.raises(ValueError, match=rf"{node}: \['{entry.name}'\] must be set in the /\*\*"):
        scenario_from_parameters(document)
    path = tmp_path / 'own.yaml'
    path.write_text(yaml.safe_dump(document))
    with pytest.raises(ConfigurationError, match=rf'{entry.name} in section .*/\*\* section'):
        harness(NODE_CLASSES[node], params_file=str(path))
    with pytest.raises(ConfigurationError, match=rf'-p {entry.name}:=.*/\*\* section'):
        harness(NODE_CLASSES[node], {entry.name: value})
    # The same value in the /** section is taken.
    path.write_text(yaml.safe_dump({'/**': own_section(node, entry.name, value)[f'/**/{node}']}))
    assert harness(NODE_CLASSES[node], params_file=str(path)).node.get_parameter(
        entry.name).value == value


def outside(entry):
    """Return a value outside an entry's range, of its type (rclpy allows a relative 1e-6)."""
    step = 1 if isinstance(entry.default, int) else 1.0
    if entry.low is None:
        return entry.high + max(step, abs(entry.high))
    return 0.0 if entry.low == parameters.POSITIVE[0] else entry.low - step


@pytest.mark.parametrize('node', parameters.NODES)
def test_a_change_outside_the_schema_range_is_refused_with_the_reason(harness, tmp_path, node):
    h = harness(NODE_CLASSES[node], params_file=write(tmp_path, 'parking'))
    ranged = [entry for entry in parameters.entries(node) if not entry.read_only
              and isinstance(entry.default, (int, float)) and not isinstance(entry.default, bool)
              and (entry.low is not None or entry.high is not None)]
    assert ranged
    before = h.node.config
    for entry in ranged:
        (result,) = h.node.set_parameters([Parameter(entry.name, value=outside(entry))])
        assert not result.successful, entry.name
        assert f'{entry.name} out of range' in result.reason, (entry.name, result.reason)
        assert h.node.get_parameter(entry.name).value == entry.default
    assert h.node.config is before


ROBOT = [item.name for item in fields(RobotParameters)]


def accepted(name, value):
    """Return whether RobotParameters takes ``value`` for its field ``name``."""
    try:
        RobotParameters(**{name: value})
    except ValueError:
        return False
    return True


@pytest.mark.parametrize('name', ROBOT)
def test_the_robot_ranges_are_those_that_robot_parameters_accepts(name):
    # A value the descriptor lets through must not stop the node later, and the other way round.
    entry = parameters.entry(f'robot.{name}')
    assert accepted(name, entry.high)
    if entry.low is None:
        assert accepted(name, -entry.high)
    else:
        assert accepted(name, entry.low)
        assert not accepted(name, math.nextafter(entry.low, -math.inf))
