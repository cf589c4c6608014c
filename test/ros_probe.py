"""A test's ROS probe in a process of its own: records 500 Hz topics without starving.

The browser tests drive Playwright (sync API) in the pytest process; an rclpy probe in a
thread of that process shares its GIL and, on a loaded 2-core machine, fell behind its
500 Hz readers (the console test then failed at a different step each run).  This probe
is a separate process (multiprocessing, spawn) with its own rclpy context: its topics are
polled subscriptions (``free_common.hot_loop``: raw CDR, no executor wake-up per message)
drained by one thread every 10 ms into lists, from a reader history deep enough for
seconds of starvation; the pytest process asks for what it needs over a pipe.

    probe = RosProbe({'cmd': ('/free0/pressure_cmd', 'pressure'), 'rot': ('/free0/rotation', 'joints')})
    probe.count('cmd'); probe.last('rot'); probe.since('cmd', i); probe.param('/free0/controller', 'kp')

Entries are ``(arrival wall time, stamp s, value, published wall time)``; value: the
pressure (Pa) for ``pressure`` topics, the position tuple for ``joints``, the float for
``float64``; published: the writer's DDS source timestamp (when it was published).
"""
from __future__ import annotations

import multiprocessing as mp
import struct
import threading
import time

KINDS = ('pressure', 'joints', 'float64')


def _decoder(kind):
    if kind == 'pressure':
        from free_common.cdr import decode_fluid_pressure

        def dec(raw):
            sec, nsec, p = decode_fluid_pressure(raw)
            return sec + nsec * 1e-9, p
    elif kind == 'joints':
        from free_console.jointstate import decode_joint_state

        def dec(raw):
            t, pos, _ = decode_joint_state(raw)
            return t, tuple(pos)
    else:
        def dec(raw):       # std_msgs/Float64: 4-byte encapsulation header, one double
            return time.time(), struct.unpack_from('<d', raw, 4)[0]
    return dec


def _msg_type(kind):
    if kind == 'pressure':
        from sensor_msgs.msg import FluidPressure
        return FluidPressure
    if kind == 'joints':
        from sensor_msgs.msg import JointState
        return JointState
    from std_msgs.msg import Float64
    return Float64


def _child(conn, topics: dict):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    from free_common.hot_loop import HotLoop
    rclpy.init()
    node = rclpy.create_node('console_test_probe')
    loop = HotLoop(node, 'probe_loop')
    data = {k: [] for k in topics}
    subs = []
    for key, (topic, kind, *rest) in topics.items():
        reliable = not (rest and rest[0] == 'best_effort')
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000 if reliable else 1,
                         reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.VOLATILE)
        subs.append((key, loop.subscription(_msg_type(kind), topic, qos), _decoder(kind)))
    bad = {'n': 0}

    def drain():
        for key, sub, dec in subs:
            out = data[key]
            handle, mtype = sub.handle, sub.msg_type
            while True:
                with handle:
                    got = handle.take_message(mtype, True)
                if got is None:
                    break
                raw, info = got
                try:      # the writer's source timestamp: when the message was published
                    out.append((time.time(), *dec(raw), info['source_timestamp'] * 1e-9))
                except Exception:  # noqa: BLE001 - counted; a test asserts on what arrived
                    bad['n'] += 1
    loop.start_periodic(0.01, drain)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)
    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()

    def param(node_name, name, timeout=20.0):
        from rcl_interfaces.srv import GetParameters
        cli = node.create_client(GetParameters, f'{node_name}/get_parameters')
        try:
            if not cli.wait_for_service(timeout_sec=timeout):
                return ('error', f'service {node_name}/get_parameters not available')
            fut = cli.call_async(GetParameters.Request(names=[name]))
            deadline = time.monotonic() + timeout
            while not fut.done():
                if time.monotonic() > deadline:
                    return ('error', f'{node_name}/get_parameters: no reply after {timeout:g} s')
                time.sleep(0.01)
            v = fut.result().values[0]
            return ('ok', v.double_value if v.type == 3 else None)
        finally:
            node.destroy_client(cli)

    conn.send('ready')
    try:
        while True:
            req = conn.recv()
            op = req[0]
            with loop.lock:        # a consistent view: the drain runs under this lock
                if op == 'count':
                    reply = len(data[req[1]])
                elif op == 'last':
                    reply = data[req[1]][-1] if data[req[1]] else None
                elif op == 'since':
                    reply = data[req[1]][req[2]:]
                elif op == 'bad':
                    reply = bad['n']
                elif op == 'stop':
                    break
                else:
                    reply = None
            if op == 'param':
                reply = param(req[1], req[2])
            conn.send(reply)
    finally:
        stop.set()
        spinner.join(2.0)
        loop.stop()
        node.destroy_node()
        rclpy.try_shutdown()
        conn.send('stopped')


class RosProbe:
    """The pytest side: starts the probe process (its ROS domain: this process's
    environment) and asks it over a pipe."""

    def __init__(self, topics: dict, start_timeout: float = 120.0):
        for key, (_topic, kind, *_r) in topics.items():
            if kind not in KINDS:
                raise ValueError(f'{key}: kind {kind!r} not in {KINDS}')
        ctx = mp.get_context('spawn')
        self._conn, child = ctx.Pipe()
        self._lock = threading.Lock()
        self.proc = ctx.Process(target=_child, args=(child, topics), daemon=True, name='ros_probe')
        self.proc.start()
        if not self._conn.poll(start_timeout):
            self.proc.kill()
            raise AssertionError(f'the probe process did not start within {start_timeout:g} s')
        assert self._conn.recv() == 'ready'

    def _ask(self, *req, timeout: float = 60.0):
        with self._lock:
            self._conn.send(req)
            if not self._conn.poll(timeout):
                raise AssertionError(f'the probe process did not answer {req[0]!r} within {timeout:g} s')
            return self._conn.recv()

    def count(self, key) -> int:
        return self._ask('count', key)

    def last(self, key):
        return self._ask('last', key)

    def since(self, key, index: int) -> list:
        return self._ask('since', key, int(index))

    def bad(self) -> int:
        return self._ask('bad')

    def param(self, node_name: str, name: str):
        status, value = self._ask('param', node_name, name)
        assert status == 'ok', value
        return value

    def close(self):
        try:
            self._ask('stop', timeout=15.0)
        except (AssertionError, OSError, EOFError):
            pass
        self.proc.join(10.0)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(5.0)
