"""docs/interfaces.md's parameter tables are those generated from the parameter schema."""

import pathlib

from ofc_nodes import parameter_table
from ofc_robot import parameters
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


def test_a_changed_schema_makes_the_check_fail(monkeypatch, tmp_path):
    copy = tmp_path / 'interfaces.md'
    copy.write_text(INTERFACES.read_text())
    assert parameter_table.main(['--check', str(copy)]) == 0
    added = parameters.Entry('max_wheel_speed', 3.0, 'a parameter added later', ('controller',),
                             unit='rad/s', low=0.0, high=100.0)
    monkeypatch.setattr(parameters, 'SCHEMA', parameters.SCHEMA + (added,))
    monkeypatch.setattr(parameter_table, 'SCHEMA', parameters.SCHEMA)
    assert parameter_table.main(['--check', str(copy)]) == 1
    assert parameter_table.main(['--write', str(copy)]) == 0
    assert ('| `max_wheel_speed` | double | `3.0` | rad/s | 0 to 100 |  | a parameter added '
            'later |') in copy.read_text()
    assert parameter_table.main(['--check', str(copy)]) == 0


def test_a_per_type_default_is_shown_by_type(monkeypatch, tmp_path):
    speed = parameters.entry('profile.speed')
    changed = parameters.Entry(**{**speed.__dict__, 'per_type': {**speed.per_type,
                                                                 'figure_eight': 0.25}})
    monkeypatch.setattr(parameters, 'SCHEMA', tuple(changed if e is speed else e
                                                    for e in parameters.SCHEMA))
    assert 'figure_eight: `0.25`' in parameter_table.markdown()
