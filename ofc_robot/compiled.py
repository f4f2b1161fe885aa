"""
Numba compilation of the library's flat hot loops, with the same Python as the fallback.

Two functions run in every period of the loop, on floats: the plant's RK4 substeps
(:func:`ofc_robot.model.plant_substeps`) and the predictor's RK4 step of the midpoint torque
(``ofc_robot.sampled._model_step``). Each is written once, out on floats; here it is compiled
by ``numba.njit`` (no ``fastmath``: IEEE operations in the order written, no contraction
into fused multiply-adds, and ``cos``/``sin`` from the C library, as ``math``'s), so the
compiled function gives the same numbers bit for bit as the Python one (test/test_compiled.py).
As Python the plant's period costs about 50 us through the generic RK4 (18 us written
out) and the predictor's step 6 us; compiled, 1.5 and 1 us (``bench/compiled_bench.py``,
BENCHMARKS.md, "Compiled hot loops").

numba is a dependency (requirements.txt), chosen over generated C or Cython because it
compiles the Python source that stays the reference, with nothing to build at install time.
Without numba, or with ``OFC_NUMBA=0`` in the environment, the same functions run as Python.
A function compiles on its first call (a fraction of a second; numba caches the machine code
in ``__pycache__``, or in the user's cache folder where that is read-only, and with neither
compiles anew in each process) or in :func:`prepare`, which the plant and the controller
nodes call when they are configured, so that no period of a real-time loop waits for the
compiler; if numba fails there, the function runs as Python (:func:`fallbacks` says why).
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
        # Why it runs as Python though numba is there (set by prepare), or None.
        self.fallback = None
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
            try:
                self.target = numba.njit(cache=True)(self.python)
            except RuntimeError:
                # No folder to cache in (a read-only install, no writable home): compiled
                # anew in each process.
                self.target = numba.njit(self.python)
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
        try:
            flat(*flat.example)
        except Exception as error:  # noqa: B902 any failure of numba's: run the Python
            # The example is valid input, so this is numba failing to compile it: the same
            # function as Python gives the same results, slower, rather than no node.
            flat.target, flat.fallback = flat.python, f'{type(error).__name__}: {error}'
    return all(flat.compiled for flat in _FLAT_FUNCTIONS)


def fallbacks():
    """Return ``{function name: why it runs as Python}`` for those that numba failed on."""
    return {flat.python.__name__: flat.fallback for flat in _FLAT_FUNCTIONS if flat.fallback}
