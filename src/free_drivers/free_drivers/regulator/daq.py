"""DAQ backends of the regulator driver behind one small interface.

``open(ao_channels, ai_channels)`` / ``write_volts(channel, v)`` / ``read_volts(channel)`` /
``close()`` (writes 0 V to every output first).  ``channel`` is the index into the lists
given to ``open``; ``ai_channels[i] == ''`` means channel i has no feedback wired
(``read_volts`` → NaN).

* :class:`NidaqmxBackend` — NI USB-6001 through nidaqmx-python: one AO task per device
  (``add_ao_voltage_chan(min_val=0, max_val=10)``: the regulator's command range), one AI
  task per device (RSE).  Software-timed single-point I/O.  A missing NI-DAQmx driver
  (``nidaqmx.errors.DaqNotFoundError`` — an ``Error``, *not* a ``DaqError``) becomes a
  :class:`DaqDriverMissingError` whose message names the driver and the simulated way.
* ``simulated`` — a **stand-in** for the two USB-6001 + four Enfield TR, registered by
  free_sim (``free_sim.daq_backend.SimulatedDaqBackend``) in the ``free_drivers.daq_backends``
  entry-point group (:func:`backend_class`): the driver does not depend on the simulator.

No rclpy here.
"""
from __future__ import annotations

import math
from collections import OrderedDict
from typing import Sequence

AO_MIN, AO_MAX = 0.0, 10.0          # AO task range = the regulator's command input range
AI_MIN, AI_MAX = -10.0, 10.0        # USB-6001 AI range (±10 V)

NIDAQMX_MISSING_HINT = (
    'The nidaqmx backend needs the NI-DAQmx driver (the C runtime from National Instruments, '
    'e.g. "NI-DAQmx for Linux" from ni.com — the nidaqmx Python package alone is not enough). '
    'To run the rig graph without the USB-6001s use the simulated stand-in: '
    'backend:=simulated (with rig_run:=false), e.g. the rig_simulated.yaml config.')


class DaqError(RuntimeError):
    """A DAQ operation failed; ``str()`` is a complete, user-facing explanation."""


class DaqDriverMissingError(DaqError):
    """The backend's driver is not installed on this machine."""


def device_of(physical_channel: str) -> str:
    """'Dev1/ao0' → 'Dev1'."""
    if '/' not in physical_channel:
        raise DaqError(f'physical channel {physical_channel!r} must look like "Dev1/ao0"')
    return physical_channel.split('/', 1)[0]


class DaqBackend:
    name = 'abstract'

    def __init__(self):
        self.ao_channels: list = []
        self.ai_channels: list = []
        self.last_volts: list = []
        self.is_open = False

    def open(self, ao_channels: Sequence[str], ai_channels: Sequence[str]) -> None:
        raise NotImplementedError

    def write_volts(self, channel: int, volts: float) -> None:
        raise NotImplementedError

    def read_volts(self, channel: int) -> float:
        raise NotImplementedError

    def write_all(self, volts: Sequence[float]) -> None:
        for ch, v in enumerate(volts):
            self.write_volts(ch, v)

    def read_all(self) -> list:
        return [self.read_volts(ch) for ch in range(len(self.ao_channels))]

    def zero_all(self) -> None:
        self.write_all([0.0] * len(self.ao_channels))

    def close(self) -> None:
        raise NotImplementedError

    def _check_lists(self, ao, ai):
        ao, ai = list(ao), list(ai)
        if not ao:
            raise DaqError('no AO channels configured')
        if len(ai) != len(ao):
            raise DaqError(f'{len(ao)} AO channels but {len(ai)} AI channels (use "" for none)')
        if len(set(ao)) != len(ao):
            raise DaqError(f'AO channels repeat: {ao}')
        used = [c for c in ai if c]
        if len(set(used)) != len(used):
            raise DaqError(f'AI channels repeat: {ai}')
        for c in ao + used:
            device_of(c)
        return ao, ai

    def _check_volts(self, channel: int, volts: float) -> float:
        v = float(volts)
        if not math.isfinite(v) or not AO_MIN <= v <= AO_MAX:
            raise DaqError(f'AO write of {volts!r} V on {self.ao_channels[channel]} outside the '
                           f'task range [{AO_MIN:g}, {AO_MAX:g}] V')
        return v


