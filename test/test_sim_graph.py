"""System tests: simulator + controller + recorder as separate processes over real DDS."""
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))
from bagread import metadata, read_series  # noqa: E402

from free_bringup.experiment.config import build_config  # noqa: E402
from free_bringup.experiment.runner import run_experiment  # noqa: E402
from free_bringup.experiment.schedules import Experiment, step_sequence  # noqa: E402

pytestmark = pytest.mark.system
PSI = 6894.757293168
NS = '/free0'


class _Args:
    """Stand-in for the CLI's argparse namespace (same fields as experiment.runner.main)."""

    def __init__(self, clock='lockstep', **kw):
        self.clock = clock
        self.graph = 'sim'
        self.config = None
        self.rate = kw.get('rate')
        self.imu_profile = kw.get('imu_profile')
        self.regulator = kw.get('regulator')
        self.set = kw.get('set', [])


def _short_experiment(setpoints_deg=(30.0, 60.0), hold=1.5) -> Experiment:
    sp = [math.radians(x) for x in setpoints_deg]
    return Experiment(name='short', description='test steps', kind='steps', params_set='thesis_sec6_2_40deg',
                      commands=step_sequence(sp, hold), duration=hold * len(sp),
                      controller={'kp': 17237.0, 'ki': 603290.0, 'kd': 0.0}, setpoints=sp)


def _rotation(msg):
    return msg.position[0]


def test_main_job_fig6_16_lockstep(ros_domain, tmp_path):
    """The README's main job, through the CLI: every set-point within 1°, p ≤ p_max, bag readable;
    by default composed (README): one process hosts simulator, controller and recorder."""
    out = tmp_path / 'run'
    proc = subprocess.run([sys.executable, '-m', 'free_bringup.cli', 'experiment', 'fig6.16', '--out', str(out)],
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert str(out) in proc.stdout
    logs = sorted(p.name for p in (out / 'logs').glob('*.log'))
    assert logs == ['free0__lockstep_composed.log'], logs
    bag = out / 'bag'
    info = metadata(bag)
    assert info['storage_identifier'] == 'mcap'
    assert info['message_count'] > 9 * 500 * 5
    custom = json.loads(info['custom_data']['free_bench'])
    from free_bringup.experiment.config import load_experiments
    shipped = load_experiments()['fig6_16']['controller']
    assert custom['experiment'] == 'fig6_16' and custom['gains']['kp'] == shipped['kp']

    t, phi = read_series(bag, f'{NS}/rotation', _rotation)
    ts, truth = read_series(bag, f'{NS}/sim/state', lambda m: m.position[1])
    tc, p_cmd = read_series(bag, f'{NS}/pressure_cmd', lambda m: m.fluid_pressure)
    assert t[-1] == pytest.approx(9.0, abs=0.01)
    for k, target in enumerate((50.0, 20.0, 80.0)):
        end = 3.0 * (k + 1) - 0.01
        i = np.searchsorted(t, end) - 1
        assert math.degrees(phi[i]) == pytest.approx(target, abs=1.0), f'step {k}: measured'
        j = np.searchsorted(ts, end) - 1
        assert math.degrees(truth[j]) == pytest.approx(target, abs=1.0), f'step {k}: ground truth'
    assert p_cmd.max() <= 10.0 * PSI + 1e-6
    assert p_cmd.min() >= 0.0
    assert p_cmd.max() > 1.0 * PSI  # it really pressurised
    metrics = json.loads((out / 'metrics.json').read_text())
    assert len(metrics['steps']) == 3
    assert (out / 'plot.png').stat().st_size > 10_000


def test_fig6_17_holds_70deg_without_oscillation_with_the_default_stand_ins(ros_domain, tmp_path):
    """``./free experiment fig6.17`` with the default stand-ins (BNO055 IMU, Enfield TR regulator
    lag): the true rotation (sim/state) holds the 70° set-point still at the end of the hold
    (peak-to-peak < 0.2°; the thesis's gains oscillated there at ~34 Hz with growing amplitude,
    4.7° p-p at 8.9 s) and every step of the report is ok."""
    out = tmp_path / 'run'
    proc = subprocess.run([sys.executable, '-m', 'free_bringup.cli', 'experiment', 'fig6.17', '--out', str(out)],
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    cfg = metadata(out / 'bag')
    custom = json.loads(cfg['custom_data']['free_bench'])
    assert custom['experiment'] == 'fig6_17'
    ts, truth = read_series(out / 'bag', f'{NS}/sim/state', lambda m: m.position[1])
    last = (ts >= 8.5) & (ts <= 9.0)          # the last 0.5 s of the hold (the move ends at 7.5 s)
    assert last.sum() > 100
    pp = math.degrees(float(truth[last].max() - truth[last].min()))
    assert pp < 0.2, f'true rotation peak-to-peak {pp:.3f} deg in the last 0.5 s of the 70 deg hold'
    assert abs(math.degrees(float(truth[last].mean())) - 70.0) < 1.0
    metrics = json.loads((out / 'metrics.json').read_text())
    assert len(metrics['steps']) == 3
    assert all(s['ok'] for s in metrics['steps']), metrics['steps']


def test_realtime_smoke(ros_domain, tmp_path):
    """Wall-clock mode: the graph closes the loop and the FREE reaches the set-point."""
    exp = _short_experiment(setpoints_deg=(40.0,), hold=2.5)
    # 0.5 s sensor timeout: the 2-core test machine can stall a process for >0.1 s (the rig default)
    cfg = build_config(exp, _Args(clock='realtime', rate=200.0, set=['controller.sensor_timeout=0.5']))
    out = run_experiment(exp, cfg, tmp_path / 'rt')
    bag = out / 'bag'
    t, phi = read_series(bag, f'{NS}/rotation', _rotation)
    assert len(t) > 200
    assert math.degrees(phi[-1]) == pytest.approx(40.0, abs=2.0)
    tc, p_cmd = read_series(bag, f'{NS}/pressure_cmd', lambda m: m.fluid_pressure)
    assert p_cmd.max() <= 10.0 * PSI + 1e-6
