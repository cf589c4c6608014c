"""Disk full mid-run (issue 9), over real node processes and real DDS.

The recorder writes its bag on a small tmpfs; once it records, the test fills that file
system to the last byte.  The recorder must not die with an ENOSPC traceback: it stops
writing, exits with one line ``disk full at <bag>, bag kept up to t = <s> ..., run
`./free recover <bag>```, the launcher front end shows that line with the recorder's
death, and ``./free recover`` (after space is freed) gives a bag rosbags reads, holding
the data up to that time.  Needs root and mount(8) (skipped only where those are missing).
"""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time

import pytest

from free_bringup.graph.launcher import GraphRunner, load_config, run_until_stopped
from free_bringup.graph.sim import sim_graph

pytestmark = pytest.mark.system
CLI = [sys.executable, '-m', 'free_bringup.cli']


def realtime_sim_cfg(rate: float, **sections) -> dict:
    cfg = load_config(None, 'sim')
    cfg['clock_mode'] = 'realtime'
    cfg['record'] = True
    cfg['simulator'].update(step_rate=rate, imu_rate=rate)
    cfg['controller'].update(rate=rate)
    for k, v in sections.items():
        cfg.setdefault(k, {}).update(v)
    return cfg


def wait_for(cond, timeout: float, what: str):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f'timed out after {timeout:g} s waiting for {what}')


def test_disk_full_mid_run_recorder_says_one_line_and_the_bag_is_recoverable(ros_domain, tmp_path, tmpfs,
                                                                           fill_disk, capsys):
    fs = tmpfs(2048)
    bag = fs / 'bag'
    cfg = realtime_sim_cfg(200.0, recorder={'bag_path': str(bag), 'min_free_mb': 1.0, 'flush_period': 0.2})
    runner = GraphRunner(sim_graph(cfg), tmp_path / 'logs')
    # a recorder that never notices would leave run_until_stopped waiting: end it by SIGINT
    guard = threading.Timer(180.0, lambda: os.kill(os.getpid(), signal.SIGINT))
    runner.start()
    try:
        mcap = lambda: next(bag.glob('*.mcap'), None)  # noqa: E731
        wait_for(lambda: mcap() is not None and mcap().stat().st_size > 20_000, 120.0,
                 'the recorder writing its bag (> 20 kB)')
        filler = fill_disk(fs)
        guard.start()
        rc = run_until_stopped(runner, failure_grace=0.0)
    finally:
        guard.cancel()
        runner.stop()
    err = capsys.readouterr().err
    assert rc == 1, err
    assert 'node /recorder (free_recording/recorder) died: exit code 4' in err, err
    m = re.search(r'disk full at (\S+), bag kept up to t = ([0-9.]+) s .*run `\./free recover (\S+)`', err)
    assert m, err
    assert m.group(1) == str(bag) and m.group(3) == str(bag), err
    kept = float(m.group(2))
    assert kept > 0.0, err
    log = (tmp_path / 'logs' / 'recorder.log').read_text()
    assert 'Traceback' not in log and 'ENOSPC' not in log, log[-3000:]
    # the last line of the recorder's log is the one line (never cut off by the launcher's tail)
    assert 'disk full at' in log.strip().splitlines()[-1], log[-2000:]
    assert not (bag / 'metadata.yaml').exists()
    # free the space: recover makes a bag rosbags reads, with the data up to the time said
    filler.unlink()
    r = subprocess.run(CLI + ['recover', str(bag)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and 'Traceback' not in r.stderr, r.stdout + r.stderr
    from rosbags.highlevel import AnyReader
    with AnyReader([bag]) as rd:
        times = [t for _, t, _ in rd.messages()]
    assert times
    assert (max(times) - min(times)) * 1e-9 >= kept - 0.01, (kept, (max(times) - min(times)) * 1e-9)


def test_disk_full_mid_experiment_the_experiment_says_the_recorders_line(ros_domain, tmp_path, tmpfs, fill_disk):
    """``./free experiment``: the disk fills up while the run records -- the experiment fails
    with the recorder's one line in its message (not cut off by the log tail)."""
    fs = tmpfs(96 * 1024)          # passes the pre-flight (recorder min_free_mb 50, estimated bag size)
    out = fs / 'run'
    proc = subprocess.Popen(CLI + ['experiment', 'fig6.16', '--out', str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        mcap = lambda: next((out / 'bag').glob('*.mcap'), None)  # noqa: E731
        wait_for(lambda: (mcap() is not None and mcap().stat().st_size > 20_000) or proc.poll() is not None,
                 180.0, 'the experiment recording its bag')
        assert proc.poll() is None, 'the experiment ended before the disk could be filled'
        fill_disk(fs)
        stdout, stderr = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            proc.communicate(timeout=60)
    assert proc.returncode == 1, stdout + stderr
    assert 'Traceback' not in stderr, stderr
    bag = out / 'bag'
    assert re.search(rf'disk full at {re.escape(str(bag))}, bag kept up to t = [0-9.]+ s .*'
                     rf'run `\./free recover {re.escape(str(bag))}`', stderr), stderr
