"""SparkFun 9DoF Razor IMU M0 (SEN-14001), stock firmware: ASCII CSV lines.

Facts (``hardware-facts.md``; SparkFun firmware ``logIMUData``): 115200 baud, lines
``v1, v2, ...\\r\\n`` with the enabled groups in the fixed order

    time(ms) · ax ay az (g) · gx gy gz (dps) · mx my mz (µT) · qw qx qy qz ·
    pitch roll yaw (deg) · heading (deg)

Calculated values print with 2 decimals (``String(float)``), the quaternion with 4, the
time as an integer.  Groups are toggled with single characters (``t a g m q e h``, no
acknowledgement) and the settings persist in flash, so the layout is **inferred from the
line**: every combination of groups whose field count matches is checked (quaternion
norm ≈ 1, time an integer, magnitudes that a calculated-mode value can have) and scored
by how many fields carry the decimals the firmware prints for that group; ties go to the
layout closest to the default (time+accel+gyro+mag).  The firmware's Euler pitch has a ×2
bug, so orientation comes from the quaternion only (``q`` is sent once if it is off).

The older Razor AHRS firmware (57600 baud) prints ``#YPR=yaw,pitch,roll`` in degrees;
:class:`YprParser` turns those into a quaternion (Z-Y-X).  No rclpy here.
"""
from __future__ import annotations

import math
from typing import Optional

from free_common.units import DEG, STANDARD_GRAVITY

from .counters import DropCounter
from .imu_types import ImuSample, quat_from_euler_zyx, quat_norm
from .line_framer import LineFramer

GROUPS = (('time', 1), ('accel', 3), ('gyro', 3), ('mag', 3), ('quat', 4), ('euler', 3),
          ('heading', 1))
GROUP_SIZE = dict(GROUPS)
TOGGLE_CHAR = {'time': 't', 'accel': 'a', 'gyro': 'g', 'mag': 'm', 'quat': 'q', 'euler': 'e',
               'heading': 'h'}
DEFAULT_LAYOUT = ('time', 'accel', 'gyro', 'mag')
DECIMALS = {'time': 0, 'accel': 2, 'gyro': 2, 'mag': 2, 'quat': 4, 'euler': 2, 'heading': 2}
# generous bounds of calculated-mode values (raw-mode integers fail them)
_ACCEL_MAX_G = 32.0
_GYRO_MAX_DPS = 4000.0
_MAG_MAX_UT = 5000.0
_QUAT_NORM_TOL = 0.1
_BAUD = 115200
_BAUD_YPR = 57600


def parse_layout(spec) -> Optional[tuple]:
    """``'auto'`` → None; ``'time,accel,gyro,mag,quat'`` (or a list) → validated tuple."""
    if spec is None or (isinstance(spec, str) and spec.strip().lower() in ('', 'auto')):
        return None
    names = [s.strip().lower() for s in (spec.split(',') if isinstance(spec, str) else spec)]
    order = [g for g, _ in GROUPS]
    for n in names:
        if n not in GROUP_SIZE:
            raise ValueError(f'unknown Razor field group {n!r}; groups: {", ".join(order)}')
    if names != sorted(names, key=order.index) or len(set(names)) != len(names):
        raise ValueError(f'Razor field groups must be unique and in firmware order {order}')
    return tuple(names)


def layout_size(layout) -> int:
    return sum(GROUP_SIZE[g] for g in layout)


def _decimals(text: str) -> int:
    t = text.strip()
    i = t.find('.')
    return 0 if i < 0 else len(t) - i - 1


def _group_ok(group: str, vals, texts) -> bool:
    if group == 'time':
        return '.' not in texts[0] and vals[0] >= 0
    if group == 'quat':
        return abs(quat_norm(vals) - 1.0) <= _QUAT_NORM_TOL
    if group == 'accel':
        return all(abs(v) <= _ACCEL_MAX_G for v in vals)
    if group == 'gyro':
        return all(abs(v) <= _GYRO_MAX_DPS for v in vals)
    if group == 'mag':
        return all(abs(v) <= _MAG_MAX_UT for v in vals)
    if group in ('euler', 'heading'):
        return all(-360.0 <= v <= 360.0 for v in vals)
    return False


def layout_fits(layout, vals, texts) -> bool:
    if layout_size(layout) != len(vals):
        return False
    i = 0
    for g in layout:
        n = GROUP_SIZE[g]
        if not _group_ok(g, vals[i:i + n], texts[i:i + n]):
            return False
        i += n
    return True


def _score(layout, texts) -> int:
    i = s = 0
    for g in layout:
        for k in range(GROUP_SIZE[g]):
            s += _decimals(texts[i + k]) == DECIMALS[g]
        i += GROUP_SIZE[g]
    return s


