"""
Start, watch and stop ROS 2 processes for tests and benchmarks.

This module does not import rclpy, so a test runner (or any parent process) can use it
without creating a DDS participant of its own.

Every child gets an environment from :func:`ros_environment`: its own ``ROS_DOMAIN_ID``,
discovery limited to this host unless chosen otherwise (:func:`discovery_range`:
``OFC_DISCOVERY_RANGE``, or ``ofc-loop --discovery-range``), and a Fast DDS profile shipped
next to this module (:func:`transport_environment`): UDP only, without the shared-memory
transport, whose writers can wait up to a second on a killed reader (issue #13.8), and
discovery shortened from up to ~3 s to well under a second.

Examples
--------
>>> env = ros_environment(allocate_domain_id('test_talker'))
>>> with ProcessGroup(log_dir, env=env) as group:  # doctest: +SKIP
...     talker = group.start('talker', [sys.executable, 'talker.py'])
...     talker.wait_for_output('ready', timeout=10.0)

"""

import ctypes
import functools
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import zlib

PROFILE_FILE_NAME = 'fastdds_profile.xml'
NETWORK_PROFILE_FILE_NAME = 'fastdds_profile_network.xml'
PACKAGE_NAME = 'ofc'
BOOTSTRAP_GUARD = '_ROS_WHEELS_BOOTSTRAP_COMPLETE'
DOMAIN_ID_LIMITS = (0, 232)
DEFAULT_DOMAIN_ID_RANGE = (100, 139)
DOMAIN_ID_RANGE_VARIABLE = 'OFC_DOMAIN_ID_RANGE'
DISCOVERY_RANGE_VARIABLE = 'OFC_DISCOVERY_RANGE'
# The values of ROS_AUTOMATIC_DISCOVERY_RANGE (rmw), the safe one first.
DISCOVERY_RANGES = ('LOCALHOST', 'SUBNET', 'OFF', 'SYSTEM_DEFAULT')
DEFAULT_WALL_LIMIT = 60.0
DEFAULT_STOP_TIMEOUT = 5.0
PR_SET_PDEATHSIG = 1


def profile_path(name=PROFILE_FILE_NAME):
    """
    Return the path of a Fast DDS profile shipped with this package.

    The file is looked up next to this module first (source tree, ``pip install -e .``,
    and any install that ships it as ``package_data``), then in the ament share directory
    of the ``ofc`` package (``share/ofc/NAME``) if ament_index_python is available.

    Parameters
    ----------
    name : str
        ``PROFILE_FILE_NAME`` (this host only, the default) or ``NETWORK_PROFILE_FILE_NAME``.

    Returns
    -------
    pathlib.Path
        Absolute path of the profile.

    Raises
    ------
    FileNotFoundError
        If the profile is in neither place (it was not installed as package data).

    """
    candidate = Path(__file__).resolve().parents[1] / name
    if candidate.is_file():
        return candidate
    try:
        from ament_index_python.packages import get_package_share_directory
        share = Path(get_package_share_directory(PACKAGE_NAME)) / name
    except (ImportError, LookupError, ValueError):
        share = None
    if share is not None and share.is_file():
        return share
    raise FileNotFoundError(
        f'{name} not found next to {__file__} nor in share/{PACKAGE_NAME}; '
        'add it to package_data in setup.py')


def transport_environment(discovery):
    """
    Return the rmw and Fast DDS variables that give a discovery range without shared memory.

    Fast DDS's shared-memory transport makes a writer check a reader's port in the publishing
    thread for up to a second when it opens it (issue #13.8): both profiles leave it out and
    use UDP. Under ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, rmw_fastrtps_cpp (8.4) adds
    its own shared-memory transport whatever the profile says, so ``LOCALHOST`` is given as
    ``SYSTEM_DEFAULT`` with ``fastdds_profile.xml``, which keeps discovery and traffic on the
    loopback interface itself; any other range keeps its name, with
    ``fastdds_profile_network.xml`` (UDP on every interface).

    Parameters
    ----------
    discovery : str
        One of ``DISCOVERY_RANGES`` (upper case, as :func:`discovery_range` returns it).

    Returns
    -------
    dict
        ``ROS_AUTOMATIC_DISCOVERY_RANGE`` and ``FASTRTPS_DEFAULT_PROFILES_FILE``.

    """
    if discovery == DISCOVERY_RANGES[0]:
        return {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SYSTEM_DEFAULT',
                'FASTRTPS_DEFAULT_PROFILES_FILE': str(profile_path())}
    return {'ROS_AUTOMATIC_DISCOVERY_RANGE': discovery,
            'FASTRTPS_DEFAULT_PROFILES_FILE': str(profile_path(NETWORK_PROFILE_FILE_NAME))}


