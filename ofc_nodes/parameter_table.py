"""
The parameter tables of docs/interfaces.md, generated from the parameter schema.

The schema is :mod:`ofc_robot.parameters`; each node declares its entries through
:class:`ofc_nodes.parameters.ParameterSpec`, whose ROS type, description and range the tables
show. After changing the schema, regenerate them (``test/test_parameter_table.py`` fails until
then)::

    python -m ofc_nodes.parameter_table --write docs/interfaces.md

Without ``--write`` the tables are printed; ``--check`` exits with 1 if the file is not current.
"""

import argparse
import pathlib
import sys

from ofc_nodes.parameters import ParameterSpec, type_name
from ofc_robot.parameters import entries, NODES, REQUIRED, SCHEMA

BEGIN = ('<!-- Generated from the parameter schema (ofc_robot/parameters.py) by '
         '`python -m ofc_nodes.parameter_table --write docs/interfaces.md`: do not edit. -->')
END = '<!-- End of the generated parameter tables. -->'


def _cell(text):
    return str(text).replace('|', '\\|')


def _number(value):
    return f'{value:g}' if isinstance(value, float) else str(value)


def _default(entry, spec):
    if entry.per_type:
        return '; '.join(f'{kind}: ' + ('needed' if value == REQUIRED else
                                        'unset' if not isinstance(value, (int, float)) else
                                        f'`{value!r}`')
                         for kind, value in entry.per_type.items())
    if isinstance(spec.default, type(spec.kind)):
        return '(unset)'
    return f'`{spec.default!r}`'


def _range(spec):
    if spec.low is None and spec.high is None:
        return ''
    low = '-inf' if spec.low is None else _number(spec.low)
    high = 'inf' if spec.high is None else _number(spec.high)
    return f'{low} to {high}'


def _rows(chosen, with_nodes=False):
    header = '| parameter | type | default | unit | range | read-only | description |'
    rule = '|---|---|---|---|---|---|---|'
    if with_nodes:
        header, rule = header + ' nodes | ofc-sim |', rule + '---|---|'
    rows = [header, rule]
    for entry in chosen:
        spec = ParameterSpec.from_entry(entry)
        row = (f'| `{spec.name}` | {type_name(spec.kind)} | {_cell(_default(entry, spec))} | '
               f'{_cell(spec.unit)} | {_range(spec)} | {"yes" if spec.read_only else ""} | '
               f'{_cell(spec.description)} |')
        if with_nodes:
            row += f' {", ".join(entry.nodes)} | {"reads it" if entry.scenario else ""} |'
        rows.append(row)
    return rows


def markdown():
    """Return the generated tables, between their two marker lines."""
    lines = [BEGIN, '', '### Shared (`/**`)', '']
    lines += _rows([entry for entry in SCHEMA if entry.shared], with_nodes=True)
    for node in NODES:
        own = [entry for entry in entries(node) if not entry.shared]
        lines += ['', f'### {node}', '',
                  'ofc-sim reads ' + (', '.join(f'`{e.name}`' for e in own if e.scenario)
                                      or 'none of them') + '.', '']
        lines += _rows(own)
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
