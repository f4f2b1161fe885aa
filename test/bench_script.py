"""Import a script of bench/ as a module: bench is no package of the install."""

import importlib.util
from pathlib import Path

BENCH = Path(__file__).resolve().parent.parent / 'bench'


def load(name):
    """Return ``bench/NAME.py``, imported as the module ``NAME``."""
    spec = importlib.util.spec_from_file_location(name, BENCH / f'{name}.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
