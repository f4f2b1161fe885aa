"""docs/interfaces.md's parameter tables are those generated from the specs."""

import pathlib

from ofc_nodes import parameter_table
from ofc_nodes.controller import controller_specs
from ofc_nodes.parameters import ParameterSpec
import pytest

INTERFACES = pathlib.Path(__file__).resolve().parent.parent / 'docs' / 'interfaces.md'


def test_the_tables_in_docs_interfaces_are_current():
    text = INTERFACES.read_text()
    assert parameter_table.replaced(text) == text, (
        'docs/interfaces.md is not current: run '
        'python -m ofc_nodes.parameter_table --write docs/interfaces.md')


@pytest.mark.parametrize('name', ['torque_limit', 'pose_timeout', 'resume_ramp',
                                  'max_pose_jump', 'jump_confirmations', 'max_future_stamp',
                                  'command_timeout', 'max_gap', 'input_timeout'])
def test_the_parameters_once_missing_from_the_docs_are_there(name):
    assert f'| `{name}` |' in INTERFACES.read_text()


def test_a_changed_spec_makes_the_check_fail(monkeypatch, tmp_path):
    copy = tmp_path / 'interfaces.md'
    copy.write_text(INTERFACES.read_text())
    assert parameter_table.main(['--check', str(copy)]) == 0
    monkeypatch.setitem(parameter_table.NODE_SPECS, 'controller', lambda: controller_specs() + [
        ParameterSpec('max_yaw_rate', 3.0, 'a parameter added later', 'rad/s', 0.0, 100.0)])
    assert parameter_table.main(['--check', str(copy)]) == 1
    assert parameter_table.main(['--write', str(copy)]) == 0
    assert '| `max_yaw_rate` | double | `3.0` | 0 to 100 |' in copy.read_text()
    assert parameter_table.main(['--check', str(copy)]) == 0
