#!/usr/bin/env python3
"""Publisher for bench_recorder.py: numbered sensor_msgs/FluidPressure messages, raw CDR.

    blaster.py TOPICS RATE_PER_TOPIC SECONDS [--depth N] [--wait-subs K]

Publishes on ``/bench/t<i>`` (i < TOPICS), one message per topic every 1/RATE s (paced on
the monotonic clock, catching up after a stall), ``fluid_pressure`` = sequence number,
``header.stamp`` = wall time of publishing.  Waits until every topic has ``--wait-subs``
subscribers first.  Prints one JSON line: messages sent per topic, duration, CPU.
"""
import argparse
import json
import sys
import time

import rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import FluidPressure

from free_common.cdr import encode_fluid_pressure


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('topics', type=int)
    ap.add_argument('rate', type=float)
    ap.add_argument('seconds', type=float)
    ap.add_argument('--depth', type=int, default=1000, help='writer history (BENCH_QOS: 1000)')
    ap.add_argument('--wait-subs', type=int, default=1)
    a = ap.parse_args()
    rclpy.init()
    node = Node('blaster')
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=a.depth, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    pubs = [node.create_publisher(FluidPressure, f'/bench/t{i}', qos) for i in range(a.topics)]
    deadline = time.monotonic() + 60.0
    while any(p.get_subscription_count() < a.wait_subs for p in pubs):
        if time.monotonic() > deadline:
            print(json.dumps({'error': 'subscribers did not appear'}), flush=True)
            return 1
        rclpy.spin_once(node, timeout_sec=0.05)
    time.sleep(1.0)   # let every reader match every writer (discovery is asynchronous)
    period = 1.0 / a.rate
    n = int(round(a.seconds * a.rate))
    frame = b'blast'
    print(json.dumps({'start': time.time()}), flush=True)
    c0 = time.process_time()
    t0 = time.monotonic()
    for k in range(n):
        target = t0 + k * period
        while True:
            now = time.monotonic()
            if now >= target:
                break
            time.sleep(min(target - now, 0.001))
        sec, nsec = divmod(time.time_ns(), 1_000_000_000)
        data = encode_fluid_pressure(sec, nsec, frame, float(k))
        for p in pubs:
            p.publish(data)
    dt = time.monotonic() - t0
    cpu = time.process_time() - c0
    print(json.dumps({'per_topic': n, 'topics': a.topics, 'sent': n * a.topics, 'seconds': dt,
                      'rate': n * a.topics / dt, 'cpu_percent': 100.0 * cpu / dt}), flush=True)
    time.sleep(0.5)   # keep the writers alive while the last samples are acknowledged
    for p in pubs:
        p.wait_for_all_acked(rclpy.duration.Duration(seconds=10.0))
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
