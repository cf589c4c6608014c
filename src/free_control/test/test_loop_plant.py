"""The control loop on the simulator's own stepper (free_sim.lockstep.Stepper: regulator,
nonlinear FREE model, IMU stand-in), in plain Python: an absurd set-point must neither run
the FREE out of its model's domain behind a controller that reports RUN, nor leave the
controller stuck afterwards."""
import math

from free_control.loop import MODE_ACTIVE, MODE_FAULT, ControlLoop
from free_control.pid import PidGains
from free_sim.imu_model import ImuModel
from free_sim.lockstep import Stepper
from free_sim.model import PSI, FreeModel, load_parameter_set, reachable_rotation
from free_sim.regulator import RegulatorModel

P = load_parameter_set('thesis_sec6_2_40deg')
P_MAX = 10.0 * PSI
DT = 2_000_000


class Bench:
    def __init__(self):
        self.loop = ControlLoop(PidGains(kp=10342.0, ki=94803.0, output_max=P_MAX), 1.0, lockstep=True,
                                rotation_limits=reachable_rotation(P, P_MAX))
        self.sim = Stepper(FreeModel(P), RegulatorModel.from_profile('enfield_tr'), ImuModel('bno055', seed=3),
                           DT, P_MAX)
        self.x = self.sim.sample()

    def run(self, seconds):
        c = self.loop
        for _ in range(int(seconds / 0.002)):
            x = self.x
            c.imu_sample(x.t_ns, x.imu.orientation, x.imu.angular_velocity, x.t_ns)
            out = c.cycle(x.t_ns)
            self.x = self.sim.command(x.t_ns, out.pressure if out is not None else 0.0)


def test_an_absurd_setpoint_is_clamped_and_a_runaway_faults_the_controller():
    b = Bench()
    b.run(0.02)
    b.loop.set_setpoint(b.x.t_ns, 1e6)
    assert b.loop.clamped_targets == 1
    b.run(5.0)
    # never ACTIVE on a FREE out of its domain; the controller's rotation is the FREE's
    assert b.sim.model_faults == 0 or b.loop.mode == MODE_FAULT
    assert b.loop.mode == MODE_ACTIVE or (b.loop.plant_faults >= 1 and b.x.pressure < 0.05 * PSI)
    if b.loop.mode == MODE_ACTIVE:
        assert abs(b.loop.phi - b.x.phi) < 0.05
    # the operator re-enables and asks for 80 deg: the FREE gets there
    b.loop.enable()
    b.loop.set_setpoint(b.x.t_ns, math.radians(80.0))
    b.run(5.0)
    assert b.loop.mode == MODE_ACTIVE
    assert abs(b.x.phi - math.radians(80.0)) < math.radians(3.0)
    assert abs(b.loop.phi - b.x.phi) < 0.05
