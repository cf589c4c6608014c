"""A host on the far side of a network-namespace link, for test_two_hosts.py.

``operator``: the operator host — publishes /operator/heartbeat (like the console; and like
its readers, best-effort subscriptions to the rig's streams), sends
``rotation_setpoint`` on ``sp <rad>`` (stdin), answers ``status`` with one JSON line (messages
received per topic, the last reference, the controller's diagnostics).
``listen SECONDS``: an outsider — counts the bench topics it discovers and the messages it
gets on /free0/rotation in that time, prints one JSON line.

The network reach comes from the environment (ROS_AUTOMATIC_DISCOVERY_RANGE,
ROS_STATIC_PEERS, ROS_DOMAIN_ID), set by the test.
"""
import json
import sys
import threading
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Header

from free_common import contract
from free_common.qos import BENCH_QOS, DIAG_QOS, HEARTBEAT_QOS, LIVE_QOS


def _say(obj):
    sys.stdout.write(json.dumps(obj) + '\n')
    sys.stdout.flush()


def operator():
    node = rclpy.create_node('operator_peer')
    lock = threading.Lock()
    st = {'rotation': 0, 'reference': None, 'controller': {}, 'heartbeats': 0}
    hb = node.create_publisher(Header, contract.OPERATOR_HEARTBEAT, HEARTBEAT_QOS)
    sp = node.create_publisher(Float64, '/free0/rotation_setpoint', BENCH_QOS)

    def beat():
        h = Header(frame_id='operator')
        h.stamp.sec, h.stamp.nanosec = divmod(time.time_ns(), 1_000_000_000)
        hb.publish(h)
        st['heartbeats'] += 1

    def on_rot(_m):
        with lock:
            st['rotation'] += 1

    def on_ref(m):
        with lock:
            st['reference'] = float(m.position[0]) if m.position else None

    def on_diag(m):
        for s in m.status:
            if s.name.startswith('/free0/controller:'):
                with lock:
                    st['controller'] = {kv.key: kv.value for kv in s.values}

    node.create_timer(contract.OPERATOR_HEARTBEAT_PERIOD, beat)
    # best-effort, like the console's readers: what the link loses is not resent by the rig
    node.create_subscription(JointState, '/free0/rotation', on_rot, LIVE_QOS)
    node.create_subscription(JointState, '/free0/reference', on_ref, LIVE_QOS)
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, DIAG_QOS)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    threading.Thread(target=ex.spin, daemon=True).start()
    _say({'ready': True})
    for line in sys.stdin:
        cmd = line.split()
        if not cmd:
            continue
        if cmd[0] == 'sp':
            sp.publish(Float64(data=float(cmd[1])))
            _say({'sent': float(cmd[1])})
        elif cmd[0] == 'status':
            with lock:
                _say(dict(st, t=time.time()))
        elif cmd[0] == 'quit':
            break
    ex.shutdown()


def listen(seconds: float):
    node = rclpy.create_node('outsider')
    got = [0]
    node.create_subscription(JointState, '/free0/rotation', lambda _m: got.__setitem__(0, got[0] + 1), BENCH_QOS)
    end = time.monotonic() + seconds
    topics = set()
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.1)
        # topics someone else publishes (this node's own subscription is not a find)
        topics |= {n for n, _ in node.get_topic_names_and_types()
                   if n.startswith('/free0') and node.count_publishers(n)}
    _say({'topics': sorted(topics), 'rotation': got[0]})


if __name__ == '__main__':
    rclpy.init()
    try:
        if sys.argv[1] == 'operator':
            operator()
        else:
            listen(float(sys.argv[2]))
    finally:
        rclpy.try_shutdown()
