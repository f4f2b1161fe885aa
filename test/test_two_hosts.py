"""
Robot and controller on two hosts: two network namespaces joined by a veth pair.

The plant simulator runs in one namespace (the robot), the observer, controller and reference
in the other (the off-board computer), with ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` and UDP
only (shared memory would bypass the link). The link is a private /30 that exists only inside
the two namespaces, so no traffic leaves them. Needs root (CI runs as root).
"""

import json
import os
from pathlib import Path
import subprocess
import sys
import time

from ofc_nodes.tools.processes import allocate_domain_id, ProcessGroup, ros_environment
from ofc_robot.resources import resolve_config
import pytest

REPO = Path(__file__).resolve().parents[1]
PAPER_1 = str(resolve_config('paper_1'))
RATE = 100.0
CUT_AT_POSES = 600  # poses tracked (from the first nonzero torque) before the cut, 6 s
CUT_SECONDS = 2.0
SETTLED_POSES = 600  # poses after the link is back, over which tracking must resume
PROBE_SECONDS = 120.0  # the probe's own limit: it stops once it has seen all those poses


def ip(*args):
    """Run ``ip ARGS``; raise with its message if it fails."""
    result = subprocess.run(['ip', *args], capture_output=True, text=True, timeout=30)
    if result.returncode:
        raise RuntimeError(f'ip {" ".join(args)}: {result.stderr.strip()}')


def netns_available():
    if os.geteuid() != 0:
        return 'not root: ip netns needs CAP_SYS_ADMIN'
    probe = f'ofcprobe{os.getpid()}'
    try:
        ip('netns', 'add', probe)
        ip('netns', 'del', probe)
    except (RuntimeError, OSError) as error:
        return str(error)
    return None


class TwoHosts:
    """Two namespaces joined by a veth pair, torn down by :meth:`remove`."""

    def __init__(self, tag, subnet_byte):
        self.robot, self.computer = f'ofc{tag}robot', f'ofc{tag}pc'
        self.robot_link, self.computer_link = f'ofc{tag}r', f'ofc{tag}c'
        self.robot_address = f'10.213.{subnet_byte}.1'
        self.made = []

    def create(self):
        for name in (self.robot, self.computer):
            ip('netns', 'add', name)
            self.made.append(name)
        # Made inside the robot's namespace with its peer in the computer's: the pair never
        # exists in the host's namespace.
        ip('-n', self.robot, 'link', 'add', self.robot_link, 'type', 'veth', 'peer', 'name',
           self.computer_link, 'netns', self.computer)
        for name, link, host in ((self.robot, self.robot_link, 1),
                                 (self.computer, self.computer_link, 2)):
            address = self.robot_address.rsplit('.', 1)[0] + f'.{host}'
            ip('-n', name, 'addr', 'add', f'{address}/30', 'dev', link)
            ip('-n', name, 'link', 'set', 'lo', 'up')
            ip('-n', name, 'link', 'set', link, 'up')
            # DDS discovery is multicast: route it onto the link, inside the namespace.
            ip('-n', name, 'route', 'add', '224.0.0.0/4', 'dev', link)

    def set_link(self, up):
        ip('-n', self.robot, 'link', 'set', self.robot_link, 'up' if up else 'down')

    def remove(self):
        # Deleting a namespace deletes the veth end in it, and so the pair.
        for name in reversed(self.made):
            ip('netns', 'del', name)
        self.made = []


def node(name, netns, *overrides):
    command = ['ip', 'netns', 'exec', netns, 'timeout', '300', sys.executable, '-m',
               f'ofc_nodes.{name}', '--ros-args', '--params-file', PAPER_1, '-p',
               'clock_mode:=realtime', '-p', f'rate_hz:={RATE}']
    for override in overrides:
        command += ['-p', override]
    return command


