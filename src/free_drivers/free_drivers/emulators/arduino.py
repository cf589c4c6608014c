"""Emulator of the thesis's Arduino sketches (Appendix B): ``angle  ,  setpoint  ,  millis``."""
from __future__ import annotations

import math
import time

from free_drivers.emulators.base import DeviceEmulator


class ArduinoEmulator(DeviceEmulator):
    """``Serial.print(postn); "  ,  "; omega_d; "  ,  "; println(millis)`` at 9600 baud
    (≈ 30 lines/s).  ``postn`` = |angle − initial| in degrees, as the sketch computes it.
    ``two_fields`` emulates the trajectory sketch (no millis); ``sensor_missing`` prints
    "Not connected." after every (re)plug, like ``setup()`` when ``bno.begin()`` fails.
    Faults: 'truncate', 'oversize', 'corrupt'."""

    name = 'arduino'

    def __init__(self, link_path=None, rate: float = 30.0, motion=None, setpoint_deg: float = 50.0,
                 two_fields: bool = False, sensor_missing: bool = False, seed: int = 1):
        super().__init__(link_path, rate, motion, seed)
        self.setpoint_deg = setpoint_deg
        self.two_fields = two_fields
        self.sensor_missing = sensor_missing
        self._boot = time.monotonic()
        self._announce = False

    def on_plug(self) -> None:
        self._boot = time.monotonic()
        self._announce = self.sensor_missing

    def frame(self, t: float) -> bytes:
        if self._announce:
            self._announce = False
            return b'Not connected.\r\n'
        phi, _ = self.motion.angle(t)
        postn = 0.0 if self.sensor_missing else abs(math.degrees(phi))
        millis = int((time.monotonic() - self._boot) * 1000)
        text = f'{postn:.2f}  ,  {self.setpoint_deg:.2f}'
        if not self.two_fields:
            text += f'  ,  {millis}'
        if self.take_fault('truncate'):
            return text[:len(text) // 2].encode()
        if self.take_fault('oversize'):
            return b'9' * 300 + b'\r\n'
        if self.take_fault('corrupt'):
            text = text.replace('.', '#', 1)
        return (text + '\r\n').encode()
