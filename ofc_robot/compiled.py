"""
Numba compilation of the library's flat hot loops, with the same Python as the fallback.

Two functions run in every period of the loop, on floats: the plant's RK4 substeps
(:func:`ofc_robot.model.plant_substeps`) and the predictor's RK4 step of the midpoint torque
(``ofc_robot.sampled._model_step``). Each is written once, out on floats; here it is compiled
by ``numba.njit`` (no ``fastmath``: IEEE operations in the order written, no contraction
into fused multiply-adds, and ``cos``/``sin`` from the C library, as ``math``'s), so the
compiled function gives the same numbers bit for bit as the Python one (test/test_compiled.py).
In the lockstep loop the two cost about 40 and 6 us a call as Python and 1 us compiled
(BENCHMARKS.md, "Compiled hot loops").

numba is a dependency (requirements.txt), chosen over generated C or Cython because it
compiles the Python source that stays the reference, with nothing to build at install time.
Without numba, or with ``OFC_NUMBA=0`` in the environment, the same functions run as Python.
A function compiles on its first call (a fraction of a second; numba caches the machine code
in ``__pycache__``, or in the user's cache folder where that is read-only) or in
:func:`prepare`, which the plant and the controller nodes call when they are configured, so
that no period of a real-time loop waits for the compiler.
"""

import os

ENABLE_VARIABLE = 'OFC_NUMBA'
_FLAT_FUNCTIONS = []


def numba_enabled():
    """Return whether numba compiles the flat functions: installed, and not turned off."""
    if os.environ.get(ENABLE_VARIABLE, '1') == '0':
        return False
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


class FlatFunction:
    """
    A flat function on floats and tuples, compiled by numba at its first call if it can be.

    Parameters
    ----------
    function : callable
        The Python function (its free variables, if a closure, are frozen when compiled).
    example : tuple
        Arguments of the types that the library passes, for :func:`prepare`.

    """

    def __init__(self, function, example):
        self.python = function
        self.example = example
        self.target = None
        self.__doc__ = function.__doc__

    @property
    def compiled(self):
        """Whether calls run numba's machine code (known once it has been called)."""
        return self.target is not None and self.target is not self.python

    def __call__(self, *args):
        """Call the compiled function (compiling it first), or the Python one."""
        target = self.target
        if target is None:
            target = self._select()
        return target(*args)

    def _select(self):
        if numba_enabled():
            import numba
            self.target = numba.njit(cache=True)(self.python)
        else:
            self.target = self.python
        return self.target


def flat_function(example):
    """
    Register a flat function for compilation: a decorator that takes example arguments.

    Parameters
    ----------
    example : tuple
        Arguments of the types the library passes (floats, ints, tuples of floats).

    Returns
    -------
    callable
        The decorator, which returns a :class:`FlatFunction`.

    """
    def register(function):
        flat = FlatFunction(function, example)
        _FLAT_FUNCTIONS.append(flat)
        return flat
    return register


def prepare():
    """
    Compile every registered flat function now (or load it from numba's cache).

    Returns
    -------
    bool
        Whether they run compiled (False: numba missing or turned off, they run as Python).

    """
    # The modules that register them (imported here: they import this one).
    import ofc_robot.model  # noqa: F401
    import ofc_robot.sampled  # noqa: F401
    for flat in _FLAT_FUNCTIONS:
        flat(*flat.example)
    return all(flat.compiled for flat in _FLAT_FUNCTIONS)