def discovery_range(value=None, base_env=None):
    """
    Return the discovery range for the children (:func:`transport_environment` sets it).

    ``value`` if given, else ``OFC_DISCOVERY_RANGE`` from the environment, else ``LOCALHOST``.
    A ``ROS_AUTOMATIC_DISCOVERY_RANGE`` already in the environment is not taken: a shell set up
    for a robot network would otherwise put every test and benchmark on that network.

    Parameters
    ----------
    value : str, optional
        One of ``DISCOVERY_RANGES`` (any case).
    base_env : mapping, optional
        Environment to read ``OFC_DISCOVERY_RANGE`` from; ``os.environ`` if omitted.

    Raises
    ------
    ValueError
        If the range is not one of ``DISCOVERY_RANGES``, naming where it came from.

    """
    env = os.environ if base_env is None else base_env
    source = 'discovery range'
    if value is None:
        value, source = env.get(DISCOVERY_RANGE_VARIABLE) or DISCOVERY_RANGES[0], \
            DISCOVERY_RANGE_VARIABLE
    if str(value).upper() not in DISCOVERY_RANGES:
        raise ValueError(f'{source} {value!r} is not one of {", ".join(DISCOVERY_RANGES)}')
    return str(value).upper()


def ros_environment(domain_id, base_env=None, extra=None, discovery=None):
    """
    Build the environment for a ROS 2 child process.

    Parameters
    ----------
    domain_id : int
        ROS domain id for the child, in 0-232. Give each test its own id.
    base_env : mapping, optional
        Environment to start from; ``os.environ`` if omitted. It is copied, not changed.
    extra : mapping, optional
        Variables set last, overriding everything else. A value of ``None`` removes the
        variable.
    discovery : str, optional
        ``ROS_AUTOMATIC_DISCOVERY_RANGE`` for the child; see :func:`discovery_range`
        (default: ``OFC_DISCOVERY_RANGE``, else ``LOCALHOST``).

    Returns
    -------
    dict
        The environment: ``ROS_DOMAIN_ID``, ``OFC_DISCOVERY_RANGE`` (the range chosen,
        ``LOCALHOST`` unless chosen otherwise), ``ROS_AUTOMATIC_DISCOVERY_RANGE`` and
        ``FASTRTPS_DEFAULT_PROFILES_FILE`` that give it (:func:`transport_environment`),
        ``PYTHONUNBUFFERED=1`` and ``RCUTILS_COLORIZED_OUTPUT=0`` unless already set (so log
        files are complete and readable), without ``ROS_LOCALHOST_ONLY`` (deprecated, it
        conflicts with the discovery range) and without ``_ROS_WHEELS_BOOTSTRAP_COMPLETE``
        (so a Python from any venv sets up its own library path; this costs ~30 ms).

    Raises
    ------
    ValueError
        If `domain_id` is not an integer in 0-232, or the discovery range is unknown.

    """
    domain_id = _check_domain_id(domain_id)
    env = dict(os.environ if base_env is None else base_env)
    env.pop(BOOTSTRAP_GUARD, None)
    env.pop('ROS_LOCALHOST_ONLY', None)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env[DISCOVERY_RANGE_VARIABLE] = discovery_range(discovery, env)
    env.update(transport_environment(env[DISCOVERY_RANGE_VARIABLE]))
    env.setdefault('PYTHONUNBUFFERED', '1')
    env.setdefault('RCUTILS_COLORIZED_OUTPUT', '0')
    for key, value in (extra or {}).items():
        if value is None:
            env.pop(key, None)
        else:
            env[key] = str(value)
    return env


