"""System tests: ``./free tune --check-lockstep`` — a gain set checked through the real lockstep
graph (simulator + controller + recorder processes over DDS, experiment machinery, report
from the bag), next to free_control's in-process check (verify_nonlinear).

With the ideal stand-ins (exact IMU, regulator without lag) both run the same loop
(free_control.loop.ControlLoop, same first cycle), so their metrics must agree to about a
sample (the bag's metrics are sampled at the recorded stamps); with the default stand-ins
(bno055, enfield_tr) they legitimately differ.
"""
import json
import math
import subprocess
import sys

import pytest

pytestmark = pytest.mark.system
PSI = 6894.757293168


def _tune(out, *args):
    return subprocess.run([sys.executable, '-m', 'free_bringup.cli', 'tune', '--params', 'thesis_sec6_2_40deg',
                           '--check-lockstep', '--lockstep-out', str(out), '--lockstep-imu-profile', 'ideal',
                           '--lockstep-regulator', 'ideal', *args],
                          capture_output=True, text=True, timeout=240)


def test_lockstep_check_reports_metrics_that_agree_with_the_in_process_check(ros_domain, tmp_path):
    from free_control.pid import PidGains
    from free_control.tuning import verify_nonlinear
    kp, ki, dt, hold, target = 10342.0, 94803.0, 0.002, 2.0, math.radians(30.0)
    out = tmp_path / 'ls'
    proc = _tune(out, '--kp', str(kp), '--ki', str(ki), '--dt', str(dt), '--setpoints-deg', '30', '--hold', str(hold))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert 'check: in-process PASS, lockstep PASS' in proc.stdout
    assert 'lockstep graph (report from the bag)' in proc.stdout and str(out) in proc.stdout

    m = json.loads((out / 'metrics.json').read_text())
    assert m['gains'] == {'kp': kp, 'ki': ki, 'kd': 0.0} and m['clock_mode'] == 'lockstep'
    assert m['topics']['/free0/pressure_cmd']['rate_hz'] == pytest.approx(1 / dt)
    assert len(m['steps']) == 1 and (out / 'plot.png').stat().st_size > 10_000
    ls = m['steps'][0]
    assert ls['target_rad'] == pytest.approx(target) and ls['reached']

    nl = verify_nonlinear('thesis_sec6_2_40deg', PidGains(kp=kp, ki=ki, output_max=10 * PSI), [target],
                          dt=dt, hold_time=hold)
    ip = nl.steps[0]
    assert ip.settling_time is not None and ls['settling_time_1deg_s'] is not None
    assert ls['settling_time_1deg_s'] == pytest.approx(ip.settling_time, abs=3 * dt)
    assert ls['peak_pressure_cmd_pa'] == pytest.approx(ip.max_pressure, rel=0.01)
    assert ls['overshoot_pct'] == pytest.approx(100 * ip.overshoot / target, abs=0.05)


def test_lockstep_check_fails_for_gains_unstable_at_that_period(ros_domain, tmp_path):
    """Fig. 6.17 gains at 2 ms: the sampled loop is stable only below ~1.06 ms (tuning's
    max_stable_period) — both checks must say FAIL and the exit code must be 1."""
    proc = _tune(tmp_path / 'bad', '--kp', '17237', '--ki', '603290', '--dt', '0.002', '--setpoints-deg', '30',
                 '--hold', '1.5')
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert 'check: in-process FAIL, lockstep FAIL' in proc.stdout
    m = json.loads((tmp_path / 'bad' / 'metrics.json').read_text())
    assert not m['steps'][0]['reached'] or m['steps'][0]['overshoot_pct'] > 100.0
