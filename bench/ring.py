#!/usr/bin/env python3
"""
Bare rclpy ring benchmark: the floor under any ofc node graph.

Three processes relay a ``std_msgs/Float64MultiArray`` of two doubles around a ring
(A -> B -> C -> A) with empty callbacks; A measures the round trip with
``time.perf_counter_ns`` carried in the message. For each executor mode:

* sequential ping-pong: N round trips after discovery and warm-up (round trips/s, p50/p99);
* rate-driven: A publishes from a timer at 200 Hz and 500 Hz (p50/p99 round trip, missed
  timer periods, replies later than one period, lost replies);
* shutdown: SIGINT or SIGTERM (alternating per repeat) to all three while the ring runs at
  200 Hz; each process's exit code within 5 s, or 'killed'.

Other modes: ``--discovery-pairs N`` measures time-to-match of fresh process pairs with and
without ``ofc_nodes/fastdds_profile.xml``; ``--spin-once-probe`` checks whether a process
blocked in ``spin_once`` stops on SIGINT/SIGTERM.

Run from the repository root with the venv's Python, e.g.::

    .venv/bin/python bench/ring.py --json bench-ring.json

"""

import argparse
import json
import os
from pathlib import Path
import signal
import statistics
import sys
import tempfile
import time

REPO_ROOT = Path(__file__).resolve().parent.parent
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

from ofc_nodes.realtime import priority_argument, set_fifo_priority  # noqa: E402
from ofc_nodes.tools.processes import clean_shared_memory  # noqa: E402
from ofc_nodes.tools.processes import ProcessGroup  # noqa: E402
from ofc_nodes.tools.processes import ros_environment  # noqa: E402

EXECUTORS = ('single', 'multi', 'events', 'events_once')
RATES = (200.0, 500.0)
DOMAIN_BASE = 100
DOMAIN_COUNT = 40
SHUTDOWN_BOUND = 5.0
IDLE_RATE = 200.0
RING_READY_TIMEOUT = 5.0


# --------------------------------------------------------------------------- node side

def make_executor(kind):
    """Return a new executor for mode `kind` (rclpy must be initialised)."""
    from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
    if kind == 'single':
        return SingleThreadedExecutor()
    if kind == 'multi':
        return MultiThreadedExecutor()
    if kind in ('events', 'events_once'):
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    raise ValueError(f'unknown executor {kind!r}')