def allocate_domain_id(seed, low=None, high=None):
    """
    Map a seed (e.g. a test name) to a stable ROS domain id in a range.

    The same seed always gives the same id, across runs and machines (CRC-32, not the
    randomised ``hash()``). Different seeds can collide: that is harmless when tests run
    one after the other, as each stops its processes before the next starts.

    Parameters
    ----------
    seed : object
        Anything with a stable ``str()``, typically the test's node id.
    low, high : int, optional
        Inclusive bounds. If omitted they come from the ``OFC_DOMAIN_ID_RANGE``
        environment variable (``'LOW-HIGH'``), else from ``DEFAULT_DOMAIN_ID_RANGE``.

    Returns
    -------
    int
        A domain id with ``low <= id <= high``.

    Raises
    ------
    ValueError
        If the range is empty or not inside 0-232, or the variable is malformed.

    """
    default_low, default_high = _configured_range()
    low = default_low if low is None else _check_domain_id(low)
    high = default_high if high is None else _check_domain_id(high)
    if high < low:
        raise ValueError(f'empty domain id range {low}-{high}')
    digest = zlib.crc32(str(seed).encode('utf-8'))
    return low + digest % (high - low + 1)


def share_of_domain_range(index, count):
    """
    Return one of ``count`` disjoint parts of the configured domain id range.

    Tests that run side by side (``pytest -n``, one worker each) must not meet in a domain:
    :func:`allocate_domain_id` maps tests to ids that may collide, which is harmless only one
    after another. Giving each worker its own part keeps two running tests apart.

    Parameters
    ----------
    index : int
        Which part, 0 to ``count - 1`` (the worker's number).
    count : int
        How many parts (workers).

    Returns
    -------
    str
        ``'LOW-HIGH'``, for ``OFC_DOMAIN_ID_RANGE``: the range of ``OFC_DOMAIN_ID_RANGE`` (else
        ``DEFAULT_DOMAIN_ID_RANGE``) cut into ``count`` parts as equal as they can be.

    Raises
    ------
    ValueError
        If ``index`` is not in 0 to ``count - 1``, or the range has fewer ids than ``count``.

    """
    low, high = _configured_range()
    size = high - low + 1
    if not 0 <= index < count:
        raise ValueError(f'part {index} of {count}: expected 0 to {count - 1}')
    if size < count:
        raise ValueError(f'domain id range {low}-{high} has {size} ids, fewer than the '
                         f'{count} parts asked; give {DOMAIN_ID_RANGE_VARIABLE} a wider one')
    first = low + index * size // count
    last = low + (index + 1) * size // count - 1
    return f'{first}-{last}'


def claim_share_of_domain_range(count, folder):
    """
    Claim the first part of :func:`share_of_domain_range` that no other living process holds.

    For tests that run side by side in worker processes: a worker that replaces one that died
    (pytest-xdist starts it with a new number) takes the part that the dead one held, not a
    living worker's. Each part is held by an exclusive ``flock`` on a file of its own in
    ``folder``, which the system releases when the holder dies.

    Parameters
    ----------
    count : int
        How many parts (workers at once).
    folder : pathlib.Path
        Where the lock files are, one folder for all the workers of one run.

    Returns
    -------
    tuple
        ``('LOW-HIGH', held)``: the part, and the open file that holds it (keep it open for
        as long as the part is used).

    Raises
    ------
    RuntimeError
        If every part is held.

    """
    import fcntl  # Linux and macOS: the test suites' systems
    folder.mkdir(parents=True, exist_ok=True)
    for index in range(count):
        held = open(folder / f'part-{index}-of-{count}', 'w')
        try:
            fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            held.close()
            continue
        return share_of_domain_range(index, count), held
    raise RuntimeError(f'all {count} parts of the domain id range are held (in {folder})')


