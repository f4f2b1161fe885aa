"""
A node's health on ``/diagnostics``: input rates and ages, rejections, state, and problems.

Besides the counts, every publication checks what makes a node wait silently or work on the
wrong time base, and reports it as an ERROR in the status (and once in the log, when it
starts):

- an input with no message for ``input_timeout`` seconds since its last message, named with
  its topic, its QoS and the number of matched publishers (an input that has never arrived is
  a WARN with the same text: a robot that is still coming up is no fault);
- ``use_sim_time`` with nothing publishing ``/clock`` (lockstep without the plant), or
  ``clock_mode`` lockstep without ``use_sim_time`` in a node that does not publish ``/clock``;
- an offset between the node's clock and the stamps of its poses: the running median of
  ``clock - stamp`` is reported as a value, a WARN above half of ``max_future_stamp`` and an
  ERROR above it (two hosts without clock synchronisation, or lockstep stamps in a real-time
  node);
- a WARN for each of rclpy's QoS overrides (``qos_overrides.<topic>...``) given to the node
  that no publisher or subscription of the node declared: it changes nothing;
- a WARN when the executor's thread runs below the ``realtime_priority`` asked (the system
  refused it; ``real-time priority (SCHED_FIFO)`` is the one it runs at), and one when
  ``lock_memory`` asked and no memory of the process is locked (``memory locked [MiB]``).

The paper's conditions that a node checks after a run-time change are computed on a worker
thread (:meth:`NodeDiagnostics.report_conditions_later`): a check takes tens of milliseconds,
and on the executor's thread it held up the estimates and the torques for as long.
"""

from collections import Counter, deque
from concurrent.futures import ThreadPoolExecutor
import math
import statistics
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from ofc_nodes.qos import create_publisher
from ofc_nodes.rclpy_compat import parameter_overrides
from ofc_nodes.realtime import fifo_priority, locked_kib
from rclpy.clock import Clock, ClockType
from rclpy.qos import QoSProfile

# A node reports itself overloaded from this executor busy fraction, or when its diagnostics
# timer fires this many periods after the previous time.
OVERLOADED = 0.9
LATE = 1.5
# The clock offset is the median of the last poses' offsets: one late pose does not move it.
OFFSET_SAMPLES = 50
# Used where a node has no max_future_stamp (or 0: no check) [s].
DEFAULT_OFFSET_LIMIT = 0.5
# Used where a node has no input_timeout parameter [s].
DEFAULT_INPUT_TIMEOUT = 3.0
# Discovery of the /clock publisher may take a moment after start [s].
CLOCK_GRACE = 1.5
# How often the executor's thread looks for conditions computed on the worker thread [s].
FINISHED_POLL = 0.01
# The value with the executor thread's SCHED_FIFO priority (0: the default scheduler).
SCHEDULING_KEY = 'real-time priority (SCHED_FIFO)'
# The value with the process's locked memory (VmLck, 0: not locked).
LOCKED_MEMORY_KEY = 'memory locked [MiB]'


def qos_text(qos):
    """Return a QoS profile's reliability and durability, e.g. ``reliable, volatile``."""
    return f'{qos.reliability.name.lower()}, {qos.durability.name.lower()}'


# A start within this of the suite's t = 0 is one start at any rate [ns]. The announcement of
# t = 0 is one hop of the middleware: at 1 kHz it reached the observer after the next pose
# (the estimate started 1.8 ms after t = 0 in one run of ofc-loop --rate 1000), so a tolerance
# of one 1 ms period warned on a normal start. 10 ms is the period of the paper's 100 Hz loop.
START_TOLERANCE_NS = 10_000_000


