"""``use_sim_time`` cannot change while a bench node runs: the real parameter service refuses it.

On a wall-clock graph, ``ros2 param set /free0/controller use_sim_time true`` used to be
accepted: the controller's clock then read 0 (nobody publishes ``/clock``) and it
commanded 0 Pa while reporting RUN, with nothing in its log.  Here the nodes run as real
processes (``./free run``, the way ``ros2 run`` starts them) and a client in this process
calls their ``set_parameters`` / ``set_parameters_atomically`` services over DDS.
"""
from __future__ import annotations

import subprocess
import sys
import time

import pytest

pytestmark = pytest.mark.system
CLI = [sys.executable, '-m', 'free_bringup.cli']
T_SVC = 60.0   # s: discovery and a node's start-up on a loaded machine (a bound, not a measurement)


def _start(pkg, exe, ns, *params):
    args = CLI + ['run', pkg, exe, '--ros-args', '-r', f'__ns:={ns}']
    for p in params:
        args += ['-p', p]
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _stop(p):
    p.terminate()
    try:
        return p.communicate(timeout=30)[0]
    except subprocess.TimeoutExpired:
        p.kill()
        return p.communicate()[0]


def _wait(future):
    deadline = time.monotonic() + T_SVC
    while not future.done():
        assert time.monotonic() < deadline, 'parameter service did not answer'
        time.sleep(0.01)
    return future.result()


@pytest.mark.timeout(240)
def test_use_sim_time_is_refused_with_a_reason_on_running_nodes(rclpy_context):
    import threading

    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    # a wall-clock controller (the rig / realtime case) and a lockstep simulator (sim time)
    procs = {'/free0/controller': (_start('free_control', 'controller', '/free0', 'use_sim_time:=false'), False),
             '/free0/simulator': (_start('free_sim', 'simulator', '/free0', 'use_sim_time:=true',
                                         'clock_mode:=lockstep', 'start_paused:=true'), True)}
    client_node = Node('sim_time_probe', context=rclpy_context)
    ex = SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(client_node)
    stop = threading.Event()
    spinner = threading.Thread(target=lambda: [ex.spin_once(timeout_sec=0.05) for _ in iter(stop.is_set, True)],
                               daemon=True)
    spinner.start()
    outputs = {}
    try:
        for fq, (proc, start) in procs.items():
            c = AsyncParameterClient(client_node, fq)
            assert c.wait_for_services(timeout_sec=T_SVC), f'{fq}: parameter services not discovered'
            res = _wait(c.set_parameters([Parameter('use_sim_time', value=not start)])).results[0]
            assert not res.successful, f'{fq}: use_sim_time={not start} accepted'
            assert 'use_sim_time' in res.reason and 'restart' in res.reason, res.reason
            got = _wait(c.get_parameters(['use_sim_time'])).values[0].bool_value
            assert got is start, f'{fq}: use_sim_time reads {got} after the refused set'
            # an atomic batch with a live parameter is refused as a whole
            live = 'kp' if fq.endswith('controller') else 'command_timeout'
            before = _wait(c.get_parameters([live])).values[0].double_value
            res = _wait(c.set_parameters_atomically([Parameter(live, value=before + 1.0),
                                                     Parameter('use_sim_time', value=not start)])).result
            assert not res.successful and 'use_sim_time' in res.reason
            assert _wait(c.get_parameters([live])).values[0].double_value == before
            # setting the value it runs with changes nothing and is fine
            res = _wait(c.set_parameters([Parameter('use_sim_time', value=start)])).results[0]
            assert res.successful, res.reason
            assert proc.poll() is None, f'{fq} exited'
    finally:
        stop.set()
        spinner.join(5)
        client_node.destroy_node()
        for fq, (proc, _) in procs.items():
            outputs[fq] = _stop(proc)
    for fq, out in outputs.items():
        assert 'refused use_sim_time' in out, f'{fq} log says nothing:\n{out}'
        assert 'Traceback' not in out, out
