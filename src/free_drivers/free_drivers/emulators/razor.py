"""STAND-IN: SparkFun 9DoF Razor IMU M0 running its stock firmware (ASCII CSV).

Modelled on sparkfun/9DOF_Razor_IMU ``Firmware/_9DoF_Razor_M0_Firmware`` and the
SparkFunMPU9250-DMP library beside it (``Libraries/Arduino/src``), not on our driver:

* ``logIMUData()``: one line per DMP sample, enabled groups in the order time · accel ·
  gyro · mag · quat · euler · heading, joined by ``", "``, ``\\r\\n``; calculated values
  with ``String(float)`` (2 decimals), the quaternion with 4; raw mode (``c``) prints the
  integer registers: accel at ±2 g FSR (16384 LSB/g), gyro at ±2000 dps FSR (16.4 LSB/dps,
  ``config.h`` IMU_GYRO_FSR), mag 6.665 LSB/µT (``_mSense``), quaternion Q30; Euler and
  heading always in degrees.  All groups off → an empty line.
* ``time`` is the sample's millisecond timestamp since power-on (``imu.time``).
* ``computeEulerAngles()``: pitch = 2·asin(…) (the ×2 bug), angles wrapped to 0–360.
* ``initIMU()``: 6-axis DMP quaternion (no magnetometer) — yaw is 0 wherever the board
  was at power-on: every (re)plug captures the current heading as the reference.
* ``parseSerialInput()``: ``t a g m q e h`` toggle groups, ``c`` raw/calculated, space
  pauses the serial log, ``r`` steps the rate 1 → 10 → … → 100 → 1 Hz and prints
  ``IMU rate set to N Hz``; no other acknowledgement.  ``initLoggingParams()``: all of
  these are kept in flash, so they survive unplug/replug (the constructor arguments are
  the flash contents).

Faults (``inject``): 'truncate' (line cut, no newline), 'oversize' (a 600-byte line),
'corrupt' (a field replaced by junk), 'stall' (the line is held back; the held lines
go out together with the next unheld one — what a host that stalled reads)."""
from __future__ import annotations

import math

from free_common.imu_types import euler_zyx_from_quat, quat_from_axis_angle, quat_multiply
from free_drivers.emulators.base import DeviceEmulator

GROUP_ORDER = ('time', 'accel', 'gyro', 'mag', 'quat', 'euler', 'heading')
FLASH_DEFAULT = ('time', 'accel', 'gyro', 'mag')          # config.h ENABLE_*_LOG
_CHAR_GROUP = {'t': 'time', 'a': 'accel', 'g': 'gyro', 'm': 'mag', 'q': 'quat', 'e': 'euler',
               'h': 'heading'}
_G = 9.80665
ACCEL_LSB_PER_G = 16384.0
GYRO_LSB_PER_DPS = 16.4
MAG_LSB_PER_UT = 6.665
MAG_UT = (22.5, -4.1, 40.3)


def _f(v, nd=2):
    return f'{v:.{nd}f}'


def _euler_lib(q):
    """computeEulerAngles(degrees=true) of SparkFunMPU9250-DMP, ×2 pitch bug included."""
    w, x, y, z = q
    t0 = -2.0 * (y * y + z * z) + 1.0
    t1 = 2.0 * (x * y - w * z)
    t2 = max(-1.0, min(1.0, -2.0 * (x * z + w * y)))
    t3 = 2.0 * (y * z - w * x)
    t4 = -2.0 * (x * x + y * y) + 1.0
    out = [math.degrees(math.asin(t2) * 2), math.degrees(math.atan2(t3, t4)),
           math.degrees(math.atan2(t1, t0))]
    return [a + 360.0 if a < 0 else a for a in out]


class RazorEmulator(DeviceEmulator):
    name = 'razor'

    def __init__(self, link_path=None, rate: float = 100.0, motion=None, layout=FLASH_DEFAULT,
                 calculated: bool = True, logging: bool = True, seed: int = 1):
        super().__init__(link_path, rate, motion, seed)
        self.enabled = {g: (g in layout) for g in GROUP_ORDER}
        self.calculated = calculated
        self.logging = logging
        self.toggles = []
        self.flash_writes = 0
        self._held = []
        self._power_on_t = None
        self._yaw_ref = (1.0, 0.0, 0.0, 0.0)

    @property
    def layout(self):
        return tuple(g for g in GROUP_ORDER if self.enabled[g])

    def on_plug(self) -> None:
        """Power-on: flash settings kept; DMP yaw reference = the heading right now."""
        self._power_on_t = None
        self._held = []
        q, _, _ = self.motion.state()
        yaw = euler_zyx_from_quat(q)[2]
        self._yaw_ref = quat_from_axis_angle((0.0, 0.0, 1.0), -yaw)

    def on_input(self, data: bytes) -> bytes:
        out = b''
        for c in data.decode('latin-1'):
            self.toggles.append(c)
            if c in _CHAR_GROUP:
                g = _CHAR_GROUP[c]
                self.enabled[g] = not self.enabled[g]
            elif c == 'c':
                self.calculated = not self.calculated
            elif c == ' ':
                self.logging = not self.logging
            elif c == 'r':
                cur = int(round(self.rate))
                nxt = 10 if cur == 1 else cur + 10
                if nxt > 100:
                    nxt = 1
                self.rate = float(nxt)
                out += f'IMU rate set to {nxt} Hz\r\n'.encode()
            else:
                continue
            self.flash_writes += 1
        return out

    def line(self, t: float) -> str:
        if self._power_on_t is None:
            self._power_on_t = t
        q_true, gyro, accel = self.motion.state(t)
        q = quat_multiply(self._yaw_ref, q_true)
        parts = []
        if self.enabled['time']:
            parts.append(str(int((t - self._power_on_t) * 1000)))
        if self.enabled['accel']:
            a = [x / _G for x in accel]
            parts += [_f(x) if self.calculated else str(int(round(x * ACCEL_LSB_PER_G))) for x in a]
        if self.enabled['gyro']:
            g = [math.degrees(x) for x in gyro]
            parts += [_f(x) if self.calculated else str(int(round(x * GYRO_LSB_PER_DPS))) for x in g]
        if self.enabled['mag']:
            parts += [_f(x) if self.calculated else str(int(round(x * MAG_LSB_PER_UT))) for x in MAG_UT]
        if self.enabled['quat']:
            parts += [_f(x, 4) if self.calculated else str(int(round(x * 2 ** 30))) for x in q]
        if self.enabled['euler']:
            parts += [_f(a) for a in _euler_lib(q)]
        if self.enabled['heading']:
            parts.append(_f(math.degrees(math.atan2(MAG_UT[1], MAG_UT[0])) % 360.0))
        return ', '.join(parts)

    def frame(self, t: float) -> bytes:
        if not self.logging:
            return b''
        text = self.line(t)
        if self.take_fault('truncate'):
            return text[:len(text) // 2].encode()
        if self.take_fault('oversize'):
            return ('1, ' * 200).encode() + b'\r\n'
        if self.take_fault('corrupt'):
            parts = text.split(', ')
            parts[len(parts) // 2] = 'x#1'
            text = ', '.join(parts)
        data = (text + '\r\n').encode()
        if self.take_fault('stall'):
            self._held.append(data)
            return b''
        held, self._held = b''.join(self._held), []
        return held + data
