"""``./free play`` into a live rig does not replay command topics onto the drivers.

Real processes, real DDS: the rig graph with its stand-ins (simulated DAQ backend, whose AO
writes are logged) and a foreign subscriber of ``pressure_cmd`` (another lab's valve node).
Command topics are refused by default while a driver is on the graph, the player says which,
and ``--allow-commands`` replays them.
"""
from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np
import pytest
from free_analysis.bag import synth as sb

sys.path.insert(0, os.path.dirname(__file__))
from test_lifetime import FrontEnd, graph_pids, rig_simulated, volts_rows  # noqa: E402

pytestmark = pytest.mark.system
CLI = [sys.executable, '-m', 'free_bringup.cli']
PSI = 6894.757


def _cmd_bag(path, n=150, rate=100.0, psi=5.0):
    t = 1.0 + np.arange(n) / rate
    sb.write_series_bag(path, pressure_cmd=(t, np.full(n, psi * PSI)), rotation=(t, np.zeros(n)))


# With a driver on the graph: the player's discovery before the first message ends when it
# finds the driver; a generous bound, since how long discovery takes depends on the load.
FIND_DRIVER = ('--discovery', '60')


def _play(bag, *extra, timeout=120):
    return subprocess.run(CLI + ['play', str(bag), '--no-keyboard', '--delay', '0.2', *extra],
                          capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL)


def test_play_refuses_commands_into_the_rig_unless_allowed(ros_domain, tmp_path):
    bag = tmp_path / 'bag'
    _cmd_bag(bag)
    out = tmp_path / 'run'
    vlog = tmp_path / 'volts.log'
    fe = FrontEnd(['launch', 'rig', '--config', rig_simulated(), '--no-record', '--out', str(out),
                   '--set', f'regulator.sim_volts_log={vlog}'])
    try:
        fe.wait_for(lambda: 'graph running' in fe.text(), 120.0, 'the rig graph running')
        r = _play(bag, *FIND_DRIVER)
        assert r.returncode == 0, r.stderr
        assert 'not replaying command topics /free0/pressure_cmd' in r.stderr, r.stderr
        assert '/regulator' in r.stderr and '--allow-commands' in r.stderr and 'Traceback' not in r.stderr
        # the driver was found before the first message: the other topics were all played (150
        # rotation samples), not one command (checked on the AO below too)
        assert 'published 150 messages' in r.stderr and 'held' not in r.stderr, r.stderr
        time.sleep(0.5)
        assert not any(v > 0.1 for _, c, v, e in volts_rows(vlog) if e == 'write'), 'a replayed command reached the AO'
        r = _play(bag, '--allow-commands', '--wait-subscribers', '10')
        assert r.returncode == 0 and 'not replaying' not in r.stderr, r.stderr
        # --allow-commands: every command message is published (150 + 150).  Whether the AO then
        # shows it depends on the rig's own controller, which commands 0 Pa at 500 Hz on the
        # same topic and wins the regulator's 100 Hz loop most of the time (not asserted).
        assert 'published 300 messages' in r.stderr, r.stderr
    finally:
        fe.kill()
    assert not graph_pids(str(out))


def test_play_refuses_commands_with_a_foreign_subscriber(rclpy_context, tmp_path):
    """Not a bench node: another tool subscribing to pressure_cmd counts as a driver."""
    from rclpy.node import Node
    from sensor_msgs.msg import FluidPressure
    bag = tmp_path / 'bag'
    _cmd_bag(bag, n=50)
    r = _play(bag)             # no driver on the graph: not refused; with no reader at all the commands are held
    assert r.returncode == 0 and 'not replaying' not in r.stderr, r.stderr
    assert 'published 50 messages' in r.stderr and '50 command messages held (no reader' in r.stderr, r.stderr
    import threading

    from rclpy.executors import SingleThreadedExecutor
    node = Node('lab_valve', namespace='/free0', context=rclpy_context)
    got = []
    node.create_subscription(FluidPressure, 'pressure_cmd', got.append, 10)
    ex = SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(node)
    done = threading.Event()
    spin = threading.Thread(target=lambda: [ex.spin_once(timeout_sec=0.05) for _ in iter(done.is_set, True)],
                            daemon=True)
    spin.start()
    try:
        r = _play(bag, *FIND_DRIVER)
    finally:
        done.set()
        spin.join(5)
        node.destroy_node()
    assert r.returncode == 0, r.stderr
    assert 'not replaying command topics /free0/pressure_cmd' in r.stderr, r.stderr
    assert '/free0/lab_valve (subscribes to /free0/pressure_cmd)' in r.stderr, r.stderr
    # found before the first message: the 50 rotation samples played, no command held or sent
    assert 'published 50 messages' in r.stderr and 'held' not in r.stderr, r.stderr
    assert got == [], f'{len(got)} command(s) reached /free0/lab_valve'