def clean_shared_memory(timeout=10.0):
    """
    Remove Fast DDS shared-memory files left in /dev/shm by killed participants.

    Runs ``fastdds shm clean`` (next to the running Python, else on ``PATH``), which only
    removes segments and ports no live process holds, so it is safe while other
    participants run.

    Parameters
    ----------
    timeout : float
        Seconds to wait for the tool.

    Returns
    -------
    bool
        True if the tool ran and exited with 0, False if it is missing, failed or timed out.

    """
    tool = Path(sys.executable).parent / 'fastdds'
    if not tool.is_file():
        found = shutil.which('fastdds')
        if found is None:
            return False
        tool = Path(found)
    try:
        result = subprocess.run(
            [str(tool), 'shm', 'clean'], stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=timeout,
            check=False)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return result.returncode == 0


class ManagedProcess:
    """
    A child process with log files, a hard wall-clock limit and a bounded stop.

    Parameters
    ----------
    name : str
        Short name, used for the log file names ``NAME.stdout.log`` / ``NAME.stderr.log``.
    command : sequence of str
        Program and arguments (no shell).
    env : mapping, optional
        Complete environment for the child (see :func:`ros_environment`); the parent's if
        omitted.
    log_dir : path-like, optional
        Directory for the log files, created if needed; a new temporary directory if
        omitted.
    wall_limit : float or None
        Seconds after :meth:`start` at which the child is stopped (SIGINT, then SIGKILL
        after `stop_timeout`) whatever it is doing. None disables the limit; don't.
    stop_timeout : float
        Default grace period of :meth:`stop` between SIGINT and SIGKILL.
    cwd : path-like, optional
        Working directory of the child.
    kill_with_parent : bool
        If True (default), the child is sent SIGKILL by the kernel if the parent thread
        that started it dies (Linux ``PR_SET_PDEATHSIG``), so a crashed test runner
        leaves no orphans. Start processes from a thread that outlives them.

    Attributes
    ----------
    killed : bool
        True once SIGKILL had to be sent.
    timed_out : bool
        True if the wall-clock limit fired.

    """

    def __init__(self, name, command, env=None, log_dir=None,
                 wall_limit=DEFAULT_WALL_LIMIT, stop_timeout=DEFAULT_STOP_TIMEOUT,
                 cwd=None, kill_with_parent=True):
        self.name = str(name)
        self.command = [str(part) for part in command]
        self.env = dict(os.environ if env is None else env)
        self.log_dir = Path(tempfile.mkdtemp(prefix='ofc-') if log_dir is None else log_dir)
        self.wall_limit = wall_limit
        self.stop_timeout = stop_timeout
        self.cwd = cwd
        self.kill_with_parent = kill_with_parent
        self.stdout_path = self.log_dir / f'{self.name}.stdout.log'
        self.stderr_path = self.log_dir / f'{self.name}.stderr.log'
        self.killed = False
        self.timed_out = False
        self.started_at = None
        self._popen = None
        self._watchdog = None
        self._lock = threading.Lock()

    def __repr__(self):
        return f'ManagedProcess({self.name!r}, pid={self.pid}, returncode={self.returncode})'

    def __enter__(self):
        if self._popen is None:
            self.start()
        return self

    def __exit__(self, exc_type, exc_value, traceback):
        self.stop()
        return False

    @property
    def pid(self):
        """Return the process id, or None before :meth:`start`."""
        return None if self._popen is None else self._popen.pid

    @property
    def returncode(self):
        """Return the exit code (negative signal number if signalled), None while running."""
        if self._popen is None:
            return None
        return self._popen.poll()

    @property
    def running(self):
        """Return True if started and not yet exited."""
        return self._popen is not None and self._popen.poll() is None

    def start(self):
        """
        Start the child, with stdout and stderr going to the log files.

        Returns
        -------
        ManagedProcess
            This object, for chaining.

        Raises
        ------
        RuntimeError
            If already started.

        """
        if self._popen is not None:
            raise RuntimeError(f'{self.name} already started')
        self.log_dir.mkdir(parents=True, exist_ok=True)
        preexec = _parent_death_signal_setter() if self.kill_with_parent else None
        with open(self.stdout_path, 'wb') as out, open(self.stderr_path, 'wb') as err:
            self._popen = subprocess.Popen(
                self.command, env=self.env, cwd=self.cwd, stdin=subprocess.DEVNULL,
                stdout=out, stderr=err, start_new_session=True,
                preexec_fn=preexec)
        self.started_at = time.monotonic()
        if self.wall_limit is not None:
            self._watchdog = threading.Timer(self.wall_limit, self._on_wall_limit)
            self._watchdog.daemon = True
            self._watchdog.start()
        return self

    def send_signal(self, signum):
        """
        Send a signal to the child if it is still running.

        Parameters
        ----------
        signum : int
            Signal number, e.g. ``signal.SIGTERM``.

        """
        if self._popen is not None and self._popen.poll() is None:
            self._popen.send_signal(signum)

    def wait(self, timeout):
        """
        Wait for the child to exit, at most `timeout` seconds.

        Parameters
        ----------
        timeout : float
            Seconds.

        Returns
        -------
        int or None
            The exit code, or None if it is still running.

        """
        if self._popen is None:
            return None
        try:
            return self._popen.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return None

    def stop(self, timeout=None, signum=signal.SIGINT):
        """
        Stop the child: `signum` (SIGINT), then SIGKILL after `timeout`, and reap it.

        Safe to call more than once and from several threads; a child that already exited
        is only reaped.

        Parameters
        ----------
        timeout : float, optional
            Grace period in seconds before SIGKILL; ``stop_timeout`` if omitted.
        signum : int
            First signal to send.

        Returns
        -------
        int or None
            The exit code (``-9`` if it had to be killed), None if never started.

        """
        if self._popen is None:
            return None
        timeout = self.stop_timeout if timeout is None else timeout
        with self._lock:
            if self._watchdog is not None and threading.current_thread() is not self._watchdog:
                self._watchdog.cancel()
            if self._popen.poll() is None:
                self._popen.send_signal(signum)
                try:
                    self._popen.wait(timeout=timeout)
                except subprocess.TimeoutExpired:
                    self.killed = True
                    self._popen.kill()
                    self._popen.wait()
            return self._popen.returncode

    def log_text(self, stream='both'):
        """
        Return what the child wrote so far.

        Parameters
        ----------
        stream : {'stdout', 'stderr', 'both'}
            Which log; 'both' gives stdout followed by stderr.

        Returns
        -------
        str
            The text (undecodable bytes replaced); empty if nothing was written yet.

        """
        paths = {'stdout': [self.stdout_path], 'stderr': [self.stderr_path],
                 'both': [self.stdout_path, self.stderr_path]}[stream]
        parts = []
        for path in paths:
            try:
                parts.append(path.read_text(encoding='utf-8', errors='replace'))
            except FileNotFoundError:
                parts.append('')
        return ''.join(parts)

    def wait_for_output(self, text, timeout, stream='stdout', period=0.02):
        """
        Wait until `text` appears in the child's log, at most `timeout` seconds.

        Parameters
        ----------
        text : str
            Substring to look for.
        timeout : float
            Seconds.
        stream : {'stdout', 'stderr', 'both'}
            Which log to search.
        period : float
            Polling period in seconds.

        Returns
        -------
        bool
            True if found; False on timeout or if the child exited without writing it.

        """
        deadline = time.monotonic() + timeout
        while True:
            if text in self.log_text(stream):
                return True
            if not self.running or time.monotonic() >= deadline:
                return text in self.log_text(stream)
            time.sleep(period)

    def _on_wall_limit(self):
        self.timed_out = True
        self.stop()


