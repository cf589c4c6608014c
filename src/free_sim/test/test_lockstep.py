"""free_sim.lockstep.Stepper: the simulator's stepping without ROS."""
import math

import pytest

from free_sim.imu_model import ImuModel
from free_sim.lockstep import Stepper
from free_sim.model import FreeModel, load_parameter_set
from free_sim.regulator import RegulatorModel

P = load_parameter_set('thesis_sec6_2_40deg')
DT = 2_000_000


def _stepper(**kw):
    return Stepper(FreeModel(P), RegulatorModel.from_profile('ideal'), ImuModel('ideal'), DT, 10 * 6894.757, **kw)


def test_waits_for_the_command_stamped_t_k_and_steps_once_per_command():
    st = _stepper(clock_every=5)
    x0 = st.sample()
    assert x0.t_ns == 0 and x0.clock and x0.imu is not None and st.waiting_for == 0
    assert st.command(DT, 1000.0) is None and st.stale_commands == 1 and st.k == 0   # not the one we wait for
    clocks = []
    x = x0
    for _ in range(10):
        x = st.command(x.t_ns, 20000.0)
        clocks.append(x.clock)
    assert st.k == 10 and x.t_ns == 10 * DT and x.pressure == pytest.approx(20000.0)
    assert clocks == [k % 5 == 0 for k in range(1, 11)]          # /clock decimated
    assert x.phi > 0.0 and x.imu.orientation[3] == pytest.approx(math.sin(x.phi / 2))


def test_paused_stepper_starts_on_run_and_stops_at_duration():
    st = _stepper(running=False, duration_ns=3 * DT)
    assert st.command(0, 0.0) is None and st.k == 0
    x = st.set_running(True)
    assert x.t_ns == 0 and st.set_running(True) is None        # already running
    for _ in range(5):
        x = st.command(x.t_ns, 0.0) if x is not None else None
    assert st.k == 3 and st.finished and st.waiting_for is None


def test_nonfinite_command_keeps_the_previous_and_clamps():
    st = _stepper()
    x = st.sample()
    x = st.command(x.t_ns, 1e9)
    assert st.command_pa == pytest.approx(st.p_max)
    x = st.command(x.t_ns, float('nan'))
    assert st.command_pa == pytest.approx(st.p_max) and st.rejected_commands == 1 and st.k == 2


def test_leaving_the_model_domain_vents_and_keeps_stepping():
    log = []
    st = Stepper(FreeModel(P), RegulatorModel.from_profile('ideal'), ImuModel('ideal'), DT, 20 * 6894.76,
                 log=lambda lvl, msg: log.append(lvl))
    x = st.sample()
    for _ in range(2000):
        x = st.command(x.t_ns, 20 * 6894.76)
    assert st.model_faults >= 1 and 'error' in log and st.k == 2000
    assert all(math.isfinite(v) for v in st.model.state)


def test_bad_construction_is_refused():
    with pytest.raises(ValueError):
        Stepper(FreeModel(P), RegulatorModel.from_profile('ideal'), ImuModel('ideal'), 0, 1.0)


def test_a_free_that_left_the_model_domain_restarts_from_rest_vented_and_says_so_once():
    log = []
    st = Stepper(FreeModel(P), RegulatorModel.from_profile('ideal'), ImuModel('ideal'), DT, 20 * 6894.76,
                 log=lambda lvl, msg: log.append((lvl, msg)))
    x = st.sample()
    after_exit = []
    for _ in range(2000):
        faults = st.model_faults
        x = st.command(x.t_ns, 20 * 6894.76)      # far above the fold: it keeps running away
        if st.model_faults > faults:
            after_exit.append(x)
    assert st.model_faults >= 2 and len(after_exit) == st.model_faults
    for y in after_exit:   # each time: vented, and the (new) FREE at rest where the run started
        assert y.pressure == 0.0 and (y.s, y.phi, y.s_dot, y.phi_dot) == (0.0, 0.0, 0.0, 0.0)
    errors = [m for lvl, m in log if lvl == 'error']
    assert len(errors) == 1 and 'left its domain' in errors[0]
