"""SparkFun 9DoF Razor IMU M0 (SEN-14001) stock firmware CSV, and Razor AHRS ``#YPR=``.

**M0 stock firmware** (sparkfun/9DOF_Razor_IMU ``Firmware/_9DoF_Razor_M0_Firmware``:
``config.h``, ``logIMUData()``, ``parseSerialInput()``, ``initLoggingParams()``): 115200
baud, one line per DMP sample ``v1, v2, ...\\r\\n`` with the enabled groups in the fixed
order

    time(ms) · ax ay az (g) · gx gy gz (dps) · mx my mz (µT) · qw qx qy qz ·
    pitch roll yaw (deg, 0–360, pitch ×2 bug) · heading (deg)

``time`` is the sample's own millisecond timestamp (``imu.time``, set from the DMP FIFO
read in SparkFunMPU9250-DMP ``dmpUpdateFifo``).  Calculated values print with
``String(float)`` (2 decimals), the quaternion with 4; in raw mode (``c``) accel, gyro,
mag and quaternion print as integers.  Single characters toggle a group (``t a g m q e
h``), ``c`` raw/calculated, space pauses the serial log, ``r`` steps the rate 1 → 10 →
… → 100 → 1 Hz and answers ``IMU rate set to N Hz``; nothing else is acknowledged, and
**every toggle is stored in flash** and survives power cycles.

The column count does not identify the groups (72 of the 127 combinations share their
count with another one), so the layout is never guessed.  Either

* ``layout`` is given (the user states what the device prints; nothing is written to
  it; lines with another field count are dropped), or
* ``layout='auto'``: at connect :class:`RazorSession` *finds out* — each group's
  character is sent once and the change of the field count (± the group's size) tells
  whether it was on; it is sent again when that state is not the wanted one
  (``groups``).  Raw mode (integers where calculated values print decimals) is switched
  back with ``c``, a paused device (no lines at all) is resumed with a space, the rate
  is stepped with ``r`` until the firmware's own answer names the wanted ``rate``.  Each
  step is logged in plain words; a device that does not react is an init error.

The DMP quaternion is the 6-axis one (``DMP_FEATURE_6X_LP_QUAT`` in ``initIMU()``): no
magnetometer, its yaw is zero wherever the board was at power-on — a **relative**
heading (``relative_heading``).  The firmware's Euler pitch has a ×2 bug
(``computeEulerAngles``: ``pitch = asin(t2) * 2``), so orientation is the quaternion.

**Razor AHRS firmware** (Razor-AHRS/razor-9dof-ahrs ``Razor_AHRS.ino``, ``Output.ino``):
57600 baud, ``#YPR=yaw,pitch,roll`` (deg) and, in the ROS ``razor_imu_9dof`` fork's
``#ox`` mode, ``#YPRAG=yaw,pitch,roll,ax,ay,az,gx,gy,gz`` (``Accel_Vector``: the
*negated* acceleration — gravity at rest — in units of ``GRAVITY`` = 256 per g;
``Gyro_Vector`` in rad/s).  Axes: "X axis pointing forward, Y axis pointing to the
right and Z axis pointing down; positive yaw clockwise, roll right wing down, pitch nose
up; first yaw then pitch then roll" — NED / FRD.  :class:`YprParser` publishes ENU / FLU
(REP 103): q_ENU←FLU = q_ENU←NED · q_NED←FRD(yaw, pitch, roll) · q_FRD←FLU; rates and
accelerations are mapped FRD → FLU (y, z negated).  Heading is magnetic (absolute).
No rclpy here.
"""
from __future__ import annotations

import math
import statistics
import time as _time
from typing import Optional

from free_common.counters import DropCounter
from free_common.imu_types import ImuSample, quat_from_euler_zyx, quat_multiply, quat_norm
from free_common.units import DEG, STANDARD_GRAVITY
from free_drivers.device_clock import DeviceClock
from free_drivers.line_framer import LineFramer

GROUPS = (('time', 1), ('accel', 3), ('gyro', 3), ('mag', 3), ('quat', 4), ('euler', 3),
          ('heading', 1))
