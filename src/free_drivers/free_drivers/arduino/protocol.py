"""The thesis's Arduino bridge (Appendix B): BNO055 over I2C, ASCII lines at 9600 baud.

The PID sketch prints ``Serial.print(postn); "  ,  "; omega_d; "  ,  "; println(millis)``,
i.e. ``angle  ,  setpoint  ,  millis\\r\\n`` (``Serial.print(double)`` → 2 decimals); the
trajectory sketch prints only ``angle  ,  setpoint``.  ``angle`` is ``|euler.x − initial|``
in degrees — the sketch takes the absolute value, so the sign of the rotation is lost —
and ``setpoint`` is the sketch's own ω_d in degrees.  ``setup()`` prints
``Not connected.`` when the BNO055 is missing (counted as a device message).

The angle becomes a rotation about the configured axis: q = (cos(φ/2), sin(φ/2)·axis).
No rate or acceleration is sent (unreported fields).  No rclpy here.
"""
from __future__ import annotations

import math
from typing import Optional

from free_common.counters import DropCounter
from free_common.imu_types import ImuSample, quat_from_axis_angle
from free_common.units import DEG
from free_drivers.line_framer import LineFramer

NOT_CONNECTED = 'Not connected.'


class ArduinoLineParser:
    def __init__(self, axis=(0.0, 0.0, 1.0), sign: float = 1.0, drops: DropCounter | None = None):
        self.axis = tuple(axis)
        self.sign = 1.0 if sign >= 0 else -1.0
        self.drops = drops if drops is not None else DropCounter()
        self.messages = 0
        self.last_message = ''
        self.sensor_missing = 0

    def parse_line(self, line: str) -> Optional[ImuSample]:
        s = line.strip()
        if s == NOT_CONNECTED:
            self.sensor_missing += 1
            self.messages += 1
            self.last_message = s
            return None
        parts = [p.strip() for p in s.split(',')]
        if len(parts) not in (2, 3):
            if any(c.isalpha() for c in s) and ',' not in s:
                self.messages += 1
                self.last_message = s[:120]
            else:
                self.drops.add('field_count')
            return None
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            self.drops.add('garbage')
            return None
        if not all(math.isfinite(v) for v in vals):
            self.drops.add('garbage')
            return None
        angle_deg, setpoint_deg = vals[0], vals[1]
        if not -720.0 <= angle_deg <= 720.0:
            self.drops.add('implausible')
            return None
        millis = None
        if len(vals) == 3:
            if vals[2] < 0 or '.' in parts[2]:
                self.drops.add('garbage')
                return None
            millis = vals[2]
        phi = self.sign * angle_deg * DEG
        return ImuSample(orientation=quat_from_axis_angle(self.axis, phi),
                         device_time=None if millis is None else millis * 1e-3,
                         extras={'angle_rad': phi, 'setpoint_rad': self.sign * setpoint_deg * DEG})


class ArduinoSession:
    default_baud = 9600

    def __init__(self, axis=(0.0, 0.0, 1.0), sign: float = 1.0, max_line: int = 128, logger=None):
        self.drops = DropCounter()
        self.framer = LineFramer(max_line=max_line, drops=self.drops)
        self.parser = ArduinoLineParser(axis, sign, self.drops)
        self.logger = logger
        self._warned_missing = False

    def on_connect(self, link) -> None:
        self.framer.reset()
        self._warned_missing = False

    def poll(self, link) -> list:
        data = link.read()
        if not data:
            return []
        out = []
        for line in self.framer.feed(data):
            s = self.parser.parse_line(line)
            if s is not None:
                out.append(s)
            elif self.parser.sensor_missing and not self._warned_missing:
                self._warned_missing = True
                if self.logger is not None:
                    self.logger.error('Arduino bridge reports "Not connected.": its BNO055 is not '
                                      'answering on I2C')
        return out

    def status(self) -> dict:
        return {'device_messages': self.parser.messages,
                'last_device_message': self.parser.last_message,
                'sensor_missing_reports': self.parser.sensor_missing}