def spin_until_shutdown(node, kind, spin_once_timeout, tolerant=False):
    """
    Spin `node` in mode `kind` until shutdown; print how it ended; clean up.

    With `tolerant`, an exception raised after the context was shut down (a callback that
    published while SIGTERM shut the context down) counts as a clean stop.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException
    executor = make_executor(kind)
    executor.add_node(node)
    how = 'spin returned'
    try:
        if kind == 'events_once':
            while rclpy.ok():
                executor.spin_once(timeout_sec=spin_once_timeout)
            how = 'context not ok'
        else:
            executor.spin()
    except KeyboardInterrupt:
        how = 'KeyboardInterrupt'
    except ExternalShutdownException:
        how = 'ExternalShutdownException'
    except Exception as error:  # reported, then re-raised: the exit code shows it
        how = f'{type(error).__name__}: {error}'
        if not (tolerant and not rclpy.ok()):
            raise
        how = 'tolerated after shutdown: ' + how
    finally:
        print(f'EXIT {how}', flush=True)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


def percentile(values, fraction):
    """Return the nearest-rank percentile of `values` (fraction in 0-1), None if empty."""
    if not values:
        return None
    ordered = sorted(values)
    index = min(len(ordered) - 1, max(0, int(round(fraction * len(ordered) + 0.5)) - 1))
    return ordered[index]


def summary_us(samples_ns):
    """Return p50, p99 and max of nanosecond samples, in microseconds."""
    def us(value):
        return None if value is None else round(value / 1000.0, 1)
    return {'p50_us': us(percentile(samples_ns, 0.50)),
            'p99_us': us(percentile(samples_ns, 0.99)),
            'max_us': us(max(samples_ns) if samples_ns else None)}


class Pinger:
    """Node A: warm-up, sequential ping-pong, rate-driven phases, then idle traffic."""

    def __init__(self, node, args):
        from std_msgs.msg import Float64MultiArray
        self.node = node
        self.args = args
        self.msg = Float64MultiArray()
        self.pub = node.create_publisher(Float64MultiArray, 'ring/ab', 10)
        self.sub = node.create_subscription(Float64MultiArray, 'ring/ca', self.on_reply, 10)
        self.seq = 0
        self.sent_at = 0
        self.phase = 'warmup'
        self.results = {'executor': args.executor}
        self.t_start = time.perf_counter()
        self.warm = 0
        self.rtts = []
        self.rates = list(args.rates)
        self.rate = None
        self.stalls = 0
        self.deadline = None
        self.timer = None
        self.watchdog = node.create_timer(0.05, self.watchdog_tick)

    def send(self):
        self.seq += 1
        self.sent_at = time.perf_counter_ns()
        self.msg.data = [float(self.seq), float(self.sent_at)]
        self.pub.publish(self.msg)

    def watchdog_tick(self):
        waited = time.perf_counter_ns() - self.sent_at
        if self.phase == 'warmup' and waited > 300_000_000:
            self.send()
        elif self.phase == 'sequential':
            if time.perf_counter() > self.deadline:
                self.finish_sequential()
            elif waited > 1_000_000_000:
                self.stalls += 1
                self.send()

    def on_reply(self, msg):
        now = time.perf_counter_ns()
        seq = int(msg.data[0])
        rtt = now - int(msg.data[1])
        if self.phase == 'warmup':
            if seq != self.seq:
                return
            if self.warm == 0:
                self.results['ring_ready_s'] = round(time.perf_counter() - self.t_start, 3)
                print('RING_READY', flush=True)
            self.warm += 1
            if self.warm < self.args.warmup:
                self.send()
                return
            self.phase = 'sequential'
            self.cpu0 = time.process_time()
            self.wall0 = time.perf_counter()
            self.deadline = self.wall0 + self.args.max_seconds
            self.send()
        elif self.phase == 'sequential':
            if seq != self.seq:
                return
            self.rtts.append(rtt)
            if len(self.rtts) < self.args.round_trips:
                self.send()
                return
            self.finish_sequential()
        elif self.phase == 'rate':
            sent = self.rate['outstanding'].pop(seq, None)
            if sent is not None:
                self.rate['rtts'].append(now - sent)

    def finish_sequential(self):
        wall = time.perf_counter() - self.wall0
        self.phase = 'between'
        self.watchdog.cancel()
        self.results['sequential'] = dict(
            round_trips=len(self.rtts), seconds=round(wall, 4),
            round_trips_per_s=round(len(self.rtts) / wall, 1),
            cpu_a_percent=round(100.0 * (time.process_time() - self.cpu0) / wall, 1),
            stalls_over_1s=self.stalls, hit_time_cap=len(self.rtts) < self.args.round_trips,
            **summary_us(self.rtts))
        self.next_rate()

    def next_rate(self):
        if self.rate is not None:
            self.finish_rate()
        if not self.rates:
            self.phase = 'idle'
            print('RESULT ' + json.dumps(self.results), flush=True)
            self.timer = self.node.create_timer(1.0 / IDLE_RATE, self.idle_tick)
            return
        hz = self.rates.pop(0)
        self.phase = 'rate'
        self.rate = {'hz': hz, 'period_ns': int(1e9 / hz), 'ticks': [], 'outstanding': {},
                     'rtts': [], 'n': int(round(hz * self.args.rate_seconds)),
                     'cpu0': time.process_time(), 'wall0': time.perf_counter()}
        self.timer = self.node.create_timer(1.0 / hz, self.rate_tick)

    def rate_tick(self):
        rate = self.rate
        now = time.perf_counter_ns()
        if len(rate['ticks']) >= rate['n']:
            if rate.get('drain_from') is None:
                rate['drain_from'] = now
                rate['wall'] = time.perf_counter() - rate['wall0']
                rate['cpu'] = time.process_time() - rate['cpu0']
            if now - rate['drain_from'] > 100_000_000 or not rate['outstanding']:
                self.timer.cancel()
                self.next_rate()
            return
        rate['ticks'].append(now)
        self.seq += 1
        rate['outstanding'][self.seq] = now
        self.msg.data = [float(self.seq), float(now)]
        self.pub.publish(self.msg)

    def finish_rate(self):
        rate = self.rate
        period = rate['period_ns']
        ticks = rate['ticks']
        intervals = [b - a for a, b in zip(ticks, ticks[1:])]
        missed = sum(max(0, int(round(i / period)) - 1) for i in intervals)
        jitter = [abs(i - period) for i in intervals]
        key = f'rate_{int(rate["hz"])}hz'
        rtts = rate['rtts']
        late_replies = sum(1 for r in rtts if r >= period)
        self.results[key] = dict(
            hz=rate['hz'], ticks=len(ticks), replies=len(rtts),
            lost=len(ticks) - len(rtts), missed_periods=missed,
            replies_later_than_period=late_replies,
            tick_jitter_p99_us=summary_us(jitter)['p99_us'],
            cpu_a_percent=round(100.0 * rate['cpu'] / rate['wall'], 1),
            **summary_us(rtts))
        self.rate = None

    def idle_tick(self):
        self.send()


def node_main(args):
    """Run one benchmark role in this process."""
    import rclpy
    rclpy.init()
    node = rclpy.create_node(f'ring_{args.role}')
    keep = []
    if args.role == 'a':
        keep.append(Pinger(node, args))
    elif args.role in ('b', 'c'):
        from std_msgs.msg import Float64MultiArray
        topic_in, topic_out = {'b': ('ring/ab', 'ring/bc'), 'c': ('ring/bc', 'ring/ca')}[
            args.role]
        pub = node.create_publisher(Float64MultiArray, topic_out, 10)
        keep.append(node.create_subscription(Float64MultiArray, topic_in, pub.publish, 10))
    elif args.role in ('talker', 'listener'):
        keep.append(discovery_role(node, args.role))
    elif args.role == 'probe':
        return probe_role(node, args)
    if args.realtime_priority:
        # As the nodes' realtime_priority: every thread, before the first message. Refused,
        # the run stops: its numbers would pass for real-time ones.
        try:
            set_fifo_priority(args.realtime_priority)
        except OSError as error:
            print(f'ring: --realtime-priority {args.realtime_priority} refused: {error}',
                  file=sys.stderr, flush=True)
            return 2
    print('READY', flush=True)
    spin_until_shutdown(node, args.executor, args.spin_once_timeout,
                        args.tolerant_shutdown)
    return 0


def discovery_role(node, role):
    """Create one entity, busy-wait (bounded) for its match, print the times."""
    from std_msgs.msg import Float64MultiArray
    if role == 'talker':
        entity = node.create_publisher(Float64MultiArray, 'discovery', 10)
        count = entity.get_subscription_count
    else:
        entity = node.create_subscription(Float64MultiArray, 'discovery', lambda m: None, 10)
        count = entity.get_publisher_count
    created = time.monotonic()
    matched = None
    while time.monotonic() - created < 15.0:
        if count() >= 1:
            matched = time.monotonic()
            break
        time.sleep(0.002)
    print('MATCH ' + json.dumps({'created': created, 'matched': matched}), flush=True)
    return entity


def probe_role(node, args):
    """Block in spin_once(timeout) on an idle node until a signal; report how it ended."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    executor = make_executor(args.executor)
    executor.add_node(node)
    how = 'loop ended'
    print('SPINNING', flush=True)
    try:
        while rclpy.ok():
            if args.probe_call == 'rclpy':
                rclpy.spin_once(node, executor=executor, timeout_sec=args.spin_once_timeout)
            else:
                executor.spin_once(timeout_sec=args.spin_once_timeout)
        how = 'context not ok'
    except KeyboardInterrupt:
        how = 'KeyboardInterrupt'
    except ExternalShutdownException:
        how = 'ExternalShutdownException'
    finally:
        print(f'EXIT {how}', flush=True)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