GROUP_SIZE = dict(GROUPS)
# config.h "Serial Commands"
TOGGLE_CHAR = {'time': 't', 'accel': 'a', 'gyro': 'g', 'mag': 'm', 'quat': 'q', 'euler': 'e',
               'heading': 'h'}
CALC_CHAR = 'c'
PAUSE_CHAR = ' '
RATE_CHAR = 'r'
RATE_STEPS = (1,) + tuple(range(10, 101, 10))      # parseSerialInput SET_LOG_RATE
DEFAULT_LAYOUT = ('time', 'accel', 'gyro', 'mag')  # config.h ENABLE_*_LOG defaults
DEFAULT_GROUPS = ('time', 'accel', 'gyro', 'quat')
RAW_GROUPS = ('accel', 'gyro', 'mag', 'quat')      # integers in raw mode (logIMUData)
_BAUD = 115200                                     # config.h SERIAL_BAUD_RATE
_BAUD_YPR = 57600                                  # Razor_AHRS.ino OUTPUT__BAUD_RATE
AHRS_GRAVITY = 256.0                               # Razor_AHRS.ino GRAVITY: 1 g
# frame changes (REP 103): q_ENU←NED = 180° about (x+y)/√2, q_FRD←FLU = 180° about x
_S = math.sqrt(0.5)
Q_ENU_NED = (0.0, _S, _S, 0.0)
Q_FRD_FLU = (0.0, 1.0, 0.0, 0.0)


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


def is_raw_mode(layout, texts) -> Optional[bool]:
    """True if the raw-mode groups print integers, False if decimals, None if none enabled."""
    i = 0
    verdict = None
    for g in layout:
        n = GROUP_SIZE[g]
        if g in RAW_GROUPS:
            verdict = all('.' not in t for t in texts[i:i + n])
            if verdict is False:
                return False
        i += n
    return verdict


class RazorCsvParser:
    """Stock-firmware CSV line of a *known* layout → :class:`ImuSample` (or a counted drop)."""

    def __init__(self, layout, drops: DropCounter | None = None):
        self.layout = parse_layout(layout)
        if self.layout is None:
            raise ValueError('RazorCsvParser needs the layout (the column count does not identify it)')
        self.drops = drops if drops is not None else DropCounter()
        self.messages = 0            # firmware text lines ("IMU rate set to 10 Hz", ...)
        self.last_message = ''
        self.last_field_count = None
        self.last_raw = False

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
        self.last_field_count = len(vals)
        if len(vals) != layout_size(self.layout):
            self.drops.add('field_count')
            return None
        self.last_raw = bool(is_raw_mode(self.layout, texts))
        if self.last_raw:
            self.drops.add('raw_mode')
            return None
        sample = ImuSample()
        i = 0
        for g in self.layout:
            v = vals[i:i + GROUP_SIZE[g]]
            i += GROUP_SIZE[g]
            if g == 'time':
                if '.' in texts[0] or v[0] < 0:
                    self.drops.add('implausible')
                    return None
                sample.device_time = v[0] * 1e-3
            elif g == 'accel':
                sample.linear_acceleration = tuple(a * STANDARD_GRAVITY for a in v)
            elif g == 'gyro':
                sample.angular_velocity = tuple(w * DEG for w in v)
            elif g == 'mag':
                sample.extras['magnetic_field_T'] = tuple(m * 1e-6 for m in v)
            elif g == 'quat':
                n = quat_norm(v)
                if abs(n - 1.0) > 0.1:
                    self.drops.add('implausible')
                    return None
                sample.orientation = tuple(c / n for c in v)
            elif g == 'euler':   # firmware order pitch, roll, yaw; pitch has the ×2 bug
                sample.extras['firmware_euler_deg'] = tuple(v)
            elif g == 'heading':
                sample.extras['heading_deg'] = v[0]
        return sample


def ned_frd_to_enu_flu(q_ned_frd):
    """Orientation of an FRD body in NED → of the FLU body in ENU (REP 103)."""
    return quat_multiply(quat_multiply(Q_ENU_NED, q_ned_frd), Q_FRD_FLU)


def frd_to_flu(v):
    return (v[0], -v[1], -v[2])


