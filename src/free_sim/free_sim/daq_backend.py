"""The simulated DAQ backend of the regulator driver: a **stand-in** for two NI USB-6001 and
four Enfield TR regulators (AO quantisation, the TR's lag + ramp limit from
:class:`free_sim.regulator.RegulatorModel`, feedback voltage with AI quantisation and optional
noise).  For running the rig graph without hardware; never a rig measurement.

It implements free_drivers' :class:`~free_drivers.regulator.daq.DaqBackend` and is registered
as ``simulated`` in the ``free_drivers.daq_backends`` entry-point group (this package's
setup.py), so the driver finds it without importing the simulator.  No rclpy here.
"""
from __future__ import annotations

import math
import random
import time
from typing import Optional

from free_common.units import PSI
from free_drivers.regulator.daq import AI_MAX, AI_MIN, AO_MAX, AO_MIN, DaqBackend, DaqError
from free_sim.regulator import RegulatorModel


class SimulatedDaqBackend(DaqBackend):
    """STAND-IN for two NI USB-6001 + four Enfield TR regulators (no hardware involved).

    AO: writes outside the task range [0, 10] V raise (as NI-DAQmx would), then are
    quantised to ``ao_bits`` over ±10 V (12 bit assumed — unconfirmed).  Each channel's
    regulator (``free_sim.regulator.RegulatorModel.from_profile(profile)``) is advanced on
    every call by the elapsed ``clock`` time with the previous AO value held; the feedback
    is p/full_scale·10 V (+ Gaussian ``ai_noise_volts``), quantised to ``ai_bits`` over
    ±10 V.  ``volts_log`` (a path) gets one line ``<unix time> <channel> <volts> <event>``
    per changed AO value and for the final 0 V at close — an honest record, readable
    from outside, of what was "written to the hardware".
    """
    name = 'simulated'

    def __init__(self, profile: str = 'enfield_tr', device_full_scale_pa: float = 145.0 * PSI,
                 device_volts_full_scale: float = 10.0, ao_bits: int = 12, ai_bits: int = 14,
                 ai_noise_volts: float = 0.0, seed: int = 0, volts_log: str = '',
                 clock=time.monotonic, model_overrides: Optional[dict] = None):
        super().__init__()
        self.profile = profile
        self.fs_pa = float(device_full_scale_pa)
        self.fs_v = float(device_volts_full_scale)
        self.ao_lsb = (AI_MAX - AI_MIN) / (1 << int(ao_bits)) if ao_bits else 0.0
        self.ai_lsb = (AI_MAX - AI_MIN) / (1 << int(ai_bits)) if ai_bits else 0.0
        self.ai_noise = float(ai_noise_volts)
        self.rng = random.Random(seed)
        self.volts_log = volts_log
        self.clock = clock
        self.model_overrides = dict(model_overrides or {})
        self.models: list = []
        self._t = None
        self._log_fh = None
        self.writes = 0

    def open(self, ao_channels, ai_channels) -> None:
        ao, ai = self._check_lists(ao_channels, ai_channels)
        try:
            self.models = [RegulatorModel.from_profile(self.profile, **self.model_overrides) for _ in ao]
        except (KeyError, TypeError, ValueError) as exc:
            raise DaqError(f'simulated regulator profile {self.profile!r}: {exc}') from None
        self.ao_channels, self.ai_channels = ao, ai
        self.last_volts = [0.0] * len(ao)
        self._t = self.clock()
        if self.volts_log:
            try:
                self._log_fh = open(self.volts_log, 'a', buffering=1)
            except OSError as exc:
                raise DaqError(f'cannot open sim volts log {self.volts_log!r}: {exc}') from None
        self.is_open = True
        for ch in range(len(ao)):
            self._log(ch, 0.0, 'open')

    def _quant(self, v, lsb):
        return v if lsb <= 0 else AI_MIN + round((v - AI_MIN) / lsb) * lsb

    def _advance(self) -> None:
        now = self.clock()
        dt = max(0.0, now - self._t)
        self._t = now
        if dt > 0:
            for ch, m in enumerate(self.models):
                m.step(self.last_volts[ch] * self.fs_pa / self.fs_v, dt)

    def _log(self, ch, v, event):
        if self._log_fh is not None:
            self._log_fh.write(f'{time.time():.6f} {ch} {v:.6f} {event}\n')

    def write_volts(self, channel: int, volts: float) -> None:
        if not self.is_open:
            raise DaqError('DAQ not open')
        v = self._check_volts(channel, volts)
        self._advance()
        q = min(AO_MAX, max(AO_MIN, self._quant(v, self.ao_lsb)))
        if q != self.last_volts[channel]:
            self._log(channel, q, 'write')
        self.last_volts[channel] = q
        self.writes += 1

    def read_volts(self, channel: int) -> float:
        if not self.is_open:
            raise DaqError('DAQ not open')
        if not self.ai_channels[channel]:
            return math.nan
        self._advance()
        v = self.models[channel].pressure / self.fs_pa * self.fs_v
        if self.ai_noise > 0:
            v += self.rng.gauss(0.0, self.ai_noise)
        return min(AI_MAX, max(AI_MIN, self._quant(v, self.ai_lsb)))

    def pressure(self, channel: int) -> float:
        """Ground-truth regulator output (Pa) of the stand-in, for tests."""
        self._advance()
        return self.models[channel].pressure

    def close(self) -> None:
        if not self.is_open:
            return
        self.zero_all()
        for ch in range(len(self.ao_channels)):
            self._log(ch, 0.0, 'close')
        self.is_open = False
        if self._log_fh is not None:
            self._log_fh.close()
            self._log_fh = None