class ProcessGroup:
    """
    Context manager owning several :class:`ManagedProcess`, stopped in reverse order.

    On exit, normal or by exception, every process is stopped (SIGINT, then SIGKILL after
    the grace period), last started first; an error stopping one does not keep the others
    running. Exceptions from the ``with`` body propagate.

    Parameters
    ----------
    log_dir : path-like, optional
        Directory for all log files; a new temporary directory if omitted.
    env : mapping, optional
        Default environment for processes started with :meth:`start`.
    wall_limit : float or None
        Default wall-clock limit of each process, in seconds.
    stop_timeout : float
        Grace period between SIGINT and SIGKILL for each process.
    clean_shm : bool
        If True, run :func:`clean_shared_memory` after stopping when a process had to be
        killed.

    """

    def __init__(self, log_dir=None, env=None, wall_limit=DEFAULT_WALL_LIMIT,
                 stop_timeout=DEFAULT_STOP_TIMEOUT, clean_shm=True):
        self.log_dir = Path(tempfile.mkdtemp(prefix='ofc-') if log_dir is None else log_dir)
        self.env = env
        self.wall_limit = wall_limit
        self.stop_timeout = stop_timeout
        self.clean_shm = clean_shm
        self.processes = []

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc_value, traceback):
        self.stop_all()
        return False

    def __iter__(self):
        return iter(self.processes)

    def __getitem__(self, name):
        for process in self.processes:
            if process.name == name:
                return process
        raise KeyError(name)

    def start(self, name, command, env=None, wall_limit=None, **kwargs):
        """
        Create, start and own a :class:`ManagedProcess`.

        Parameters
        ----------
        name : str
            Process name (log file prefix); should be unique in the group.
        command : sequence of str
            Program and arguments.
        env : mapping, optional
            Environment; the group's if omitted.
        wall_limit : float, optional
            Wall-clock limit; the group's if omitted.
        **kwargs
            Passed on to :class:`ManagedProcess` (``cwd``, ``kill_with_parent``, ...).

        Returns
        -------
        ManagedProcess
            The started process.

        """
        process = ManagedProcess(
            name, command, env=self.env if env is None else env, log_dir=self.log_dir,
            wall_limit=self.wall_limit if wall_limit is None else wall_limit,
            stop_timeout=self.stop_timeout, **kwargs)
        self.processes.append(process)
        process.start()
        return process

    def add(self, process):
        """
        Take ownership of an existing (started or not) :class:`ManagedProcess`.

        Parameters
        ----------
        process : ManagedProcess
            Process to stop with the group.

        Returns
        -------
        ManagedProcess
            The same process.

        """
        self.processes.append(process)
        return process

    def stop_all(self, timeout=None):
        """
        Stop every process, last started first.

        Parameters
        ----------
        timeout : float, optional
            Grace period per process; the group's ``stop_timeout`` if omitted.

        Returns
        -------
        dict
            Process name to exit code.

        Raises
        ------
        Exception
            The first error raised while stopping, re-raised after all were tried.

        """
        codes = {}
        first_error = None
        for process in reversed(self.processes):
            try:
                codes[process.name] = process.stop(timeout)
            except Exception as error:  # keep stopping the others
                if first_error is None:
                    first_error = error
        if self.clean_shm and any(process.killed for process in self.processes):
            clean_shared_memory()
        if first_error is not None:
            raise first_error
        return codes