# --------------------------------------------------------------------------- orchestrator

def node_command(role, args, executor, extra=()):
    """Return the command line starting this script in `role`."""
    tolerant = ['--tolerant-shutdown'] if args.tolerant_shutdown else []
    priority = (['--realtime-priority', str(args.realtime_priority)]
                if args.realtime_priority else [])
    return [sys.executable, str(Path(__file__).resolve()), '--role', role,
            '--executor', executor, '--spin-once-timeout', str(args.spin_once_timeout),
            *tolerant, *priority, *extra]


def cpu_snapshot(mine=()):
    """Return (time, {pid: CPU s incl. reaped children}) for processes not in `mine`."""
    tick = os.sysconf('SC_CLK_TCK')
    mine = {os.getpid(), *mine}
    usage = {}
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit() or int(entry.name) in mine:
            continue
        try:
            fields = (entry / 'stat').read_text().rsplit(')', 1)[1].split()
        except (OSError, IndexError):
            continue
        usage[int(entry.name)] = (int(fields[11]) + int(fields[12])) / tick
    return time.monotonic(), usage


def foreign_load(before, after):
    """Return the average number of cores used by other processes between two snapshots."""
    wall = after[0] - before[0]
    if wall <= 0:
        return None
    used = sum(cpu - before[1].get(pid, 0.0) for pid, cpu in after[1].items())
    return round(used / wall, 2)


