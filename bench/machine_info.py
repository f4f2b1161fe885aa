"""The machine and software a benchmark ran on, for BENCHMARKS.md, and the timing they share."""

import datetime
import os
from pathlib import Path
import platform
import statistics
import subprocess
import timeit

import numpy as np


def machine():
    """Return a description of the machine and the software, one line per item."""
    model_name = 'unknown'
    try:
        with open('/proc/cpuinfo') as cpuinfo:
            for line in cpuinfo:
                if line.startswith('model name'):
                    model_name = line.split(':', 1)[1].strip()
                    break
    except OSError:
        pass
    load = ', '.join(f'{v:.2f}' for v in os.getloadavg())
    return [f'date: {datetime.datetime.now().astimezone().isoformat(timespec="seconds")}',
            f'nproc: {len(os.sched_getaffinity(0))} (CPU: {model_name})',
            f'load average at start: {load}',
            f'python: {platform.python_version()} ({platform.python_implementation()}), '
            f'numpy: {np.__version__}',
            f'OPENBLAS_CORETYPE: {os.environ.get("OPENBLAS_CORETYPE", "(unset)")}']


def export_revision(revision, directory):
    """Write the tree of git ``revision`` into ``directory`` (``git archive``), to run it."""
    root = Path(__file__).resolve().parent.parent
    archive = subprocess.run(['git', 'archive', revision], cwd=root, check=True,
                             capture_output=True).stdout
    subprocess.run(['tar', '-x', '-C', str(directory)], input=archive, check=True)


def per_call_us(function, repeat):
    """Return the median time of one call [us] over ``repeat`` timeit repeats of about 0.2 s."""
    timer = timeit.Timer(function)
    number, _ = timer.autorange()
    number = max(1, int(number * 0.2 / max(timer.timeit(number), 1e-9)))
    return statistics.median(timer.repeat(repeat, number)) / number * 1e6