def _distance(layout, ref) -> int:
    return len(set(layout) ^ set(ref))


def infer_layouts(vals, texts) -> list:
    """All plausible layouts for one line, best first (see module doc)."""
    cands = []
    for mask in range(1, 1 << len(GROUPS)):
        layout = tuple(g for k, (g, _) in enumerate(GROUPS) if mask >> k & 1)
        if layout_size(layout) == len(vals) and layout_fits(layout, vals, texts):
            cands.append(layout)
    cands.sort(key=lambda lay: (-_score(lay, texts), _distance(lay, DEFAULT_LAYOUT), lay))
    return cands


def split_fields(line: str):
    """``'1, 2.50, -3'`` → ([1.0, 2.5, -3.0], ['1', '2.50', '-3']) or None if not numeric."""
    texts = [t.strip() for t in line.split(',')]
    vals = []
    for t in texts:
        if not t:
            return None
        try:
            v = float(t)
        except ValueError:
            return None
        if not math.isfinite(v):
            return None
        vals.append(v)
    return vals, texts


class RazorCsvParser:
    """Stock-firmware CSV line → :class:`ImuSample` (or ``None`` with a counted drop)."""

    RELEARN_AFTER = 20   # consecutive misfits of a learned layout before re-inferring

    def __init__(self, layout='auto', drops: DropCounter | None = None):
        self.fixed_layout = parse_layout(layout)
        self.drops = drops if drops is not None else DropCounter()
        self.messages = 0            # firmware text lines ("IMU rate set to 10 Hz", ...)
        self.last_message = ''
        self.layout: Optional[tuple] = self.fixed_layout
        self.ambiguous = False
        self._learned: dict = {}     # field count -> (layout, ambiguous)
        self._misfits = 0

    def reset(self) -> None:
        """New connection: the device (or its flash settings) may have changed."""
        self._learned.clear()
        self._misfits = 0
        self.layout = self.fixed_layout
        self.ambiguous = False

    def _layout_for(self, vals, texts):
        if self.fixed_layout is not None:
            if layout_size(self.fixed_layout) != len(vals):
                self.drops.add('field_count')
                return None
            if not layout_fits(self.fixed_layout, vals, texts):
                self.drops.add('implausible')
                return None
            return self.fixed_layout
        n = len(vals)
        known = self._learned.get(n)
        if known is not None:
            if layout_fits(known[0], vals, texts):
                self._misfits = 0
                self.layout, self.ambiguous = known
                return known[0]
            self._misfits += 1
            if self._misfits < self.RELEARN_AFTER:
                self.drops.add('implausible')
                return None
            self._misfits = 0
        cands = infer_layouts(vals, texts)
        if not cands:
            self.drops.add('unknown_layout')
            return None
        best = cands[0]
        amb = len(cands) > 1 and _score(cands[1], texts) == _score(best, texts) and \
            _distance(cands[1], DEFAULT_LAYOUT) == _distance(best, DEFAULT_LAYOUT)
        self._learned[n] = (best, amb)
        self.layout, self.ambiguous = best, amb
        return best

    def parse_line(self, line: str) -> Optional[ImuSample]:
        fields = split_fields(line)
        if fields is None:
            if any(c.isalpha() for c in line) and ',' not in line:
                self.messages += 1
                self.last_message = line.strip()[:120]
            else:
                self.drops.add('garbage')
            return None
        vals, texts = fields
        layout = self._layout_for(vals, texts)
        if layout is None:
            return None
        sample = ImuSample()
        i = 0
        for g in layout:
            v = vals[i:i + GROUP_SIZE[g]]
            i += GROUP_SIZE[g]
            if g == 'time':
                sample.device_time = v[0] * 1e-3
            elif g == 'accel':
                sample.linear_acceleration = tuple(a * STANDARD_GRAVITY for a in v)
            elif g == 'gyro':
                sample.angular_velocity = tuple(w * DEG for w in v)
            elif g == 'mag':
                sample.extras['magnetic_field_T'] = tuple(m * 1e-6 for m in v)
            elif g == 'quat':
                n = quat_norm(v)
                sample.orientation = tuple(c / n for c in v)
            elif g == 'euler':   # firmware order pitch, roll, yaw; pitch has the ×2 bug
                sample.extras['firmware_euler_deg'] = tuple(v)
            elif g == 'heading':
                sample.extras['heading_deg'] = v[0]
        return sample


