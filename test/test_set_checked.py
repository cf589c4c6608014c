"""``--set node.param=value`` is checked against the node's declared parameters before
anything starts (the command a user types, as a subprocess).

``./free experiment fig6.16 --set controller.kp=nan`` (or ``=abc``, ``=-5``) used to pass
the front end, start the graph and end with the controller dying at start and five lines
of output.  Now: exit code 2, one line naming the parameter, the value and what is
allowed, and nothing started (no run directory, no "-> run dir" line).
"""
from __future__ import annotations

import subprocess
import sys

import pytest

CLI = [sys.executable, '-m', 'free_bringup.cli']

# (--set item, words the one line must hold: parameter, value, the allowed range/type)
BAD = [
    ('controller.kp=nan', ['controller.kp', "'nan'", 'number', '[0, 1e+08]']),
    ('controller.kp=abc', ['controller.kp', "'abc'", 'number', '[0, 1e+08]']),
    ('controller.kp=-5', ['controller.kp', '-5', '[0, 1e+08]']),
    ('controller.kp=.nan', ['controller.kp', 'nan', 'NaN']),
    ('controller.anti_windup=sometimes', ['controller.anti_windup', "'sometimes'", 'conditional']),
    ('controller.rotation_axis=[0,0,z]', ['controller.rotation_axis', "'z'", 'double array']),
    ('simulator.step_rate=0', ['simulator.step_rate', '0', '[1, 20000]']),
    ('simulator.imu_seed=1.5', ['simulator.imu_seed', '1.5', 'integer']),
    ('simulator.start_paused=3', ['simulator.start_paused', '3', 'true or false']),
    ('controller.use_sim_time=yes please', ['controller.use_sim_time', "'yes please'", 'true or false']),
    ('controller.kpp=3', ['kpp', 'did you mean controller.kp']),
]


def _check(r, words, out):
    lines = [ln for ln in r.stderr.splitlines() if not ln.startswith('[free]')]
    assert r.returncode == 2, r.stdout + r.stderr
    assert len(lines) == 1, r.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert 'Traceback' not in r.stderr
    assert not out.exists(), 'a run directory was made: something started'
    assert '->' not in r.stdout and 'graph running' not in r.stdout, r.stdout


@pytest.mark.parametrize('item,words', BAD, ids=[b[0] for b in BAD])
def test_experiment_refuses_a_bad_set_before_anything_starts(tmp_path, item, words):
    out = tmp_path / 'run'
    r = subprocess.run(CLI + ['experiment', 'fig6.16', '--no-report', '--out', str(out), '--set', item],
                       capture_output=True, text=True, timeout=120)
    _check(r, words, out)


@pytest.mark.parametrize('item,words', BAD[:3] + BAD[6:7], ids=[b[0] for b in BAD[:3] + BAD[6:7]])
def test_launch_refuses_a_bad_set_before_anything_starts(tmp_path, item, words):
    out = tmp_path / 'run'
    r = subprocess.run(CLI + ['launch', 'sim', '--out', str(out), '--set', item],
                       capture_output=True, text=True, timeout=120)
    _check(r, words, out)


def test_open_loop_sweep_checks_the_pressure_schedule(tmp_path):
    out = tmp_path / 'run'
    r = subprocess.run(CLI + ['experiment', 'sweep', '--no-report', '--out', str(out),
                              '--set', 'pressure_schedule.rate=-1'], capture_output=True, text=True, timeout=120)
    _check(r, ['pressure_schedule.rate', '-1', '[1, 10000]'], out)
