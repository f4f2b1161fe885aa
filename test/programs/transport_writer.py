"""
Publish on ``transport_probe`` at about 200 Hz and report how long each publish call slept.

Run by ``test_transport_faults.py``: a writer of the realtime stream QoS that measures the
sleep inside each publish call as its wall time less the thread's CPU time and run-queue wait
(``/proc/thread-self/schedstat``). It stops once ``STOP_FILE`` exists and prints, as its last
line, JSON with the count published, the longest sleep [s] and the Fast DDS shared-memory
segments it has mapped. Usage: ``python transport_writer.py NAME STOP_FILE``.
"""

import json
import os
import sys
import time

from ofc_nodes.qos import create_publisher, REALTIME_QOS
import rclpy
from std_msgs.msg import String


def sched():
    """Return ``(monotonic, cpu, run-queue wait)`` of this thread, all in ns."""
    with open('/proc/thread-self/schedstat') as stat:
        cpu_ns, wait_ns, _ = stat.read().split()
    return time.monotonic_ns(), int(cpu_ns), int(wait_ns)


def shared_memory_segments():
    """Return the Fast DDS shared-memory segments this process has mapped."""
    with open('/proc/self/maps') as maps:
        return sorted({line[line.index('/dev/shm/'):].split()[0] for line in maps
                       if '/dev/shm/fastrtps_' in line})


def main(name, stop_file):
    rclpy.init()
    node = rclpy.create_node(name)
    publisher = create_publisher(node, String, 'transport_probe', REALTIME_QOS)
    message = String(data=name)
    print('publishing', flush=True)
    count, slept = 0, []
    while not os.path.exists(stop_file):
        before = sched()
        publisher.publish(message)
        after = sched()
        wall, cpu, wait = (b - a for a, b in zip(before, after))
        slept.append((wall - cpu - wait) / 1e9)
        count += 1
        time.sleep(0.005)
    print(json.dumps({'published': count, 'longest_sleep': max(slept),
                      'segments': shared_memory_segments()}), flush=True)
    rclpy.shutdown()


if __name__ == '__main__':
    main(sys.argv[1], sys.argv[2])
