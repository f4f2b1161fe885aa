"""
The parameter tables of docs/interfaces.md, generated from the nodes' parameter specs.

After changing a spec, regenerate them (``test/test_parameter_table.py`` fails until then)::

    python -m ofc_nodes.parameter_table --write docs/interfaces.md

Without ``--write`` the tables are printed; ``--check`` exits with 1 if the file is not current.
"""

import argparse
import pathlib
import sys

from ofc_nodes.controller import controller_specs
from ofc_nodes.observer import observer_specs
from ofc_nodes.parameters import robot_specs, shared_specs
from ofc_nodes.plant_simulator import plant_specs
from ofc_nodes.reference import reference_specs

NODE_SPECS = {'plant_simulator': plant_specs, 'observer': observer_specs,
              'controller': controller_specs, 'reference': reference_specs}
BEGIN = ('<!-- Generated from the parameter specs by '
         '`python -m ofc_nodes.parameter_table --write docs/interfaces.md`: do not edit. -->')
END = '<!-- End of the generated parameter tables. -->'


def _cell(text):
    return str(text).replace('|', '\\|')


def _number(value):
    return f'{value:g}' if isinstance(value, float) else str(value)


def _default(spec):
    if spec.kind.name.endswith('ARRAY') and not isinstance(spec.default, list):
        return '(unset)'
    return f'`{spec.default!r}`'


def _range(spec):
    if spec.low is None and spec.high is None:
        return ''
    low = '-inf' if spec.low is None else _number(spec.low)
    high = 'inf' if spec.high is None else _number(spec.high)
    return f'{low} to {high}'


def _rows(specs, with_nodes=None):
    header = '| parameter | type | default | range | read-only | description |'
    rule = '|---|---|---|---|---|---|'
    if with_nodes is not None:
        header, rule = header + ' nodes |', rule + '---|'
    rows = [header, rule]
    for spec in specs:
        row = (f'| `{spec.name}` | {spec.kind.name.lower().replace("_", " ")} | '
               f'{_cell(_default(spec))} | {_range(spec)} | {"yes" if spec.read_only else ""} | '
               f'{_cell(spec.text)} |')
        if with_nodes is not None:
            row += f' {", ".join(with_nodes[spec.name])} |'
        rows.append(row)
    return rows


def markdown():
    """Return the generated tables, between their two marker lines."""
    shared = shared_specs() + robot_specs()
    shared_names = {spec.name for spec in shared}
    by_node = {node: make() for node, make in NODE_SPECS.items()}
    nodes_of = {name: [node for node, specs in by_node.items()
                       if name in {spec.name for spec in specs}] for name in shared_names}
    lines = [BEGIN, '', '### Shared (`/**`)', '']
    lines += _rows(shared, nodes_of)
    for node, specs in by_node.items():
        lines += ['', f'### {node}', '']
        lines += _rows([spec for spec in specs if spec.name not in shared_names])
    return '\n'.join(lines + ['', END])


def replaced(text):
    """Return a document's text with its generated tables replaced by the current ones."""
    start, end = text.find(BEGIN), text.find(END)
    if start < 0 or end < start:
        raise ValueError(f'the document lacks the marker lines {BEGIN!r} and {END!r}')
    return text[:start] + markdown() + text[end + len(END):]


def main(argv=None):
    """Print, check or write the tables; return the exit code."""
    parser = argparse.ArgumentParser(prog='python -m ofc_nodes.parameter_table',
                                     description=__doc__.strip().splitlines()[0])
    group = parser.add_mutually_exclusive_group()
    group.add_argument('--write', metavar='FILE', help='replace the tables in FILE')
    group.add_argument('--check', metavar='FILE', help='exit 1 if the tables in FILE are old')
    args = parser.parse_args(argv)
    if not (args.write or args.check):
        print(markdown())
        return 0
    path = pathlib.Path(args.write or args.check)
    text = path.read_text()
    new = replaced(text)
    if args.check:
        if new != text:
            print(f'{path}: the parameter tables are not current; run python -m '
                  f'ofc_nodes.parameter_table --write {path}', file=sys.stderr)
            return 1
        return 0
    path.write_text(new)
    return 0


if __name__ == '__main__':
    sys.exit(main())
