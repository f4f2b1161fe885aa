"""The machine and software a benchmark ran on, for BENCHMARKS.md."""

import datetime
import os
from pathlib import Path
import platform
import subprocess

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
