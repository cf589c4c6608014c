"""The simulated DAQ backend (stand-in): regulator dynamics, quantisation, volts log; found by the
regulator driver through its entry-point group."""
import math

import pytest

from free_common.units import PSI
from free_drivers.regulator.daq import DaqError, backend_class
from free_sim.daq_backend import SimulatedDaqBackend

AO = ['Dev1/ao0', 'Dev1/ao1']
AI = ['Dev1/ai0', '']


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def sim(**kw):
    clock = Clock()
    b = SimulatedDaqBackend(clock=clock, **kw)
    b.open(AO, AI)
    return b, clock


def test_simulated_regulator_lag_and_ramp_limit():
    b, clock = sim(profile='enfield_tr')
    target = 5 * PSI
    b.write_volts(0, target / (145 * PSI) * 10.0)
    clock.t += 0.02
    p_ramp = b.pressure(0)
    assert 0 < p_ramp < target                              # ramp-limited (100 psi/s estimate)
    assert p_ramp == pytest.approx(100 * PSI * 0.02, rel=0.05)
    clock.t += 0.5
    lsb_pa = 20.0 / 4096 / 10.0 * 145 * PSI               # 12-bit AO over ±10 V ≈ 488 Pa
    assert b.pressure(0) != target                         # the AO really quantises …
    assert b.pressure(0) == pytest.approx(target, abs=lsb_pa / 2)   # … to within half an LSB
    v = b.read_volts(0)
    assert v == pytest.approx(target / (145 * PSI) * 10.0, abs=2 * 20 / 2 ** 14)
    assert math.isnan(b.read_volts(1))                     # no AI wired on channel 1


def test_ideal_profile_follows_instantly():
    b, clock = sim(profile='ideal')
    b.write_volts(1, 0.5)
    clock.t += 1e-3
    assert b.pressure(1) == pytest.approx(0.5 / 10 * 145 * PSI, rel=1e-2)


def test_ao_quantisation_and_range():
    b, _ = sim(profile='ideal', ao_bits=12)
    lsb = 20.0 / 4096
    b.write_volts(0, 0.3 * lsb)
    assert b.last_volts[0] == 0.0
    b.write_volts(0, 0.7 * lsb)
    assert b.last_volts[0] == pytest.approx(lsb)
    for bad in (-0.01, 10.01, math.nan):
        with pytest.raises(DaqError, match='outside the task range'):
            b.write_volts(0, bad)


def test_close_writes_zero_and_volts_log(tmp_path):
    log = tmp_path / 'volts.log'
    b, clock = sim(profile='ideal', volts_log=str(log))
    b.write_volts(0, 0.5)
    b.write_volts(0, 0.5)                                  # unchanged: not logged again
    b.write_volts(1, 0.25)
    b.close()
    lines = [ln.split() for ln in log.read_text().splitlines()]
    events = [(int(c), float(v), e) for _, c, v, e in lines]
    assert events[:2] == [(0, 0.0, 'open'), (1, 0.0, 'open')]
    assert [e for e in events if e[2] == 'write'] == [(0, pytest.approx(0.5, abs=0.003), 'write'),
                                                      (1, pytest.approx(0.25, abs=0.003), 'write'),
                                                      (0, 0.0, 'write'), (1, 0.0, 'write')]
    assert events[-2:] == [(0, 0.0, 'close'), (1, 0.0, 'close')]
    assert b.last_volts == [0.0, 0.0] and not b.is_open
    with pytest.raises(DaqError):
        b.write_volts(0, 0.1)


@pytest.mark.parametrize('ao,ai,match', [
    ([], [], 'no AO'), (['Dev1/ao0'], [], 'AI channels'), (['Dev1/ao0', 'Dev1/ao0'], ['', ''], 'repeat'),
    (['ao0'], [''], 'Dev1/ao0'), (['Dev1/ao0', 'Dev1/ao1'], ['Dev1/ai0', 'Dev1/ai0'], 'repeat')])
def test_channel_list_validation(ao, ai, match):
    with pytest.raises(DaqError, match=match):
        SimulatedDaqBackend().open(ao, ai)


def test_unknown_sim_profile():
    with pytest.raises(DaqError, match='profile'):
        SimulatedDaqBackend(profile='nope').open(['Dev1/ao0'], [''])


def test_the_driver_finds_the_simulated_backend_by_its_entry_point():
    """free_drivers names no free_sim module: the installed entry point is what connects them."""
    assert backend_class('simulated') is SimulatedDaqBackend
    with pytest.raises(DaqError, match="no DAQ backend 'nope' installed"):
        backend_class('nope')