def _configured_range():
    text = os.environ.get(DOMAIN_ID_RANGE_VARIABLE)
    if not text:
        return DEFAULT_DOMAIN_ID_RANGE
    try:
        low_text, high_text = text.split('-')
        return _check_domain_id(low_text), _check_domain_id(high_text)
    except ValueError as error:
        raise ValueError(
            f'{DOMAIN_ID_RANGE_VARIABLE}={text!r}: expected LOW-HIGH within '
            f'{DOMAIN_ID_LIMITS[0]}-{DOMAIN_ID_LIMITS[1]}') from error


def _check_domain_id(value):
    try:
        domain_id = int(str(value).strip())
    except ValueError:
        raise ValueError(f'domain id {value!r} is not an integer') from None
    low, high = DOMAIN_ID_LIMITS
    if not low <= domain_id <= high:
        raise ValueError(f'domain id {domain_id} outside {low}-{high}')
    return domain_id


def _parent_death_signal_setter():
    # Resolved in the parent: the function runs in the forked child before exec, where
    # loading libraries is unsafe if the parent had other threads.
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    prctl.argtypes = [ctypes.c_int, ctypes.c_ulong]
    prctl.restype = ctypes.c_int
    return functools.partial(prctl, PR_SET_PDEATHSIG, int(signal.SIGKILL))
