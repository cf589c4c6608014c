"""System test: a user's experiment file (explicit waypoints) on a user's FREE
(``./free experiment my.yaml:NAME --params mine.yaml``) in lockstep.

The user's FREE is right-handed (Γ = +40°: it turns *negatively* under pressure, the
thesis's sets turn positively) and the waypoints are negative angles, so the run only
tracks if both the simulator and the controller (its direction of control from Γ) use the
user's set; the node logs say which set and regulator lag each took, and the controller's
recorded reference passes through the user's waypoints at their times.
"""
import math
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))
from bagread import TYPESTORE  # noqa: E402

from free_bringup.experiment import runner  # noqa: E402

pytestmark = pytest.mark.system
NS = '/free0'
WAYPOINTS = [(0.8, -20.0), (1.6, -45.0), (2.4, -30.0)]

PARAMS = """\
parameter_sets:
  mine:
    winding_angle_deg: 40.0
    rotation_with_pressure: negative
    length: 0.11
    radius: 0.007
    k_e: 16478.0
    k_t: 0.0862
    c_e: 0.34
    c_t: 3.97e-5
    regulator_time_constant: 0.02
    regulator_dead_time: 0.004
"""
EXPERIMENTS = f"""\
other:
  kind: steps
  setpoints_deg: [10.0]
wp:
  kind: trajectory
  params_set: mine
  waypoints: {[list(w) for w in WAYPOINTS]}
  hold: 0.4
  controller: {{kp: 10342.0, ki: 94803.0}}
"""


def test_users_experiment_file_on_users_free(ros_domain, tmp_path, capsys):
    (tmp_path / 'mine.yaml').write_text(PARAMS)
    (tmp_path / 'my.yaml').write_text(EXPERIMENTS)
    out = tmp_path / 'run'
    rc = runner.main([f'{tmp_path / "my.yaml"}:wp', '--params', str(tmp_path / 'mine.yaml'), '--out', str(out),
                      '--no-report'])
    assert rc == 0, capsys.readouterr().err
    log = '\n'.join(p.read_text() for p in (out / 'logs').glob('*.log'))
    sim_line = next(ln for ln in log.splitlines() if 'simulator: lockstep' in ln)
    assert "params 'mine'" in sim_line and 'Γ=40.0°' in sim_line, sim_line
    assert "'time_constant': 0.02" in sim_line and "'dead_time': 0.004" in sim_line, sim_line
    ctl_line = next(ln for ln in log.splitlines() if 'reachable rotation' in ln)
    assert '[-' in ctl_line and ', 0.0] deg' in ctl_line, ctl_line   # the user's Γ > 0: negative rotations
    series = _read(out / 'bag', {f'{NS}/reference': lambda m: m.position[0],
                                 f'{NS}/sim/state': lambda m: m.position[1],
                                 f'{NS}/pressure_cmd': lambda m: m.fluid_pressure})
    t_ref, ref = series[f'{NS}/reference']
    for t_w, deg in WAYPOINTS:
        k = int(np.argmin(np.abs(t_ref - t_w)))
        assert abs(t_ref[k] - t_w) < 1e-6 and ref[k] == pytest.approx(math.radians(deg), abs=1e-6), (t_w, deg)
    t, phi = series[f'{NS}/sim/state']
    _, p_cmd = series[f'{NS}/pressure_cmd']
    assert p_cmd.max() > 0.0
    # the true rotation follows the reference on the negative side (a controller on the
    # thesis's left-handed set would push it the other way, to 0 and beyond)
    ref_at = np.interp(t, t_ref, ref)
    late = t > 0.5
    assert np.all(phi[late] < 0.0)
    assert np.sqrt(np.mean((phi - ref_at) ** 2)) < math.radians(8.0)
    assert abs(phi[-1] - math.radians(-30.0)) < math.radians(3.0)


def _read(bag, fields: dict) -> dict:
    """{topic: (t_s, values)} in one pass of the reference reader (stamps from header)."""
    from pathlib import Path

    from rosbags.highlevel import AnyReader
    got = {k: ([], []) for k in fields}
    with AnyReader([Path(bag)], default_typestore=TYPESTORE) as reader:
        conns = [c for c in reader.connections if c.topic in fields]
        for conn, _t, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            ts, vs = got[conn.topic]
            ts.append(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)
            vs.append(fields[conn.topic](msg))
    out = {}
    for k, (ts, vs) in got.items():
        order = np.argsort(ts, kind='stable')
        out[k] = (np.asarray(ts)[order], np.asarray(vs)[order])
    return out
