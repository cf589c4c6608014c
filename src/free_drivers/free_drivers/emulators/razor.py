"""SparkFun 9DoF Razor IMU M0 stock-firmware emulator (ASCII CSV, toggle characters)."""
from __future__ import annotations

import math

from free_common.units import STANDARD_GRAVITY

from ..imu_types import euler_zyx_from_quat
from ..razor import DEFAULT_LAYOUT, GROUPS, TOGGLE_CHAR
from .base import DeviceEmulator

_CHAR_TOGGLE = {v: k for k, v in TOGGLE_CHAR.items()}
_RATES = [1] + list(range(10, 101, 10))


def _f(v, nd=2):
    return f'{v:.{nd}f}'


class RazorEmulator(DeviceEmulator):
    """Prints ``logIMUData`` lines like the firmware; 't a g m q e h' toggle groups, 'c'
    calculated/raw, 'r' cycles the rate (prints "IMU rate set to N Hz"), ' ' pauses.
    The enabled groups model the flash-persisted settings (``layout``).  The Euler pitch
    carries the firmware's ×2 bug.  Faults: 'truncate' (line cut, no newline),
    'oversize' (a 600-byte line), 'corrupt' (a field replaced by junk)."""

    name = 'razor'

    def __init__(self, link_path=None, rate: float = 100.0, motion=None, layout=DEFAULT_LAYOUT,
                 calculated: bool = True, seed: int = 1):
        super().__init__(link_path, rate, motion, seed)
        self.enabled = {g: (g in layout) for g, _ in GROUPS}
        self.calculated = calculated
        self.logging = True
        self.toggles = []

    @property
    def layout(self):
        return tuple(g for g, _ in GROUPS if self.enabled[g])

    def on_input(self, data: bytes) -> bytes:
        out = b''
        for c in data.decode('latin-1'):
            self.toggles.append(c)
            if c in _CHAR_TOGGLE:
                g = _CHAR_TOGGLE[c]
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
        return out

    def line(self, t: float) -> str:
        q, gyro, accel = self.motion.state(t)
        parts = []
        if self.enabled['time']:
            parts.append(str(int(t * 1000)))
        if self.enabled['accel']:
            a = [x / STANDARD_GRAVITY for x in accel]
            parts += [_f(x) if self.calculated else str(int(x * 16384)) for x in a]
        if self.enabled['gyro']:
            g = [math.degrees(x) for x in gyro]
            parts += [_f(x) if self.calculated else str(int(x * 131)) for x in g]
        if self.enabled['mag']:
            parts += [_f(x) if self.calculated else str(int(x * 6.67)) for x in (22.5, -4.1, 40.3)]
        if self.enabled['quat']:
            parts += [_f(x, 4) if self.calculated else str(int(x * 2 ** 30)) for x in q]
        if self.enabled['euler']:
            roll, pitch, yaw = (math.degrees(a) for a in euler_zyx_from_quat(q))
            parts += [_f(2.0 * pitch), _f(roll), _f(yaw % 360.0)]
        if self.enabled['heading']:
            parts.append(_f(math.degrees(euler_zyx_from_quat(q)[2]) % 360.0))
        return ', '.join(parts)

    def frame(self, t: float) -> bytes:
        if not self.logging or not any(self.enabled.values()):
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
        return (text + '\r\n').encode()
