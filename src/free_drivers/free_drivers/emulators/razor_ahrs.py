"""STAND-IN: Razor AHRS firmware (the DCM filter for the older 9DOF Razor / Sensor Stick).

Modelled on Razor-AHRS/razor-9dof-ahrs ``Arduino/Razor_AHRS`` (``Razor_AHRS.ino``,
``Output.ino``) and the ROS ``razor_imu_9dof`` fork's ``#ox`` mode:

* 57600 baud; text output every 20 ms (``OUTPUT__DATA_INTERVAL``), ``Serial.print(float)``
  with 2 decimals; streaming on at power-on in ``#ot`` mode.
* ``#YPR=yaw,pitch,roll`` in degrees, aerospace Z-Y-X angles of the board's FRD axes
  ("X forward, Y right, Z down; yaw clockwise, pitch nose up, roll right wing down")
  relative to NED — computed here from the motion's ENU/FLU rotation matrix with the
  firmware's own extraction (``pitch = -asin(DCM[2][0])``, ``roll = atan2(DCM[2][1],
  DCM[2][2])``, ``yaw = atan2(DCM[1][0], DCM[0][0])``), yaw absolute (magnetic north).
* ``#ox`` → ``#YPRAG=`` + ``Accel_Vector`` (negated acceleration = gravity at rest, FRD,
  ``GRAVITY`` = 256 per g) + ``Gyro_Vector`` (rad/s, FRD).
* ``#o0``/``#o1`` stop/start streaming, ``#f`` one frame, ``#s<xy>`` → ``#SYNCH<xy>``.
"""
from __future__ import annotations

import math

from free_drivers.emulators.base import DeviceEmulator

_G = 9.80665
_GRAVITY_UNITS = 256.0
_ENU_TO_NED = ((0, 1, 0), (1, 0, 0), (0, 0, -1))    # NED coords of an ENU vector
_FLU_TO_FRD = ((1, 0, 0), (0, -1, 0), (0, 0, -1))


def _matmul(a, b):
    return tuple(tuple(sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)) for i in range(3))


def _matvec(a, v):
    return tuple(sum(a[i][k] * v[k] for k in range(3)) for i in range(3))


def _rot(q):
    w, x, y, z = q
    return ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
            (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
            (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))


class RazorAhrsEmulator(DeviceEmulator):
    name = 'razor_ahrs'

    def __init__(self, link_path=None, motion=None, mode: str = 'ypr', seed: int = 1):
        super().__init__(link_path, 50.0, motion, seed)
        if mode not in ('ypr', 'yprag'):
            raise ValueError("mode must be 'ypr' (#ot) or 'yprag' (#ox)")
        self.mode = mode
        self.power_on_mode = mode
        self.streaming_on = True
        self._cmd = bytearray()

    def on_plug(self) -> None:
        self.mode = self.power_on_mode      # settings are not stored: power-on defaults
        self.streaming_on = True
        self._cmd.clear()

    def on_input(self, data: bytes) -> bytes:
        self._cmd += data
        out = b''
        while True:
            i = self._cmd.find(b'#')
            if i < 0 or len(self._cmd) < i + 2:
                del self._cmd[:max(0, i) if i >= 0 else len(self._cmd)]
                break
            c = self._cmd[i + 1:i + 2]
            if c == b'o':
                if len(self._cmd) < i + 3:
                    break
                arg = self._cmd[i + 2:i + 3]
                del self._cmd[:i + 3]
                if arg == b'0':
                    self.streaming_on = False
                elif arg == b'1':
                    self.streaming_on = True
                elif arg == b't':
                    self.mode = 'ypr'
                elif arg == b'x':
                    self.mode = 'yprag'
            elif c == b'f':
                del self._cmd[:i + 2]
                out += self.line(None)
            elif c == b's':
                if len(self._cmd) < i + 4:
                    break
                token = bytes(self._cmd[i + 2:i + 4])
                del self._cmd[:i + 4]
                out += b'#SYNCH' + token + b'\r\n'
            else:
                del self._cmd[:i + 1]
        return out

    def line(self, t) -> bytes:
        q, gyro, accel = self.motion.state(t)
        r_ned_frd = _matmul(_matmul(_ENU_TO_NED, _rot(q)), _FLU_TO_FRD)
        pitch = -math.asin(max(-1.0, min(1.0, r_ned_frd[2][0])))
        roll = math.atan2(r_ned_frd[2][1], r_ned_frd[2][2])
        yaw = math.atan2(r_ned_frd[1][0], r_ned_frd[0][0])
        vals = [math.degrees(yaw), math.degrees(pitch), math.degrees(roll)]
        if self.mode == 'ypr':
            return ('#YPR=' + ','.join(f'{v:.2f}' for v in vals) + '\r\n').encode()
        f_frd = _matvec(_FLU_TO_FRD, accel)                 # specific force, FRD
        acc = [-c * _GRAVITY_UNITS / _G for c in f_frd]      # Accel_Vector: negated, 256 per g
        gyr = _matvec(_FLU_TO_FRD, gyro)                     # Gyro_Vector, rad/s
        return ('#YPRAG=' + ','.join(f'{v:.2f}' for v in vals + acc + list(gyr)) + '\r\n').encode()

    def frame(self, t: float) -> bytes:
        if not self.streaming_on:
            return b''
        return self.line(t)
