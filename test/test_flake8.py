"""Check the whole tree (.venv and other dot folders excluded) with ament_flake8."""

from pathlib import Path
import subprocess
import sys

import pytest

# flake8 checks the files in forked worker processes. Run in this process, the fork copies
# the middleware's threads' locks that earlier tests left held (rclpy in process), and a
# worker hung on one (seen: a run stuck in flake8 after test_robot_io). A fresh
# interpreter has none.
CHECK = """
import sys
from ament_flake8.main import main_with_errors
rc, errors = main_with_errors(argv=[])
print('\\n'.join(errors))
sys.exit(rc)
"""


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8():
    root = Path(__file__).resolve().parent.parent
    done = subprocess.run([sys.executable, '-c', CHECK], cwd=root, capture_output=True, text=True,
                          timeout=900)
    assert done.returncode == 0, \
        f'flake8 exit {done.returncode}, code style errors / warnings:\n{done.stdout}\n' \
        f'{done.stderr[-3000:]}'
