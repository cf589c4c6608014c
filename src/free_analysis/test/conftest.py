"""Fixtures for the bag-analysis tests: synthetic runs written as bags (no recorder, no ROS graph)."""
import math

import pytest
from free_analysis.bag import synth as sb


@pytest.fixture(scope='session')
def step_run(tmp_path_factory):
    """Fig. 6.16-like lockstep run (offline closed loop: free_sim model + regulator, free_control PID)."""
    run = sb.simulate_closed_loop(setpoints_deg=(50.0, 20.0, 80.0), hold=3.0, kp=10342.0, ki=94803.0)
    meta = sb.run_metadata()
    d = tmp_path_factory.mktemp('step_run')
    sb.write_run_bag(d / 'bag', run, metadata=meta, commands=sb.commands_of(meta))
    return d, run, meta


@pytest.fixture(scope='session')
def traj_run(tmp_path_factory):
    """Fig. 6.17-like trajectory run, stored with wall-clock stamps (t_offset) like a realtime bag."""
    run = sb.simulate_closed_loop(setpoints_deg=(40.0, 10.0, 70.0), hold=3.0, kind='trajectory', move_time=1.5,
                                  kp=17237.0, ki=603290.0)
    meta = sb.run_metadata(kind='trajectory', setpoints_deg=(40.0, 10.0, 70.0), kp=17237.0, ki=603290.0,
                           experiment='fig6_17')
    meta['clock_mode'] = 'realtime'
    d = tmp_path_factory.mktemp('traj_run')
    sb.write_run_bag(d / 'bag', run, metadata=meta, commands=sb.commands_of(meta), t_offset=1.7e9 + 0.25)
    return d, run, meta


DEG = math.pi / 180
