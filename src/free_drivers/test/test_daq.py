"""The nidaqmx DAQ backend: the real nidaqmx package without the NI driver gives one clear error."""
import gc
import warnings

import pytest

from free_drivers.regulator.daq import DaqDriverMissingError, DaqError, NidaqmxBackend, backend_class, device_of


def test_nidaqmx_is_built_in():
    assert backend_class('nidaqmx') is NidaqmxBackend


def test_device_of():
    assert device_of('Dev2/ao1') == 'Dev2'


def test_nidaqmx_without_ni_driver_gives_a_clear_error():
    """Real nidaqmx-python (installed in the venv), no NI-DAQmx driver on this machine."""
    import nidaqmx  # noqa: F401 - the package must really be there for this test to mean anything
    b = NidaqmxBackend()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always')
        with pytest.raises(DaqDriverMissingError) as ei:
            b.open(['Dev1/ao0', 'Dev2/ao0'], ['Dev1/ai0', 'Dev2/ai0'])
        gc.collect()
    msg = str(ei.value)
    assert 'NI-DAQmx' in msg and 'driver' in msg and 'backend:=simulated' in msg
    assert 'Traceback' not in msg and ei.value.__cause__ is None
    assert not b.is_open and not b._ao_tasks and not b._ai_tasks
    assert not [w for w in caught if 'Resource' in type(w.message).__name__]
    b.close()                                              # closing an unopened backend is a no-op
    with pytest.raises(DaqError):
        b.write_volts(0, 0.0)