# --------------------------------------------------------------------------- nidaqmx
class NidaqmxBackend(DaqBackend):
    name = 'nidaqmx'

    def __init__(self, ai_min: float = AI_MIN, ai_max: float = AI_MAX):
        super().__init__()
        self.ai_min, self.ai_max = float(ai_min), float(ai_max)
        self._ao_tasks: OrderedDict = OrderedDict()   # device -> (task, [channel indices])
        self._ai_tasks: OrderedDict = OrderedDict()
        self._nie = None

    def open(self, ao_channels, ai_channels) -> None:
        ao, ai = self._check_lists(ao_channels, ai_channels)
        try:
            import nidaqmx
            import nidaqmx.errors as nie
            from nidaqmx.constants import TerminalConfiguration
        except ImportError as exc:
            raise DaqDriverMissingError(
                f'the nidaqmx Python package is not importable ({exc}); install it '
                f'(pip install nidaqmx) — {NIDAQMX_MISSING_HINT}') from None
        self._nie = nie
        self.ao_channels, self.ai_channels = ao, ai
        self.last_volts = [0.0] * len(ao)
        what = 'creating the AO task'
        try:
            for idx, phys in enumerate(ao):
                dev = device_of(phys)
                if dev not in self._ao_tasks:
                    what = f'creating the AO task for {dev}'
                    self._ao_tasks[dev] = (nidaqmx.Task(), [])
                task, idxs = self._ao_tasks[dev]
                what = f'adding AO channel {phys}'
                task.ao_channels.add_ao_voltage_chan(phys, min_val=AO_MIN, max_val=AO_MAX)
                idxs.append(idx)
            for idx, phys in enumerate(ai):
                if not phys:
                    continue
                dev = device_of(phys)
                if dev not in self._ai_tasks:
                    what = f'creating the AI task for {dev}'
                    self._ai_tasks[dev] = (nidaqmx.Task(), [])
                task, idxs = self._ai_tasks[dev]
                what = f'adding AI channel {phys} (RSE)'
                task.ai_channels.add_ai_voltage_chan(phys, terminal_config=TerminalConfiguration.RSE,
                                                     min_val=self.ai_min, max_val=self.ai_max)
                idxs.append(idx)
            what = 'writing 0 V to every AO channel'
            self.is_open = True
            self.zero_all()
        except nie.DaqNotFoundError as exc:
            self._abort()
            raise DaqDriverMissingError(f'NI-DAQmx driver not found while {what} '
                                        f'(nidaqmx: {_first_line(exc)}). {NIDAQMX_MISSING_HINT}') from None
        except nie.DaqNotSupportedError as exc:
            self._abort()
            raise DaqDriverMissingError(f'NI-DAQmx is not supported on this platform ({_first_line(exc)}). '
                                        f'{NIDAQMX_MISSING_HINT}') from None
        except nie.DaqError as exc:
            self._abort()
            raise DaqError(f'NI-DAQmx error {getattr(exc, "error_code", "?")} while {what}: '
                           f'{_first_line(exc)} — is the USB-6001 plugged in and named as in the '
                           'config (NI MAX / nidaqmx.system.System.local().devices)?') from None
        except nie.Error as exc:
            self._abort()
            raise DaqDriverMissingError(f'NI-DAQmx unusable while {what} ({type(exc).__name__}: '
                                        f'{_first_line(exc)}). {NIDAQMX_MISSING_HINT}') from None
        except DaqError:
            self._abort()
            raise

    def _abort(self) -> None:
        for tasks in (self._ao_tasks, self._ai_tasks):
            for task, _ in tasks.values():
                try:
                    task.close()
                except Exception:  # noqa: BLE001 - best effort while failing
                    pass
            tasks.clear()
        self.is_open = False

    def _wrap(self, what, fn):
        try:
            return fn()
        except Exception as exc:  # noqa: BLE001 - every nidaqmx failure becomes a DaqError
            raise DaqError(f'{what}: {type(exc).__name__}: {_first_line(exc)}') from None

    def _write_device(self, dev):
        task, idxs = self._ao_tasks[dev]
        vals = [self.last_volts[i] for i in idxs]
        self._wrap(f'AO write on {dev}', lambda: task.write(vals[0] if len(vals) == 1 else vals))

    def write_volts(self, channel: int, volts: float) -> None:
        if not self.is_open:
            raise DaqError('DAQ not open')
        v = self._check_volts(channel, volts)
        self.last_volts[channel] = v
        self._write_device(device_of(self.ao_channels[channel]))

    def write_all(self, volts) -> None:
        if not self.is_open:
            raise DaqError('DAQ not open')
        for ch, v in enumerate(volts):
            self.last_volts[ch] = self._check_volts(ch, v)
        for dev in self._ao_tasks:
            self._write_device(dev)

    def read_all(self) -> list:
        if not self.is_open:
            raise DaqError('DAQ not open')
        out = [math.nan] * len(self.ao_channels)
        for dev, (task, idxs) in self._ai_tasks.items():
            data = self._wrap(f'AI read on {dev}', task.read)
            vals = data if isinstance(data, list) else [data]
            for i, v in zip(idxs, vals):
                out[i] = float(v)
        return out

    def read_volts(self, channel: int) -> float:
        return self.read_all()[channel]

    def close(self) -> None:
        if not self.is_open:
            return
        err = None
        try:
            self.zero_all()
        except DaqError as exc:
            err = exc
        self._abort()
        if err is not None:
            raise DaqError(f'could not write 0 V before closing: {err}')


def _first_line(exc) -> str:
    return (str(exc).strip().splitlines() or [type(exc).__name__])[0]


# --------------------------------------------------------------------------- plug-ins
ENTRY_POINT_GROUP = 'free_drivers.daq_backends'
BACKEND_NAMES = ('nidaqmx', 'simulated')   # the ``backend`` parameter's choices


def backend_class(name: str) -> type:
    """The :class:`DaqBackend` subclass registered as ``name``.

    ``nidaqmx`` is this module's; any other name is looked up in the ``free_drivers.daq_backends``
    entry-point group (``simulated``: free_sim's stand-in), the way ros2cli finds its plug-ins,
    so the rig's drivers never import the simulator."""
    if name == 'nidaqmx':
        return NidaqmxBackend
    from importlib.metadata import entry_points
    found = [ep for ep in entry_points(group=ENTRY_POINT_GROUP) if ep.name == name]
    if not found:
        raise DaqError(f'no DAQ backend {name!r} installed (entry-point group {ENTRY_POINT_GROUP}; '
                       f"the simulated one comes with free_sim: build ros2_ws with it)")
    try:
        return found[0].load()
    except Exception as exc:  # noqa: BLE001 - a broken plug-in is a configuration error, one line
        raise DaqError(f'DAQ backend {name!r} ({found[0].value}) failed to load: {_first_line(exc)}') from None