class YprParser:
    """Razor AHRS ``#YPR=yaw,pitch,roll`` / ``#YPRAG=y,p,r,ax,ay,az,gx,gy,gz`` → ENU/FLU sample."""

    def __init__(self, drops: DropCounter | None = None):
        self.drops = drops if drops is not None else DropCounter()
        self.messages = 0
        self.last_message = ''

    def parse_line(self, line: str) -> Optional[ImuSample]:
        s = line.strip()
        if s.startswith('#YPRAG='):
            body, want = s[7:], 9
        elif s.startswith('#YPR='):
            body, want = s[5:], 3
        else:
            if s.startswith('#') and any(c.isalpha() for c in s[1:]) and ',' not in s:
                self.messages += 1          # e.g. '#SYNCH00' answers
                self.last_message = s[:120]
            else:
                self.drops.add('garbage')
            return None
        fields = split_fields(body)
        if fields is None:
            self.drops.add('garbage')
            return None
        vals, _ = fields
        if len(vals) != want:
            self.drops.add('field_count')
            return None
        if not all(-360.0 <= v <= 360.0 for v in vals[:3]):
            self.drops.add('implausible')
            return None
        yaw, pitch, roll = (v * DEG for v in vals[:3])
        sample = ImuSample(orientation=ned_frd_to_enu_flu(quat_from_euler_zyx(yaw, pitch, roll)),
                           extras={'ypr_ned_deg': tuple(vals[:3])})
        if want == 9:
            # Accel_Vector is the negated specific force (= gravity at rest), 256 per g
            f_frd = tuple(-a * STANDARD_GRAVITY / AHRS_GRAVITY for a in vals[3:6])
            sample.linear_acceleration = frd_to_flu(f_frd)
            sample.angular_velocity = frd_to_flu(tuple(vals[6:9]))        # rad/s
        return sample


class RazorInitError(RuntimeError):
    """The Razor did not come into a known state; the message says what it was doing."""


