"""
Programs that the multi-process tests start, each in its own Python, as real linted modules.

Each module says what it does and how it is called; :func:`command` builds the command line.
"""

from pathlib import Path
import sys

HERE = Path(__file__).resolve().parent


def command(name, *arguments):
    """
    Return the command that runs program ``name`` (a module here) with ``arguments``.

    Parameters
    ----------
    name : str
        The module's name without ``.py``, e.g. ``'estop_rig'``.
    *arguments
        Its command-line arguments, each turned into a string.

    Returns
    -------
    list of str
        ``[sys.executable, path, *arguments]``.

    """
    path = HERE / f'{name}.py'
    if not path.is_file():
        raise ValueError(f'no test program {name!r} in {HERE}')
    return [sys.executable, str(path), *map(str, arguments)]
