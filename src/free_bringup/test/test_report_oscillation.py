"""`./free report` on a run whose last hold goes unstable: the step is NOT ok and the
report says why in words.  The bag is written through the project's bag writer from
signals generated here (scipy.signal.lsim), not by the simulator."""
import json
import math
import re
import subprocess
import sys

import numpy as np
from free_analysis.bag import synth as sb
from scipy import signal

DEG = math.pi / 180
CLI = [sys.executable, '-m', 'free_bringup.cli']


def _lsim(t, wn, zeta, u=None, x0=(0.0, 0.0)):
    sys_ = signal.StateSpace([[0.0, 1.0], [-wn * wn, -2.0 * zeta * wn]], [[0.0], [wn * wn]], [[1.0, 0.0]], [[0.0]])
    _, y, _ = signal.lsim(sys_, np.zeros_like(t) if u is None else u, t, X0=list(x0))
    return np.asarray(y, dtype=float)


def test_report_marks_an_unstable_hold_not_ok_in_words(tmp_path):
    dt, hold = 0.002, 3.0
    t = np.arange(0.0, 3 * hold, dt)
    targets = np.array([50.0, 20.0, 80.0]) * DEG
    k = np.minimum((t // hold).astype(int), 2)
    ref = targets[k]
    ref[0] = 0.0
    phi = np.zeros_like(t)
    prev = 0.0
    for j in range(3):                       # well-damped steps (ζ = 0.8) between the set-points
        m = k == j
        tj = t[m] - t[m][0]
        phi[m] = prev + (targets[j] - prev) * _lsim(tj, 12.0, 0.8, u=np.ones_like(tj))
        prev = float(phi[m][-1])
    m3 = k == 2                              # the last hold also grows a 5 Hz oscillation (ζ = -0.05)
    t3 = t[m3] - t[m3][0]
    grow = _lsim(t3, 2 * math.pi * 5.0, -0.05, x0=(0.05 * DEG, 0.0))
    truth = phi.copy()
    truth[m3] += grow
    rng = np.random.default_rng(7)
    measured = truth + rng.normal(0.0, 0.1 * DEG, t.size)   # BNO055-level heading noise
    meta = sb.run_metadata()
    run = tmp_path / 'run'
    sb.write_series_bag(run / 'bag', metadata=meta, rotation=(t, measured), reference=(t, ref),
                        sim_state=(t, np.zeros_like(t), truth), pressure_cmd=(t, np.full_like(t, 2e4)))
    r = subprocess.run([*CLI, 'report', str(run)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert 'Traceback' not in r.stderr
    rows = {int(ln.split()[0]): ln for ln in r.stdout.splitlines() if re.match(r'\s*\d+ step ', ln)}
    assert rows[1].rstrip().endswith('yes') and rows[2].rstrip().endswith('yes')
    assert rows[3].rstrip().endswith('no')
    said = [ln for ln in r.stdout.splitlines() if ln.startswith('NOT OK')]
    assert len(said) == 1 and said[0].startswith('NOT OK step 3: oscillating, ')
    assert re.search(r'deg p-p at 5(\.0)? Hz, growing', said[0])
    assert 'true rotation (sim/state): oscillating' in said[0]
    js = json.loads((run / 'metrics.json').read_text())
    st = js['steps']
    assert [s['ok'] for s in st] == [True, True, False]
    o = st[2]['oscillation']
    assert o['growing'] and abs(o['frequency_hz'] - 5.0) < 0.1
    # the envelope grows as e^{0.05·2π·5·t}: the p-p at the end of the hold is that order
    env_end = 2 * 0.05 * DEG * math.exp(0.05 * 2 * math.pi * 5.0 * t3[-1])
    assert 0.5 * env_end < o['peak_to_peak_rad'] < 1.1 * env_end
    assert js['all_steps_ok'] is False and js['summary'] == [said[0].removeprefix('NOT OK ')]