class RazorSession:
    """Byte stream ↔ samples for one connection; for ``layout='auto'`` the connect-time
    probe described in the module doc.  ``link``: ``read() -> bytes``, ``write(bytes)``."""

    default_baud = _BAUD
    QUIET_S = 2.5            # > two periods at the slowest rate (1 Hz)
    MISFIT_LIMIT = 50        # consecutive lines of another field count → re-probe

    def __init__(self, fmt: str = 'csv', layout='auto', groups=DEFAULT_GROUPS, rate: int = 0,
                 max_line: int = 512, logger=None, clock=None, max_drift: float = 500e-6):
        if fmt not in ('csv', 'ypr'):
            raise ValueError(f"Razor format must be 'csv' (stock M0 firmware) or 'ypr', got {fmt!r}")
        self.fmt = fmt
        self.fixed_layout = parse_layout(layout)
        self.wanted = parse_layout(groups) if fmt == 'csv' else None
        if fmt == 'csv' and not self.wanted:
            raise ValueError('Razor groups must name at least one group')
        rate = int(rate)
        if rate and rate not in RATE_STEPS:
            raise ValueError(f'Razor M0 rates are {RATE_STEPS} Hz (the r command), got {rate}')
        self.rate = rate
        self.drops = DropCounter()
        self.framer = LineFramer(max_line=max_line, drops=self.drops)
        self.logger = logger
        self.clock = clock or _time.monotonic
        self.device_clock = DeviceClock(max_drift=max_drift)
        self.layout = self.fixed_layout if fmt == 'csv' else ('ypr',)
        self.parser = None
        self.ypr = YprParser(self.drops)
        self.state = 'not connected'
        self.toggles_sent = 0
        self.duplicates = 0
        self._misfits = 0
        self._last_dev_t = None
        self._dev_dts: list = []
        self._rate_warned = False
        self._pending: list = []       # lines read during init, parsed by the first poll
        self._stale_hint = ''

    @property
    def relative_heading(self) -> bool:
        return self.fmt == 'csv'

    @property
    def heading_reference(self) -> str:
        if self.fmt == 'ypr':
            return 'absolute (magnetic north, Razor AHRS DCM with magnetometer)'
        return 'relative (MPU-9250 DMP 6-axis quaternion: yaw 0 at power-on, no magnetometer)'

    @classmethod
    def baud_for(cls, fmt: str) -> int:
        return _BAUD_YPR if fmt == 'ypr' else _BAUD

    def _log(self, level, msg):
        if self.logger is not None:
            getattr(self.logger, level)(msg)

    # ------------------------------------------------------------------ connect
    def on_connect(self, link) -> None:
        self.framer.reset()
        self.device_clock.reset()
        self._misfits = 0
        self._last_dev_t = None
        self._dev_dts.clear()
        self._pending = []
        self._rate_warned = False
        if self.fmt == 'ypr':
            self.state = 'streaming'
            return
        if self.fixed_layout is not None:
            self.layout = self.fixed_layout
            self.parser = RazorCsvParser(self.layout, self.drops)
            self.state = 'streaming (layout from the parameter; nothing written to the device)'
            return
        self.layout = None
        self.parser = None
        self.state = 'probing'
        n = self._first_count(link)
        current = {}
        for g, size in GROUPS:
            n_new = self._toggle_and_count(link, g, n, (n + size, n - size))
            current[g] = n_new > n
            n = n_new
            if current[g] != (g in self.wanted):
                n = self._toggle_and_count(link, g, n, (n - size if current[g] else n + size,))
                current[g] = not current[g]
        self.layout = tuple(g for g, _ in GROUPS if current[g])
        if self.layout != self.wanted:          # cannot happen unless the device misbehaves
            raise RazorInitError(f'Razor layout ended as {",".join(self.layout)}, wanted '
                                 f'{",".join(self.wanted)}')
        self.parser = RazorCsvParser(self.layout, self.drops)
        texts = self._a_line(link, layout_size(self.layout))
        if is_raw_mode(self.layout, texts):
            self._log('warning', 'Razor is in raw mode (integers; the c setting is kept in its flash): '
                                 'sending "c" for calculated SI-convertible values')
            self._send(link, CALC_CHAR)
            end = self.clock() + self.QUIET_S * 2
            while not (is_raw_mode(self.layout, texts) is False):
                if self.clock() > end:
                    raise RazorInitError('Razor still prints raw integers after "c"')
                texts = self._a_line(link, layout_size(self.layout))
        if self.rate:
            self._set_rate(link)
        self.state = 'streaming'
        self._log('info', f'Razor M0 layout {",".join(self.layout)} (found by toggling; stored in its '
                          f'flash), calculated values{f", {self.rate} Hz" if self.rate else ""}; '
                          'heading is relative to the power-on yaw')

    def _send(self, link, ch: str) -> None:
        link.write(ch.encode('ascii'))
        self.toggles_sent += 1

    def _lines(self, link, timeout: float):
        """Numeric field lists (as text) and messages arriving within ``timeout``."""
        end = self.clock() + timeout
        while self.clock() < end:
            if not getattr(link, 'connected', True):
                raise RazorInitError('serial link lost while configuring the Razor')
            data = link.read()
            if not data:
                continue
            for line in self.framer.feed(data):
                f = split_fields(line)
                if f is not None:
                    yield 'data', f[1]
                elif any(c.isalpha() for c in line):
                    yield 'text', line.strip()
            if self.clock() >= end:
                return

    def _first_count(self, link) -> int:
        for _ in self._lines(link, self.QUIET_S):
            return self._stable_count(link)
        self._log('warning', f'Razor sent no line for {self.QUIET_S:g} s: its serial log is paused '
                             '(space; kept in flash) — sending a space to resume')
        self._send(link, PAUSE_CHAR)
        for _ in self._lines(link, self.QUIET_S):
            return self._stable_count(link)
        self._send(link, PAUSE_CHAR)          # undo: it was not paused
        raise RazorInitError('Razor sends nothing on this port (not even after a space toggled '
                             'its pause): wrong port or baud, or all groups are off')

    def _stable_count(self, link) -> int:
        last = None
        for kind, texts in self._lines(link, self.QUIET_S * 2):
            if kind != 'data':
                continue
            if len(texts) == last:
                return last
            last = len(texts)
        raise RazorInitError('Razor lines do not have a stable field count')

    def _toggle_and_count(self, link, group, n, expect) -> int:
        self._send(link, TOGGLE_CHAR[group])
        others = 0
        for kind, texts in self._lines(link, self.QUIET_S * 2):
            if kind == 'data' and len(texts) in expect:
                return len(texts)
            others += kind == 'data'
        if 0 in expect and others <= 2:       # every group off: the firmware prints nothing
            return 0
        raise RazorInitError(f'Razor did not react to "{TOGGLE_CHAR[group]}" ({group}): lines kept '
                             f'{n} fields — not the stock M0 firmware?')

    def _a_line(self, link, n):
        for kind, texts in self._lines(link, self.QUIET_S * 2):
            if kind == 'data' and len(texts) == n:
                return texts
        raise RazorInitError(f'Razor stopped sending {n}-field lines')

    def _set_rate(self, link) -> None:
        for _ in range(len(RATE_STEPS) + 1):
            self._send(link, RATE_CHAR)
            for kind, text in self._lines(link, self.QUIET_S):
                if kind == 'text' and text.startswith('IMU rate set to'):
                    if text == f'IMU rate set to {self.rate} Hz':
                        self._log('info', f'Razor: "{text}"')
                        return
                    break
        raise RazorInitError(f'Razor rate could not be set to {self.rate} Hz with "r"')

    # ------------------------------------------------------------------ streaming
    def poll(self, link) -> list:
        data = link.read()
        if not data:
            return []
        rx = self.clock()
        out = []
        for line in self.framer.feed(data):
            s = self._parse(line)
            if s is None:
                continue
            if s.device_time is not None:
                if self._last_dev_t is not None:
                    dt = s.device_time - self._last_dev_t
                    if dt == 0:
                        self.duplicates += 1
                        continue
                    if 0 < dt < 5.0:
                        self._dev_dts.append(dt)
                        del self._dev_dts[:-200]
                self._last_dev_t = s.device_time
                s.host_time = self.device_clock.host_time(s.device_time, rx)
            out.append(s)
        self._check_rate()
        return out

    def _parse(self, line):
        if self.fmt == 'ypr':
            return self.ypr.parse_line(line)
        s = self.parser.parse_line(line)
        if s is not None:
            self._misfits = 0
            self._stale_hint = ''
            return s
        p = self.parser
        if p.last_raw:
            self._stale_hint = 'the Razor prints raw integers (c toggled): reconnect to switch it back'
        elif p.last_field_count is not None and p.last_field_count != layout_size(self.layout):
            self._misfits += 1
            self._stale_hint = (f'Razor lines have {p.last_field_count} fields, the layout '
                                f'{",".join(self.layout)} has {layout_size(self.layout)}')
        return None

    def _check_rate(self) -> None:
        if not self.rate or self._rate_warned or len(self._dev_dts) < 50:
            return
        got = 1.0 / statistics.median(self._dev_dts)
        if abs(got - self.rate) > 0.2 * self.rate:
            self._rate_warned = True
            self._log('warning', f'Razor samples are {got:.0f} Hz by its own clock, rate is {self.rate} Hz')

    def needs_reconnect(self) -> str:
        """Non-empty reason when the device changed under us (layout no longer fits)."""
        if self.fmt == 'csv' and self.fixed_layout is None and self._misfits >= self.MISFIT_LIMIT:
            return self._stale_hint + ' — re-probing the layout'
        return ''

    def silence_hint(self) -> str:
        return self._stale_hint or ('Razor logging paused (space) or stopped?' if self.fmt == 'csv' else '')

    def status(self) -> dict:
        d = {'format': self.fmt, 'state': self.state,
             'layout': ','.join(self.layout) if self.layout else 'unknown',
             'toggles_sent': self.toggles_sent, 'duplicates': self.duplicates,
             'device_clock_resets': self.device_clock.resets}
        if self._dev_dts:
            d['device_rate_hz'] = round(1.0 / statistics.median(self._dev_dts), 1)
        p = self.parser if self.fmt == 'csv' else self.ypr
        if p is not None:
            d['device_messages'] = p.messages
            d['last_device_message'] = p.last_message
        return d
