#!/usr/bin/env python3
"""
The user's recorded job with its recorder changed, side by side with the recorder as shipped.

Issue 19 asks what sets the gap between ``ofc-loop --scenario paper-2`` and a bare rclpy ring;
the recorder's share was the open question: its own CPU, or what the loop's writers do for
one more reader. This runs ``ofc-loop`` (``loop_bench.run_ofc_loop``: the plant's steps/s over
the scenario's whole run, recorder and all) with one of these recorders, interleaved, the
order turning each repeat:

- ``shipped``: ofc-loop as it is;
- ``batches``: the recorder takes what waits once every 5 ms, however much, instead of again
  as soon as something was taken (fewer wake-ups of its Python, the same deliveries);
- ``nice``: ofc-loop's own process (the recorder and its middleware's threads) at nice 10,
  its node processes at 0 (it gives way to the nodes when they compete for a core). Setting
  them back to 0 needs CAP_SYS_NICE (root here): without it the variant stops at once.

The variants are applied here, in the ofc-loop process this script starts as its own
``--as-ofc-loop VARIANT``: ofc-loop's code is not changed. That process prints its own CPU
time and context switches when it exits: the recorder's, with ofc-loop's start-up, comparison
and plots (its nodes are other processes).
From the repository root::

    timeout 1500 .venv/bin/python bench/recorder_variants.py --repeats 5
"""

import argparse
import atexit
import os
from pathlib import Path
import resource
import runpy
import statistics
import subprocess
import sys
import time

VARIANTS = ('shipped', 'batches', 'nice')
BATCH_PERIOD = 0.005  # [s], the recorder's idle sleep as shipped
NICE = 10


def batched_poll(poll_once, period):
    """
    Return a ``Recorder.poll`` that takes a batch every ``period``, however much waits.

    ``poll_once`` is the recorder's own ``poll``: with an idle time of 0 it takes and writes
    what waits, and never sleeps.
    """

    def poll(self, idle):
        poll_once(self, 0.0)
        if idle > 0.0:
            now = time.monotonic()
            due = getattr(self, '_bench_due', now) + period
            self._bench_due = due if due > now else now + period
            time.sleep(self._bench_due - now)

    return poll


def niced_process():
    """Lower this process to nice ``NICE``; the processes it starts go back to nice 0."""
    soft, _ = resource.getrlimit(resource.RLIMIT_NICE)
    if os.geteuid() != 0 and soft < 20:
        # A child may not go back to nice 0 without CAP_SYS_NICE or RLIMIT_NICE 20.
        sys.exit('recorder_variants: the nice variant needs root (or RLIMIT_NICE 20)')
    os.nice(NICE)
    start = subprocess.Popen.__init__

    def init(self, *args, **kwargs):
        inner = kwargs.get('preexec_fn')

        def preexec():
            os.setpriority(os.PRIO_PROCESS, 0, 0)
            if inner is not None:
                inner()

        kwargs['preexec_fn'] = preexec
        start(self, *args, **kwargs)

    subprocess.Popen.__init__ = init


def report_own_usage(variant):
    """Print this process's CPU time and context switches (not its nodes', other processes)."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    print(f"{variant}: ofc-loop's own process (the recorder and its middleware's threads): "
          f'CPU {usage.ru_utime:.2f} s user, {usage.ru_stime:.2f} s system, '
          f'{usage.ru_nvcsw} voluntary and {usage.ru_nivcsw} involuntary context switches',
          file=sys.stderr, flush=True)


def run_as_ofc_loop(variant, arguments):
    """Apply ``variant`` in this process, then run ofc-loop with ``arguments``."""
    atexit.register(report_own_usage, variant)
    if variant == 'batches':
        from ofc_nodes.tools.recorder import Recorder
        Recorder.poll = batched_poll(Recorder.poll, BATCH_PERIOD)
    elif variant == 'nice':
        niced_process()
    sys.argv = ['ofc-loop', *arguments]
    runpy.run_module('ofc_nodes.tools.loop', run_name='__main__')


def main(argv=None):
    """Run the variants interleaved; print each run and the medians."""
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ['--as-ofc-loop']:
        return run_as_ofc_loop(argv[1], argv[2:])
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--repeats', type=int, default=5)
    parser.add_argument('--scenario', default='paper-2')
    parser.add_argument('--variants', nargs='+', choices=VARIANTS, default=list(VARIANTS))
    args = parser.parse_args(argv)
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from loop_bench import run_ofc_loop
    from machine_info import machine
    runs = {variant: [] for variant in args.variants}
    for repeat in range(args.repeats):
        turn = repeat % len(args.variants)
        for variant in args.variants[turn:] + args.variants[:turn]:
            result = run_ofc_loop(args.scenario, 900 + repeat,
                                  launcher=(str(Path(__file__).resolve()), '--as-ofc-loop',
                                            variant))
            runs[variant].append(result)
            print(f'repeat {repeat} {variant}: steps/s {result["steps_per_s"]:.0f}, whole run '
                  f'{result["whole_steps_per_s"]:.0f}, CPU {result["cpu_s"]:.1f} s, load '
                  f'{result["load_before"]:.1f}-{result["load_after"]:.1f}', flush=True)
    for line in machine():
        print(f'- {line}')
    shipped = statistics.median(r['steps_per_s'] for r in runs[args.variants[0]])
    for variant, results in runs.items():
        pace = [r['steps_per_s'] for r in results]
        print(f'{variant}: median {statistics.median(pace):.0f} steps/s (runs {min(pace):.0f}-'
              f'{max(pace):.0f}), {statistics.median(pace) / shipped:.2f} of '
              f'{args.variants[0]}; CPU median '
              f'{statistics.median(r["cpu_s"] for r in results):.1f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