class YprParser:
    """Older Razor AHRS firmware: ``#YPR=yaw,pitch,roll`` (degrees) → orientation only."""

    def __init__(self, drops: DropCounter | None = None):
        self.drops = drops if drops is not None else DropCounter()
        self.messages = 0
        self.last_message = ''
        self.layout = ('ypr',)
        self.ambiguous = False

    def reset(self) -> None:
        pass

    def parse_line(self, line: str) -> Optional[ImuSample]:
        s = line.strip()
        if not s.startswith('#YPR='):
            if s.startswith('#') and any(c.isalpha() for c in s[1:]) and ',' not in s:
                self.messages += 1          # e.g. '#SYNCH00' answers
                self.last_message = s[:120]
            else:
                self.drops.add('garbage')
            return None
        fields = split_fields(s[5:])
        if fields is None:
            self.drops.add('garbage')
            return None
        vals, _ = fields
        if len(vals) != 3:
            self.drops.add('field_count')
            return None
        if not all(-360.0 <= v <= 360.0 for v in vals):
            self.drops.add('implausible')
            return None
        yaw, pitch, roll = (v * DEG for v in vals)
        return ImuSample(orientation=quat_from_euler_zyx(yaw, pitch, roll),
                         extras={'ypr_deg': tuple(vals)})


class RazorSession:
    """Byte stream ↔ samples for one connection, plus the optional ``q`` toggle.

    ``link`` is anything with ``read() -> bytes`` and ``write(bytes)`` (a
    :class:`~free_drivers.serial_link.SerialLink` on the rig, a fake in tests).
    """

    default_baud = _BAUD
    STABLE_LINES = 10        # lines with one layout before acting on it
    TOGGLE_WAIT = 3.0        # s to wait for the quaternion after sending 'q'

    def __init__(self, fmt: str = 'csv', layout='auto', enable_quaternion: bool = True,
                 max_line: int = 512, logger=None, clock=None):
        import time
        if fmt not in ('csv', 'ypr'):
            raise ValueError(f"Razor format must be 'csv' (stock M0 firmware) or 'ypr', got {fmt!r}")
        self.fmt = fmt
        self.drops = DropCounter()
        self.framer = LineFramer(max_line=max_line, drops=self.drops)
        self.parser = RazorCsvParser(layout, self.drops) if fmt == 'csv' else YprParser(self.drops)
        self.enable_quaternion = bool(enable_quaternion) and fmt == 'csv'
        self.logger = logger
        self.clock = clock or time.monotonic
        self._stable = 0
        self._last_layout = None
        self._toggle_sent_at = None
        self._toggle_gave_up = False

    @classmethod
    def baud_for(cls, fmt: str) -> int:
        return _BAUD_YPR if fmt == 'ypr' else _BAUD

    def on_connect(self, link) -> None:
        self.framer.reset()
        self.parser.reset()
        self._stable = 0
        self._last_layout = None
        self._toggle_sent_at = None
        self._toggle_gave_up = False

    def poll(self, link) -> list:
        data = link.read()
        if not data:
            self._check_toggle_timeout()
            return []
        out = []
        for line in self.framer.feed(data):
            s = self.parser.parse_line(line)
            if s is not None:
                out.append(s)
                self._track_layout(link)
        self._check_toggle_timeout()
        return out

    def _track_layout(self, link) -> None:
        lay = self.parser.layout
        self._stable = self._stable + 1 if lay == self._last_layout else 1
        self._last_layout = lay
        if not self.enable_quaternion or lay is None or 'quat' in lay:
            if lay is not None and 'quat' in lay and self._toggle_sent_at is not None:
                self._log('info', 'Razor quaternion output enabled')
                self._toggle_sent_at = None
            return
        if self.parser.fixed_layout is not None or self._toggle_sent_at is not None or \
                self._toggle_gave_up or self.parser.ambiguous or self._stable < self.STABLE_LINES:
            return
        self._log('info', f'Razor layout {",".join(lay)} has no quaternion: sending "q" '
                          '(setting persists in the Razor flash)')
        link.write(TOGGLE_CHAR['quat'].encode())
        self._toggle_sent_at = self.clock()

    def _check_toggle_timeout(self) -> None:
        if self._toggle_sent_at is not None and self.clock() - self._toggle_sent_at > self.TOGGLE_WAIT:
            self._toggle_sent_at = None
            self._toggle_gave_up = True
            self._log('warning', 'Razor did not start sending quaternions after "q"; orientation '
                                 'stays unreported (check the firmware / send "q" by hand)')

    def _log(self, level, msg):
        if self.logger is not None:
            getattr(self.logger, level)(msg)

    def status(self) -> dict:
        lay = self.parser.layout
        return {'format': self.fmt,
                'layout': ','.join(lay) if lay else 'unknown',
                'layout_ambiguous': self.parser.ambiguous,
                'device_messages': self.parser.messages,
                'last_device_message': self.parser.last_message}
