"""
The flat hot loops (ofc_robot.compiled): compiled by numba, they give the Python's numbers.

numba is in requirements.txt: these tests fail, not skip, without it, since the loop's speed
depends on it. Each compares bit for bit, on draws with a fixed seed, the compiled function,
its Python source, and the library's generic RK4 that it writes out.
"""

import math
import os
import subprocess
import sys

import numpy as np
from numpy.testing import assert_array_equal
from ofc_robot import compiled
from ofc_robot.model import plant_constants, plant_derivative, plant_substeps, rk4_step
from ofc_robot.model import rk4_substeps, RobotModel, RobotParameters
from ofc_robot.observer import PassiveObserver
from ofc_robot.sampled import _model_step, _model_step_floats, model_step, predictor_constants
from ofc_robot.scenario import load_scenario
import pytest

DRAWS = 300


def draws(count, low, high, size, seed):
    rng = np.random.default_rng(seed)
    return [tuple(float(v) for v in row) for row in rng.uniform(low, high, (count, size))]


def test_numba_is_installed_and_compiles_both_loops():
    assert compiled.numba_enabled(), 'numba missing (requirements.txt) or OFC_NUMBA=0'
    assert compiled.prepare() is True
    assert plant_substeps.compiled and _model_step_floats.compiled


# Every parameter apart (d11 != d22, a != 0): a slip between two of them cannot pass.
UNEVEN = RobotModel(RobotParameters(r=0.11, b=0.27, a=0.05, m_c=31.0, m_w=1.3, I_c=15.0,
                                    I_w=0.004, I_m=0.0021, d11=4.0, d22=6.5))


@pytest.mark.parametrize('model', [RobotModel(), load_scenario('paper-2').make_plant_model(),
                                   UNEVEN], ids=['default', 'paper-2 plant', 'uneven'])
def test_plant_substeps_equal_the_generic_rk4_bit_for_bit(model):
    constants = plant_constants(model)
    for state, tau in zip(draws(DRAWS, -3.0, 3.0, 5, 1), draws(DRAWS, -200.0, 200.0, 2, 2)):
        def rates(_, x):
            return plant_derivative(model, x[2], x[3], x[4], *tau)

        generic = state
        for index in range(10):
            generic = rk4_step(rates, index * 1e-3, generic, 1e-3)
        python = plant_substeps.python(constants, *state, *tau, 1e-3, 10)
        assert plant_substeps(constants, *state, *tau, 1e-3, 10) == python == generic
        assert rk4_substeps(model, state, *tau, 1e-3, 10) == generic


def test_the_compiled_predictor_step_equals_its_python_bit_for_bit():
    observer = PassiveObserver(UNEVEN, load_scenario('paper-1').observer_gains)
    constants = predictor_constants(observer)
    for eta, x_hat, tau in zip(draws(DRAWS, -3.0, 3.0, 3, 3), draws(DRAWS, -3.0, 3.0, 5, 4),
                               draws(DRAWS, -200.0, 200.0, 2, 5)):
        python = _model_step_floats.python(constants, eta, x_hat, tau, 1e-3)
        assert _model_step(constants, eta, x_hat, tau, 1e-3) == python
        # Lists, as a caller may pass them, are taken too.
        assert _model_step(constants, list(eta), list(x_hat), list(tau), 1e-3) == python


def test_the_numpy_predictor_step_is_the_same_function_on_arrays():
    observer = PassiveObserver(RobotModel())
    eta, x_hat, tau = (0.1, -0.2, 0.3), (0.1, -0.19, 0.31, 0.5, -0.4), (12.0, -7.0)
    floats = model_step(observer, eta, x_hat, tau, 1e-3)
    arrays = model_step(observer, [np.full(3, v) for v in eta], [np.full(3, v) for v in x_hat],
                        tuple(np.full(3, v) for v in tau), 1e-3, np)
    for part, expected in zip(arrays, floats):
        for array, value in zip(part, expected):
            assert_array_equal(array, np.full(3, value))


def test_without_numba_the_same_functions_run_as_python():
    # A fresh interpreter: the choice is made once per process, at the first call.
    code = ('from ofc_robot import compiled, model, sampled; import math\n'
            'assert compiled.prepare() is False\n'
            'assert not model.plant_substeps.compiled\n'
            'print(model.rk4_substeps(model.RobotModel(), (0.0, 0.0, 0.0, 1.0, 2.0), 3.0, '
            '-1.0, 1e-3, 10))\n')
    env = dict(os.environ, **{compiled.ENABLE_VARIABLE: '0'})
    result = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    expected = rk4_substeps(RobotModel(), (0.0, 0.0, 0.0, 1.0, 2.0), 3.0, -1.0, 1e-3, 10)
    assert result.stdout.strip() == repr(expected)
    assert all(math.isfinite(v) for v in expected)


def python_period():
    """Return the period that the patched interpreters print, computed here."""
    return rk4_substeps(RobotModel(), (0.0, 0.0, 0.0, 1.0, 2.0), 3.0, -1.0, 1e-3, 10)


def run_with_numba_patched(patch):
    """Run prepare() in a fresh interpreter after ``patch`` (code) changed numba.njit."""
    code = ('import numba\n' + patch + '\n'
            'from ofc_robot import compiled, model\n'
            'print(compiled.prepare(), sorted(compiled.fallbacks()),\n'
            '      model.plant_substeps.compiled)\n'
            'print(model.rk4_substeps(model.RobotModel(), (0.0, 0.0, 0.0, 1.0, 2.0), 3.0, '
            '-1.0, 1e-3, 10))\n')
    env = {key: value for key, value in os.environ.items() if key != compiled.ENABLE_VARIABLE}
    result = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    return result.stdout.splitlines()


def test_with_no_folder_to_cache_in_the_loops_still_compile():
    # numba.njit(cache=True) raises when it finds no writable folder (a read-only install).
    lines = run_with_numba_patched(
        'real = numba.njit\n'
        'def njit(*args, **kwargs):\n'
        '    if kwargs.get("cache"):\n'
        '        raise RuntimeError("cannot cache function: no locator available")\n'
        '    return real(*args, **kwargs)\n'
        'numba.njit = njit')
    assert lines[0] == 'True [] True'
    assert lines[1] == repr(python_period())


def test_a_numba_that_fails_to_compile_leaves_the_python_running():
    lines = run_with_numba_patched(
        'def njit(*args, **kwargs):\n'
        '    def compiled(*call_args):\n'
        '        raise numba.core.errors.TypingError("cannot type this")\n'
        '    return lambda function: compiled\n'
        'numba.njit = njit')
    assert lines[0] == "False ['flat_model_step', 'plant_substeps'] False"
    assert lines[1] == repr(python_period())