def start_agreement(what, stamp_ns, start_ns, period_ns):
    """
    Return the problem when a node's start misses the suite's t = 0 by more than its tolerance.

    Parameters
    ----------
    what : str
        What started at ``stamp_ns``, for the text (``the observer's estimate``).
    stamp_ns, start_ns : int
        That start and the reference's t = 0 [ns].
    period_ns : int
        The control period [ns]: the tolerance, or ``START_TOLERANCE_NS`` if that is longer.

    Returns
    -------
    tuple or None
        ``(DiagnosticStatus.WARN, text)`` with both stamps and their difference, or ``None``.

    """
    lag = stamp_ns - start_ns
    if abs(lag) <= max(period_ns, START_TOLERANCE_NS):
        return None
    return (DiagnosticStatus.WARN, (
        f'start: {what} at {stamp_ns / 1e9:.6f} s, {abs(lag) / 1e9:.3f} s '
        f'{"after" if lag > 0 else "before"} the reference\'s t = 0 ({start_ns / 1e9:.6f} s): '
        'the nodes did not start together, or this node was restarted (docs/robot.md, one '
        'start)'))


# Distinct rejection reasons counted apart, at most; the rest under OTHER_REASONS.
MAX_REJECTION_REASONS = 32
OTHER_REASONS = f'other reasons (past the first {MAX_REJECTION_REASONS})'