def cpu_seconds(pid):
    """Return user+system CPU seconds used so far by `pid` (from /proc), None if gone."""
    try:
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    except (OSError, IndexError):
        return None
    return round((int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK'), 2)


def exit_outcome(process, deadline):
    """Wait for `process` until `deadline`; return its exit code or 'killed' (after SIGKILL)."""
    while process.running and time.monotonic() < deadline:
        time.sleep(0.005)
    code = process.wait(0.0)
    if code is None:
        process.stop(timeout=0.0)
        return 'killed'
    return code


def wait_until_quiet(threshold, budget):
    """Wait (at most `budget` s) until other processes use < `threshold` cores; return it."""
    give_up = time.monotonic() + budget
    while True:
        before = cpu_snapshot()
        time.sleep(1.0)
        load = foreign_load(before, cpu_snapshot())
        if load < threshold or time.monotonic() >= give_up:
            return load
        print(f'waiting: other processes use {load} cores', flush=True)


def ring_run(args, executor, sig, domain_id, log_dir):
    """Start the ring once, collect A's results, then test shutdown with `sig`."""
    env = ros_environment(domain_id)
    load_before = None
    if args.wait_quiet > 0:
        load_before = wait_until_quiet(args.quiet_threshold, args.wait_quiet)
    a_extra = ['--round-trips', str(args.round_trips), '--warmup', str(args.warmup),
               '--max-seconds', str(args.max_seconds),
               '--rate-seconds', str(args.rate_seconds),
               '--rates', *[str(r) for r in args.rates]]
    run_dir = Path(log_dir) / f'{executor}-{domain_id}-{sig.name}'
    with ProcessGroup(run_dir, env=env, wall_limit=args.run_limit,
                      stop_timeout=1.0) as group:
        for role in ('b', 'c'):
            group.start(role, node_command(role, args, executor))
        a = group.start('a', node_command('a', args, executor, a_extra))
        if not a.wait_for_output('RING_READY', timeout=RING_READY_TIMEOUT):
            result = {'executor': executor,
                      'error': f'no round trip within {RING_READY_TIMEOUT:g} s of start'}
        else:
            mine = [p.pid for p in group.processes]
            before = cpu_snapshot(mine)
            if not a.wait_for_output('RESULT ', timeout=args.run_limit - 10.0):
                result = {'executor': executor, 'error': 'no result'}
            else:
                line = [x for x in a.log_text('stdout').splitlines()
                        if x.startswith('RESULT ')][0]
                result = json.loads(line[len('RESULT '):])
            result['foreign_cpu_cores'] = foreign_load(before, cpu_snapshot(mine))
        result['foreign_cpu_cores_before'] = load_before
        time.sleep(0.2)
        result['cpu_seconds'] = {p.name: cpu_seconds(p.pid) for p in group.processes}
        started = time.monotonic()
        deadline = started + SHUTDOWN_BOUND
        for process in reversed(group.processes):
            process.send_signal(sig)
        outcomes = {}
        for process in group.processes:
            outcomes[process.name] = exit_outcome(process, deadline)
        result['shutdown'] = {
            'signal': sig.name, 'outcomes': outcomes,
            'seconds': round(time.monotonic() - started, 3),
            'clean': all(code == 0 for code in outcomes.values()),
            'how': {p.name: [x for x in p.log_text('stdout').splitlines()
                             if x.startswith('EXIT')][-1:] for p in group.processes}}
    clean_shared_memory()
    return result


def median_of(runs, phase, key):
    """Return the median of runs[*][phase][key] over runs that have it."""
    values = [r[phase][key] for r in runs if phase in r and r[phase].get(key) is not None]
    return round(statistics.median(values), 1) if values else None


def ring_main(args):
    """Run the ring for every executor mode and repeat; print and save a summary."""
    log_dir = Path(args.log_dir or tempfile.mkdtemp(prefix='ofc-ring-'))
    signals = (signal.SIGINT, signal.SIGTERM)
    report = {'environment': environment_facts(), 'arguments': vars(args), 'executors': {}}
    counter = 0
    for executor in args.executors:
        runs = []
        for repeat in range(args.repeats):
            sig = signals[repeat % 2]
            domain_id = DOMAIN_BASE + counter % DOMAIN_COUNT
            counter += 1
            result = ring_run(args, executor, sig, domain_id, log_dir)
            runs.append(result)
            print(f'{executor} #{repeat} {json.dumps(result)}', flush=True)
        quiet = [r for r in runs
                 if (r.get('foreign_cpu_cores') or 0.0) < args.quiet_threshold]
        summary = {'runs': runs, 'quiet_runs': len(quiet),
                   'foreign_cpu_cores': [r.get('foreign_cpu_cores') for r in runs]}
        chosen = quiet or runs
        for phase in ['sequential'] + [f'rate_{int(r)}hz' for r in args.rates]:
            keys = ('round_trips_per_s', 'p50_us', 'p99_us', 'max_us', 'cpu_a_percent')
            if phase != 'sequential':
                keys = keys[1:] + ('missed_periods', 'replies_later_than_period', 'lost')
            summary[phase] = {k: median_of(chosen, phase, k) for k in keys}
            if phase != 'sequential':
                summary[phase]['worst_missed_periods'] = max(
                    (r[phase]['missed_periods'] for r in chosen if phase in r), default=None)
        summary['shutdown'] = [
            {'signal': r['shutdown']['signal'], **r['shutdown']['outcomes'],
             'seconds': r['shutdown']['seconds'],
             'how': sorted({h for lines in r['shutdown']['how'].values() for h in lines})}
            for r in runs if 'shutdown' in r]
        summary['errors'] = [r['error'] for r in runs if 'error' in r]
        report['executors'][executor] = summary
    report['load_after'] = os.getloadavg()
    print_ring_table(report)
    print(f'logs in {log_dir}')
    return report


def print_ring_table(report):
    """Print a markdown table of the medians."""
    rates = sorted({k for s in report['executors'].values() for k in s
                    if k.startswith('rate_')}, key=lambda k: int(k[5:-2]))
    print('\n| executor | quiet runs | rt/s | p50 us | p99 us | '
          + ' | '.join(f'{k[5:]} p50/p99 us, worst missed' for k in rates)
          + ' | shutdown exit codes a,b,c |')
    print('|---' * (6 + len(rates)) + '|')
    for name, s in report['executors'].items():
        seq = s['sequential']
        cells = [name, f"{s['quiet_runs']}/{len(s['runs'])}", seq['round_trips_per_s'],
                 seq['p50_us'], seq['p99_us']]
        for key in rates:
            r = s[key]
            cells.append(f"{r['p50_us']}/{r['p99_us']}, {r['worst_missed_periods']}")
        cells.append('; '.join(
            f"{d['signal']}: {d.get('a')},{d.get('b')},{d.get('c')}" for d in s['shutdown']))
        print('| ' + ' | '.join(str(c) for c in cells) + ' |')


def discovery_main(args):
    """Time-to-match of fresh talker/listener pairs, with and without the profile."""
    log_dir = Path(args.log_dir or tempfile.mkdtemp(prefix='ofc-discovery-'))
    times = {'profile': [], 'default': []}
    failures = {'profile': 0, 'default': 0}
    for index in range(args.discovery_pairs):
        for variant in ('profile', 'default'):
            domain_id = DOMAIN_BASE + (2 * index + (variant == 'default')) % DOMAIN_COUNT
            extra = None if variant == 'profile' else {'FASTRTPS_DEFAULT_PROFILES_FILE': None}
            env = ros_environment(domain_id, extra=extra)
            run_dir = log_dir / f'{variant}-{index}'
            with ProcessGroup(run_dir, env=env, wall_limit=30.0, stop_timeout=3.0) as group:
                stagger = args.discovery_stagger[index % len(args.discovery_stagger)]
                roles = ('talker', 'listener') if index % 2 == 0 else ('listener', 'talker')
                procs = [group.start(roles[0], node_command(roles[0], args, 'single'))]
                time.sleep(stagger)
                procs.append(group.start(roles[1], node_command(roles[1], args, 'single')))
                ok = all(p.wait_for_output('MATCH ', timeout=20.0) for p in procs)
                marks = []
                for p in procs:
                    lines = [x for x in p.log_text('stdout').splitlines()
                             if x.startswith('MATCH ')]
                    marks.append(json.loads(lines[0][6:]) if lines else None)
                if not ok or any(m is None or m['matched'] is None for m in marks):
                    failures[variant] += 1
                    continue
                value = max(m['matched'] for m in marks) - max(m['created'] for m in marks)
                times[variant].append(max(0.0, value))
                if 'XMLPARSER' in ''.join(p.log_text('stderr') for p in procs):
                    raise RuntimeError(f'profile did not load: see {run_dir}')
            print(f'pair {index} {variant} {roles[0]} first, second after {stagger} s: '
                  f'{times[variant][-1]:.3f} s', flush=True)
    clean_shared_memory()
    report = {'environment': environment_facts(), 'pairs': args.discovery_pairs,
              'failures': failures, 'seconds': times}
    for variant, values in times.items():
        if values:
            report[variant] = {
                'median_s': round(statistics.median(values), 3),
                'max_s': round(max(values), 3), 'p90_s': round(percentile(values, 0.9), 3),
                'min_s': round(min(values), 3), 'over_1s': sum(1 for v in values if v > 1.0)}
            print(variant, report[variant])
    return report


def probe_main(args):
    """Check how processes blocked in spin_once react to SIGINT and SIGTERM."""
    log_dir = Path(args.log_dir or tempfile.mkdtemp(prefix='ofc-probe-'))
    cases = []
    for executor in ('events', 'single'):
        for call in ('executor', 'rclpy'):
            for timeout in (0.1, 5.0):
                for sig in (signal.SIGINT, signal.SIGTERM):
                    cases.append((executor, call, timeout, sig))
    results = []
    for index, (executor, call, timeout, sig) in enumerate(cases):
        env = ros_environment(DOMAIN_BASE + index % DOMAIN_COUNT)
        command = [sys.executable, str(Path(__file__).resolve()), '--role', 'probe',
                   '--executor', executor, '--probe-call', call,
                   '--spin-once-timeout', str(timeout)]
        run_dir = log_dir / f'{index}'
        with ProcessGroup(run_dir, env=env, wall_limit=30.0, stop_timeout=1.0) as group:
            p = group.start('probe', command)
            p.wait_for_output('SPINNING', timeout=10.0)
            time.sleep(1.0)
            started = time.monotonic()
            p.send_signal(sig)
            outcome = exit_outcome(p, started + SHUTDOWN_BOUND)
            seconds = round(time.monotonic() - started, 3)
            how = [x for x in p.log_text('stdout').splitlines() if x.startswith('EXIT')]
        row = {'executor': executor, 'call': call, 'timeout': timeout, 'signal': sig.name,
               'outcome': outcome, 'seconds': seconds, 'how': how[-1] if how else None}
        results.append(row)
        print(json.dumps(row), flush=True)
    clean_shared_memory()
    return {'environment': environment_facts(), 'probe': results}


def environment_facts():
    """Return machine facts for the report."""
    model = 'unknown'
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                model = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    try:
        from importlib.metadata import version
        rclpy_version = version('ros-jazzy-rclpy')
    except Exception:  # any failure: just unknown
        rclpy_version = 'unknown'
    return {'nproc': os.cpu_count(), 'cpu': model, 'python': sys.version.split()[0],
            'rclpy': rclpy_version, 'date': time.strftime('%Y-%m-%d %H:%M:%S %Z'),
            'loadavg': os.getloadavg()}


def parse_args(argv=None):
    """Parse the command line."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--round-trips', type=int, default=1000,
                        help='sequential round trips per run (default 1000)')
    parser.add_argument('--repeats', type=int, default=3,
                        help='runs per executor; the shutdown signal alternates '
                             'SIGINT/SIGTERM (default 3)')
    parser.add_argument('--executors', nargs='+', choices=EXECUTORS, default=list(EXECUTORS))
    parser.add_argument('--json', metavar='OUT', help='write the full report here')
    parser.add_argument('--rates', nargs='*', type=float, default=list(RATES),
                        help='rate-driven phases in Hz (default 200 500)')
    parser.add_argument('--rate-seconds', type=float, default=1.5,
                        help='duration of each rate-driven phase (default 1.5)')
    parser.add_argument('--max-seconds', type=float, default=3.0,
                        help='time cap of the sequential phase (default 3)')
    parser.add_argument('--warmup', type=int, default=200, help='warm-up round trips')
    parser.add_argument('--spin-once-timeout', type=float, default=0.1,
                        help='timeout_sec of the events_once loop (default 0.1)')
    parser.add_argument('--run-limit', type=float, default=90.0,
                        help='wall-clock limit of each node process in seconds')
    parser.add_argument('--quiet-threshold', type=float, default=0.3,
                        help='runs during which other processes used more CPU cores than '
                             'this are left out of the medians (if any run was quieter)')
    parser.add_argument('--wait-quiet', type=float, default=0.0, metavar='S',
                        help='before each run wait up to S seconds for other processes to '
                             'use less than --quiet-threshold cores (default 0: do not wait)')
    parser.add_argument('--tolerant-shutdown', action='store_true',
                        help='nodes treat an exception raised after their context was shut '
                             'down (e.g. publish during SIGTERM) as a clean stop')
    parser.add_argument('--realtime-priority', type=priority_argument, default=0, metavar='N',
                        help="SCHED_FIFO at N for every node process's threads, as the "
                        "nodes' realtime_priority (default 0: the default scheduler)")
    parser.add_argument('--log-dir', help='where node logs go (default: a temp dir)')
    parser.add_argument('--discovery-pairs', type=int, metavar='N',
                        help='instead: measure time-to-match of N fresh pairs, with and '
                             'without the Fast DDS profile')
    parser.add_argument('--discovery-stagger', nargs='+', type=float, metavar='S',
                        default=[0.0, 0.3, 0.7, 1.5],
                        help='seconds between starting the two processes of a pair, '
                             'cycled over the pairs (default 0 0.3 0.7 1.5)')
    parser.add_argument('--spin-once-probe', action='store_true',
                        help='instead: test SIGINT/SIGTERM while blocked in spin_once')
    parser.add_argument('--role', choices=('a', 'b', 'c', 'talker', 'listener', 'probe'),
                        help=argparse.SUPPRESS)
    parser.add_argument('--executor', choices=EXECUTORS, default='single',
                        help=argparse.SUPPRESS)
    parser.add_argument('--probe-call', choices=('executor', 'rclpy'), default='executor',
                        help=argparse.SUPPRESS)
    return parser.parse_args(argv)


def main(argv=None):
    """Entry point."""
    args = parse_args(argv)
    if args.role:
        return node_main(args)
    if args.discovery_pairs:
        report = discovery_main(args)
    elif args.spin_once_probe:
        report = probe_main(args)
    else:
        report = ring_main(args)
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2) + '\n')
        print(f'wrote {args.json}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
