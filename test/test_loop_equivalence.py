"""One closed loop: the controller node's runtime (ControlLoop fed by the simulator's
Stepper with the samples the lockstep graph exchanges), tuning.verify_nonlinear and
synthbag.simulate_closed_loop give the same commands sample for sample.

The node path is the two pure classes the nodes adapt, wired as the lockstep graph wires
them (sensor sample t_k → controller → command stamped t_k → one period), not the DDS
graph: a lockstep bag would carry exactly these doubles (CDR keeps them bit for bit; the
graph adds no timing of its own), while a bag run costs a whole graph start per case on
a shared machine.  test_sim_graph / test_tune_lockstep cover the graph itself.

Stand-ins are the ideal ones (a regulator without lag, an exact IMU) since
verify_nonlinear has neither; the only difference left is that the node path measures φ
through the IMU quaternion (φ = 2·atan2(q_z, q_w), ~1e-16 rad from the model's φ), so
commands agree to far below a micro-pascal, while the two offline loops agree exactly.
"""
import math

import numpy as np
import pytest
from free_analysis.bag.synth import simulate_closed_loop

from free_control.loop import ControlLoop
from free_control.pid import PidGains
from free_control.tuning import verify_nonlinear
from free_sim.imu_model import ImuModel
from free_sim.lockstep import Stepper
from free_sim.model import FreeModel, load_parameter_set
from free_sim.regulator import RegulatorModel

PSI = 6894.757293168
SET = 'thesis_sec6_2_40deg'
KP, KI, RATE, HOLD, MOVE = 10342.0, 94803.0, 500.0, 1.0, 0.5
SETPOINTS_DEG = (30.0, 10.0, 45.0)


def _node_path(kind):
    p = load_parameter_set(SET)
    dt_ns = int(round(1e9 / RATE))
    n = int(round(HOLD * len(SETPOINTS_DEG) * RATE))
    sim = Stepper(FreeModel(p), RegulatorModel.from_profile('ideal'), ImuModel('ideal'), dt_ns, 10 * PSI,
                  duration_ns=n * dt_ns)
    ctl = ControlLoop(PidGains(kp=KP, ki=KI, output_max=10 * PSI), p.handedness, lockstep=True)
    for i, deg in enumerate(SETPOINTS_DEG):   # what the experiment runner sends: stamped goals
        ctl.add_trajectory(int(round(i * HOLD * 1e9)), [(0.0 if kind == 'steps' else MOVE, math.radians(deg))], 0)
    cmds = []
    x = sim.sample()
    while x is not None:
        assert ctl.imu_sample(x.t_ns, x.imu.orientation, x.imu.angular_velocity, rx_ns=x.t_ns)
        out = ctl.control(x.t_ns)
        cmds.append(out.pressure)
        x = sim.command(out.t_ns, out.pressure)
    return np.array(cmds)


@pytest.mark.parametrize('kind', ['steps', 'trajectory'])
def test_three_loops_give_the_same_commands(kind):
    node = _node_path(kind)
    syn = simulate_closed_loop(SET, SETPOINTS_DEG, hold=HOLD, kind=kind, move_time=MOVE, kp=KP, ki=KI,
                               rate=RATE, regulator='ideal', p_max=10 * PSI)['p_cmd']
    nl = verify_nonlinear(SET, PidGains(kp=KP, ki=KI, output_max=10 * PSI),
                          [math.radians(d) for d in SETPOINTS_DEG], dt=1.0 / RATE, hold_time=HOLD,
                          trajectory_time=None if kind == 'steps' else MOVE, model_dt=1e-4).pressure
    assert len(node) == len(syn) == len(SETPOINTS_DEG) * HOLD * RATE
    assert len(nl) == len(syn) + 1                     # verify_nonlinear also computes at t_end
    nl = nl[:-1]
    assert node[0] == syn[0] == nl[0] == 0.0           # the one first cycle: no period yet, no PID
    assert node.max() > 5000.0                         # the schedule really drives the loop
    np.testing.assert_array_equal(syn, nl)
    np.testing.assert_allclose(node, syn, rtol=0, atol=1e-6)