class NodeDiagnostics:
    """
    Publish a node's health on ``/diagnostics``: input rates and ages, rejections, state.

    Parameters
    ----------
    node : rclpy.node.Node
        The node.
    inputs : sequence of str
        Names of the inputs whose rate and age are reported.
    period : float
        Publication period [s] (steady clock).
    watched : dict, optional
        Input name -> topic of the inputs whose silence is an error; by default every input,
        named as its topic. An input whose topic the node does not subscribe to is skipped.

    """

    def __init__(self, node, inputs, period=1.0, watched=None):
        self.node = node
        self.publisher = create_publisher(node, DiagnosticArray, '/diagnostics',
                                          QoSProfile(depth=10), managed=False)
        self.counts = dict.fromkeys(inputs, 0)
        self.reported = dict(self.counts)
        self.last_arrival = dict.fromkeys(inputs)
        self.watched = dict(watched) if watched is not None else {n: n for n in inputs}
        self.started = time.monotonic()
        self.offsets = deque(maxlen=OFFSET_SAMPLES)
        self.problems = {}
        self.rejected = Counter()
        self.next_reject_log = 0.0
        self.values = {}
        self.conditions = {}
        # Conditions computed off the executor's thread: (generation, results) when done.
        self.worker = None
        self.requested = 0
        self.finished = None
        self.finished_lock = threading.Lock()
        # Polls for them on the executor's thread (EventsExecutor has no guard conditions).
        self.finished_poll = None
        self.state = ('starting', DiagnosticStatus.OK)
        self.period = period
        # Overload, seen from this timer: the CPU time of the thread that spins the node (the
        # timer runs there) per wall time, and how late the timer itself comes. Either way
        # the callbacks cannot keep up, and the middleware drops what waits for them.
        self.busy_since = (time.monotonic(), time.thread_time())
        node.create_timer(period, self.publish, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def arrived(self, name):
        """Note that an input arrived."""
        self.counts[name] += 1
        self.last_arrival[name] = time.monotonic()

    def stamped(self, stamp_ns):
        """Note the stamp of a pose, for the offset between its clock and the node's."""
        self.offsets.append(self.node.get_clock().now().nanoseconds - stamp_ns)

    def age(self, name):
        """Return the seconds since an input last arrived, or infinity if it never did."""
        last = self.last_arrival[name]
        return math.inf if last is None else time.monotonic() - last

    def reject(self, reason):
        """Count a rejected message, and log it (at most once a second)."""
        if reason not in self.rejected and len(self.rejected) >= MAX_REJECTION_REASONS:
            # A reason that carries the input's values (a gap's length, a frame) is a new key
            # each time: past the bound they share one count, and the log still says which.
            self.rejected[OTHER_REASONS] += 1
        else:
            self.rejected[reason] += 1
        # Throttled here, not by rclpy: its logger finds its caller's frame on every call,
        # throttled or not (~250 us), which let a flood of junk starve the good input.
        now = time.monotonic()
        if now >= self.next_reject_log:
            self.next_reject_log = now + 1.0
            count = self.rejected[reason] if reason in self.rejected else \
                self.rejected[OTHER_REASONS]
            self.node.get_logger().warn(f'rejected: {reason} ({count} so far)')

    def report_conditions(self, results):
        """
        Report the paper's conditions that this node checks, at start and after a change.

        Parameters
        ----------
        results : list of ofc_robot.conditions.ConditionResult
            The conditions: each is a value ``condition NAME``, each failure an ERROR and
            each undecided one a WARN (logged now, and in the status of every publication).

        """
        changed = False
        for result in results:
            key = f'condition {result.name}'
            changed |= not self.values.get(key, '').startswith(result.status)
            self.values[key] = f'{result.status}: {result.explanation}'
            failed = self.conditions.pop(key, None)
            if result.passed:
                self.problems.pop(key, None)
                if failed is not None:
                    self.node.get_logger().info(f'resolved: {failed[1]}')
                continue
            if result.decided:
                text = f'{result.name} ({result.reference}) fails: {result.explanation}'
                self.conditions[key] = (DiagnosticStatus.ERROR, text)
            else:
                # The evidence cannot decide: say so, never as a fault.
                text = f'{result.name} ({result.reference}): {result.explanation}'
                self.conditions[key] = (DiagnosticStatus.WARN, text)
            if self.problems.get(key) != self.conditions[key]:
                # rclpy wants one severity per logging call site, hence two calls.
                if result.decided:
                    self.node.get_logger().error(text)
                else:
                    self.node.get_logger().warn(text)
            # Logged here at once; the publications then find it known.
            self.problems[key] = self.conditions[key]
        if changed:
            passed = sum(result.passed for result in results)
            self.node.get_logger().info(f'conditions: {passed} of {len(results)} hold '
                                        f'({", ".join(r.name for r in results)}; ofc-check)')

    def report_conditions_later(self, compute):
        """
        Compute the conditions on a worker thread, then report them on the executor's.

        Parameters
        ----------
        compute : callable
            ``compute() -> list of ConditionResult``, of a configuration that no later change
            modifies (the results of an older request than the newest are dropped).

        """
        if self.worker is None:
            self.worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix='conditions')
            self.finished_poll = self.node.create_timer(
                FINISHED_POLL, self._report_finished,
                clock=Clock(clock_type=ClockType.STEADY_TIME))
        else:
            self.finished_poll.reset()
        self.requested += 1
        generation = self.requested

        def work():
            try:
                results = compute()
            except Exception as error:  # noqa: B902 reported on the executor's thread
                results = error
            with self.finished_lock:
                self.finished = (generation, results)

        self.worker.submit(work)

    def _report_finished(self):
        with self.finished_lock:
            finished, self.finished = self.finished, None
        if finished is None or finished[0] != self.requested:
            return  # not done, or a newer request is on its way
        self.finished_poll.cancel()
        if isinstance(finished[1], Exception):
            self.node.get_logger().error(f'conditions not checked: {finished[1]!r}')
        else:
            self.report_conditions(finished[1])

    def flag(self, key, problem):
        """Report a lasting ``problem``, ``(level, text)``, under ``key``; ``None`` clears it."""
        if problem is None:
            self.conditions.pop(key, None)
        else:
            self.conditions[key] = problem

    def set_state(self, text, level=DiagnosticStatus.OK):
        """Set the state line (for example the watchdog's) and its level."""
        if (text, level) != self.state:
            # rclpy wants one severity per logging call site, hence two calls.
            if level == DiagnosticStatus.OK:
                self.node.get_logger().info(f'state: {text}')
            else:
                self.node.get_logger().warn(f'state: {text}')
        self.state = (text, level)

    def _parameter(self, name, default):
        node = self.node
        return node.get_parameter(name).value if node.has_parameter(name) else default

    def _subscription(self, topic):
        """Return the node's subscription to a topic (after remapping), or ``None``."""
        resolved = self.node.resolve_topic_name(topic)
        return next((s for s in self.node.subscriptions if s.topic_name == resolved), None)

    def check(self):
        """
        Return the problems now, by kind: ``{key: (level, text)}``.

        Also updates the ``clock - pose stamp`` value.
        """
        # First: logged before an input's silence that the same check finds.
        problems = {**self._scheduling_problems(), **self._memory_lock_problems()}
        now = time.monotonic()
        timeout = self._parameter('input_timeout', DEFAULT_INPUT_TIMEOUT)
        for name, topic in self.watched.items():
            subscription = self._subscription(topic)
            if not timeout or subscription is None:
                continue
            last = self.last_arrival.get(name)
            silent = now - (self.started if last is None else last)
            if silent > timeout:
                # An input that never came is a robot still coming up (a WARN); one that
                # came and stopped is a live input lost (an ERROR).
                level, since = (DiagnosticStatus.WARN, 'since start, none yet') if last is None \
                    else (DiagnosticStatus.ERROR, 'since the last one')
                problems[f'input {name}'] = (level, (
                    f'no {name} on {subscription.topic_name} '
                    f'({qos_text(subscription.qos_profile)}) for {silent:.1f} s {since}, '
                    f'{subscription.get_publisher_count()} publisher(s) matched'))
        problems.update(self._clock_problems(now))
        problems.update(self.conditions)
        unused = sorted(name for name in parameter_overrides(self.node)
                        if name.startswith('qos_overrides.') and not self.node.has_parameter(name))
        if unused:
            problems['qos overrides'] = (DiagnosticStatus.WARN, (
                f'QoS override(s) {unused} match no publisher or subscription of this node '
                'that takes overrides: ignored'))
        return problems

    def _clock_problems(self, now):
        problems = {}
        sim_time = self._parameter('use_sim_time', False)
        if sim_time and now - self.started > CLOCK_GRACE:
            clock = self._subscription('/clock')
            duration = self._parameter('scenario.duration', 0.0)
            # The plant leaves when its run has reached scenario.duration: the clock standing
            # exactly there with no publisher is the run's normal end, not a fault (another
            # clock, a simulator's or a bag's, that stops elsewhere still is).
            sim_now = self.node.get_clock().now().nanoseconds
            finished = duration > 0.0 and sim_now == round(duration * 1e9)
            if clock is not None and clock.get_publisher_count() == 0 and not finished:
                # As for an input: none yet is a loop still coming up (a plant that compiles
                # its hot loops at its first start), a WARN; a clock that came (simulated
                # time past 0) and went is an ERROR.
                came = sim_now > 0
                problems['clock'] = (DiagnosticStatus.ERROR if came else DiagnosticStatus.WARN, (
                    f'use_sim_time is true but nothing publishes {clock.topic_name}'
                    f'{"" if came else " (none yet)"}: lockstep needs the plant simulator; '
                    'with a robot, use clock_mode realtime and use_sim_time false'))
        publishes_clock = any(p.topic_name == self.node.resolve_topic_name('/clock')
                              for p in self.node.publishers)
        if self._parameter('clock_mode', None) == 'lockstep' and not sim_time and \
                not publishes_clock:
            problems['clock'] = (DiagnosticStatus.ERROR, (
                'clock_mode is lockstep but use_sim_time is false: this node follows the '
                'wall clock, not the plant'))
        if self.offsets:
            offset = statistics.median(self.offsets) / 1e9
            self.values['clock - pose stamp, median [s]'] = f'{offset:.6f}'
            limit = self._parameter('max_future_stamp', 0.0) or DEFAULT_OFFSET_LIMIT
            level = DiagnosticStatus.ERROR if abs(offset) > limit else \
                DiagnosticStatus.WARN if abs(offset) > limit / 2 else None
            if level is not None:
                problems['clock offset'] = (level, (
                    f'pose stamps are {abs(offset):.3f} s '
                    f'{"behind" if offset > 0 else "ahead of"} this node\'s clock (limit '
                    f'{limit:g} s): unsynchronised hosts, or a clock_mode / use_sim_time '
                    'mismatch'))
        return problems

    def _scheduling_problems(self):
        """Report the executor thread's SCHED_FIFO priority; a WARN if below the one asked."""
        # This thread's: the executor's, which runs this timer and every callback.
        running = fifo_priority()
        self.values[SCHEDULING_KEY] = str(running)
        asked = self._parameter('realtime_priority', 0)
        if running >= asked:
            return {}  # in one process of several nodes (ofc-robot) the highest asked
        return {'scheduling': (DiagnosticStatus.WARN, (
            f'realtime_priority {asked} asked, but the executor runs at SCHED_FIFO priority '
            f'{running} (0: the default scheduler): the log at the start says why (on Linux, '
            'and how to allow it)'))}

    def _memory_lock_problems(self):
        """Report the process's locked memory; a WARN if ``lock_memory`` asked and none is."""
        locked = locked_kib()
        self.values[LOCKED_MEMORY_KEY] = f'{locked / 1024:.0f}'
        if locked or not self._parameter('lock_memory', False):
            return {}
        return {'memory lock': (DiagnosticStatus.WARN, (
            'lock_memory asked, but no memory of this process is locked: the log at the start '
            'says why (on Linux, and how to allow it)'))}

    def _log_problems(self, problems):
        for key, (level, text) in problems.items():
            if self.problems.get(key, (None,))[0] != level:
                # rclpy wants one severity per logging call site, hence two calls.
                if level == DiagnosticStatus.ERROR:
                    self.node.get_logger().error(text)
                else:
                    self.node.get_logger().warn(text)
        for key in self.problems.keys() - problems.keys():
            self.node.get_logger().info(f'resolved: {self.problems[key][1]}')
        self.problems = problems

    def _busy_fraction(self):
        """Return the executor thread's CPU time per wall time, and the wall time [s]."""
        wall, cpu = time.monotonic(), time.thread_time()
        last_wall, last_cpu = self.busy_since
        self.busy_since = (wall, cpu)
        interval = wall - last_wall
        return ((cpu - last_cpu) / interval if interval > 0.0 else 0.0), interval

    def publish(self):
        """Publish one DiagnosticArray."""
        problems = self.check()
        self._log_problems(problems)
        text, level = self.state
        if level == DiagnosticStatus.OK and self.rejected:
            level = DiagnosticStatus.WARN
        busy, interval = self._busy_fraction()
        if busy >= OVERLOADED or interval > LATE * self.period:
            text = f'{text}; overloaded: executor busy {100.0 * busy:.0f} %, diagnostics ' \
                   f'{interval:.2f} s apart'
            level = max(level, DiagnosticStatus.WARN, key=ord)
        if problems:
            level = max([level] + [p[0] for p in problems.values()])
            text = '; '.join([text] + [p[1] for p in problems.values()])
        status = DiagnosticStatus(level=level, name=self.node.get_fully_qualified_name(),
                                  message=text, hardware_id='ofc')
        values = []
        for name, count in self.counts.items():
            rate = (count - self.reported[name]) / self.period
            values.append(KeyValue(key=f'{name} rate [Hz]', value=f'{rate:.1f}'))
            values.append(KeyValue(key=f'{name} age [s]', value=f'{self.age(name):.3f}'))
            values.append(KeyValue(key=f'{name} received', value=str(count)))
        self.reported = dict(self.counts)
        for reason, count in sorted(self.rejected.items()):
            values.append(KeyValue(key=f'rejected: {reason}', value=str(count)))
        values.append(KeyValue(key='executor busy [%]', value=f'{100.0 * busy:.0f}'))
        for key, value in self.values.items():
            values.append(KeyValue(key=key, value=str(value)))
        status.values = values
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.node.get_clock().now().to_msg()
        self.publisher.publish(array)