def wait_for(condition, timeout, what):
    """Wait, with a bound, for a condition on the processes' output; fail naming it."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return
        time.sleep(0.05)
    raise AssertionError(f'timed out waiting for {what}')


def test_robot_and_controller_on_two_hosts_converge_and_recover_from_a_link_cut(
        tmp_path, request):
    reason = netns_available()
    if reason is not None and os.geteuid() != 0:
        pytest.skip(reason)
    assert reason is None, f'ip netns does not work as root: {reason}'
    domain_id = allocate_domain_id(request.node.nodeid)
    hosts = TwoHosts(f'{os.getpid() % 10000}', domain_id)
    env = ros_environment(domain_id, discovery='SUBNET',
                          extra={'PYTHONPATH': str(REPO), 'FASTDDS_BUILTIN_TRANSPORTS': 'UDPv4'})
    out = tmp_path / 'probe.json'
    try:
        hosts.create()
        with ProcessGroup(tmp_path / 'logs', env=env, wall_limit=300) as group:
            plant = group.start('plant', node('plant_simulator', hosts.robot))
            for name in ('observer', 'controller', 'reference'):
                group.start(name, node(name, hosts.computer))
            probe = group.start('probe', [
                'ip', 'netns', 'exec', hosts.computer, 'timeout', '300', sys.executable,
                str(REPO / 'test' / 'netns_probe.py'), str(out), str(PROBE_SECONDS),
                str(CUT_AT_POSES + SETTLED_POSES)])
            wait_for(lambda: f'probe poses {CUT_AT_POSES}' in probe.log_text('stdout'), 120,
                     f'{CUT_AT_POSES} poses tracked before the cut')
            cut_ns = time.time_ns()
            hosts.set_link(False)
            time.sleep(CUT_SECONDS)
            hosts.set_link(True)
            up_ns = time.time_ns()
            wait_for(lambda: 'probe done' in probe.log_text('stdout'), PROBE_SECONDS + 30,
                     'the probe to record the poses after the link is back')
            plant.stop()
            plant_log = plant.log_text()
            logs = {p.name: p.log_text() for p in group}
    finally:
        hosts.remove()
    seen = json.loads(out.read_text())
    errors = seen['errors']
    before = [e for s, e in errors if s < cut_ns]
    after = [(s, e) for s, e in errors if s > up_ns]
    # Converges before the cut: the error of the first second of tracking falls by half.
    first_second = [e for _, e in errors[:int(RATE)]]
    assert len(before) >= CUT_AT_POSES, logs['probe']
    assert before[-1] < 0.5 * max(first_second), (before[-1], max(first_second))
    # During the cut the controller's watchdog sends zero torque, stamped within the cut...
    torques = seen['torques']
    zeros_in_cut = [t for t in torques if cut_ns < t[1] < up_ns and t[2] == t[3] == 0.0]
    assert zeros_in_cut, 'no zero torque from the controller during the cut'
    # ...and the robot's command watchdog applies zero when no command comes.
    assert 'no effort command for' in plant_log, plant_log[-2000:]
    # Tracking resumes: non-zero torques computed from poses taken after the link came back,
    # and the error falls again to below what it was when the link came back.
    assert any(t[0] > up_ns and (t[2], t[3]) != (0.0, 0.0) for t in torques)
    assert len(after) > SETTLED_POSES / 2, 'too few poses after the link came back'
    # The robot stood while the reference moved on: the error grew, then falls again (the
    # library's run is at 0.007 m 6 s after the link is back; 0.1 leaves room for a loaded
    # machine's lost periods).
    assert after[0][1] > 5 * after[-1][1], (after[0], after[-1])
    assert after[-1][1] < 0.1, after[-1]
    resumed = min(t[1] for t in torques if t[0] > up_ns and (t[2], t[3]) != (0.0, 0.0))
    timing = next(line for line in plant_log.split('\n') if 'realtime timing' in line)
    dropped = [line for line in plant_log.split('\n') if 'dropped' in line]
    print(f'error {before[-1]:.3f} m at the cut, {after[0][1]:.3f} m when the link came back, '
          f'{after[-1][1]:.4f} m {len(after) / RATE:.1f} s later; first torque '
          f'{(resumed - up_ns) / 1e6:.0f} ms after the link came back; {timing}; '
          f'stale torques dropped: {dropped}')
