"""Serial transport with unplug detection and reconnection with exponential back-off.

One :class:`SerialLink` per device.  ``read()`` never raises: an unplugged USB serial
device (or a closed pseudo-terminal) shows up as ``SerialException``/``OSError`` (EIO,
"device reports readiness to read but returned no data"), the link closes the port,
logs **once** per outage and reports ``connected == False``.  ``try_open()`` reopens it
no sooner than the back-off allows (``backoff_min`` doubling up to ``backoff_max``); the
back-off is reset only by :meth:`mark_healthy` (the driver calls it on the first valid
sample), so a device that opens but never answers keeps backing off.  The input buffer
is flushed on every open: nothing from before an outage is ever parsed.  No rclpy.
"""
from __future__ import annotations

import time


class SerialLink:
    def __init__(self, port: str, baudrate: int, *, read_timeout: float = 0.05,
                 write_timeout: float = 0.5, backoff_min: float = 0.2, backoff_max: float = 5.0,
                 logger=None, serial_factory=None, clock=time.monotonic, sleep=time.sleep,
                 exclusive: bool = True):
        if backoff_min <= 0 or backoff_max < backoff_min:
            raise ValueError('need 0 < backoff_min <= backoff_max')
        self.port_name = port
        self.baudrate = int(baudrate)
        self.read_timeout = float(read_timeout)
        self.write_timeout = float(write_timeout)
        self.backoff_min = float(backoff_min)
        self.backoff_max = float(backoff_max)
        self.logger = logger
        self.clock = clock
        self.sleep = sleep
        self.exclusive = exclusive
        if serial_factory is None:
            import serial
            serial_factory = serial.Serial
        self._factory = serial_factory
        self._port = None
        self._backoff = self.backoff_min
        self._next_attempt = 0.0
        self._outage_logged = False
        self._outage_started = None
        self._attempts = 0
        self.ever_connected = False
        self.opens = 0               # successful opens
        self.reconnects = 0          # successful opens after the first one
        self.disconnects = 0         # losses of an open port
        self.open_failures = 0
        self.last_error = ''

    # ------------------------------------------------------------------ state
    @property
    def connected(self) -> bool:
        return self._port is not None

    def seconds_until_attempt(self) -> float:
        return max(0.0, self._next_attempt - self.clock())

    def _log(self, level, msg):
        if self.logger is not None:
            getattr(self.logger, level)(msg)

    # ------------------------------------------------------------------ open / close
    def try_open(self) -> bool:
        """Open the port if the back-off allows; True when connected."""
        if self._port is not None:
            return True
        now = self.clock()
        if now < self._next_attempt:
            return False
        self._attempts += 1
        try:
            kwargs = dict(baudrate=self.baudrate, timeout=self.read_timeout,
                          write_timeout=self.write_timeout)
            if self.exclusive:
                kwargs['exclusive'] = True
            port = self._factory(self.port_name, **kwargs)
            port.reset_input_buffer()
        except Exception as exc:  # noqa: BLE001 - SerialException, OSError, ValueError …
            self.open_failures += 1
            self.last_error = f'{type(exc).__name__}: {exc}'
            if not self._outage_logged:
                self._outage_logged = True
                self._outage_started = now if self._outage_started is None else self._outage_started
                self._log('warning', f'cannot open {self.port_name}: {exc} — retrying with back-off '
                                     f'({self.backoff_min:g} s doubling to {self.backoff_max:g} s)')
            self._schedule_retry(now)
            return False
        self._port = port
        self.opens += 1
        if self.ever_connected:
            self.reconnects += 1
        if self._outage_logged or self.ever_connected:
            dt = now - self._outage_started if self._outage_started is not None else 0.0
            self._log('info', f'{"re" if self.ever_connected else ""}connected {self.port_name} '
                              f'after {self._attempts} attempt(s), {dt:.1f} s')
        else:
            self._log('info', f'opened {self.port_name} at {self.baudrate} baud')
        self.ever_connected = True
        self._outage_logged = False
        self._outage_started = None
        self._attempts = 0
        return True

    def _schedule_retry(self, now):
        self._next_attempt = now + self._backoff
        self._backoff = min(self._backoff * 2.0, self.backoff_max)

    def mark_healthy(self) -> None:
        """The device delivered valid data: the next outage starts from the minimum back-off."""
        self._backoff = self.backoff_min

    def fail(self, reason: str, log: bool = True) -> None:
        """Give up on the current connection (device lost or not answering) and back off."""
        now = self.clock()
        if self._port is not None:
            self.disconnects += 1
            self._close_port()
        self.last_error = reason
        if self._outage_started is None:
            self._outage_started = now
        if log and not self._outage_logged:
            self._outage_logged = True
            self._log('warning', f'lost {self.port_name}: {reason} — reconnecting with back-off '
                                 '(nothing is published until the device is back)')
        self._schedule_retry(now)

    def _close_port(self):
        port, self._port = self._port, None
        try:
            port.close()
        except Exception:  # noqa: BLE001 - the device is gone anyway
            pass

    def close(self) -> None:
        if self._port is not None:
            self._close_port()

    # ------------------------------------------------------------------ I/O
    def read(self) -> bytes:
        """Whatever arrived (waits up to ``read_timeout`` for the first byte); b'' if down."""
        port = self._port
        if port is None:
            return b''
        try:
            n = port.in_waiting
            data = port.read(n if n else 1)
            if n == 0 and data:
                more = port.in_waiting
                if more:
                    data += port.read(more)
            return bytes(data)
        except Exception as exc:  # noqa: BLE001 - SerialException / OSError (EIO) / TypeError
            self.fail(f'{type(exc).__name__}: {exc}')
            return b''

    def write(self, data: bytes, inter_char_delay: float = 0.0) -> bool:
        port = self._port
        if port is None:
            return False
        try:
            if inter_char_delay > 0:
                for i in range(len(data)):
                    port.write(data[i:i + 1])
                    port.flush()
                    self.sleep(inter_char_delay)
            else:
                port.write(data)
            return True
        except Exception as exc:  # noqa: BLE001
            self.fail(f'{type(exc).__name__}: {exc}')
            return False

    def flush_input(self) -> int:
        """Discard pending input; returns how many bytes were discarded."""
        port = self._port
        if port is None:
            return 0
        try:
            n = port.in_waiting
            port.reset_input_buffer()
            return int(n)
        except Exception as exc:  # noqa: BLE001
            self.fail(f'{type(exc).__name__}: {exc}')
            return 0

    def stats(self) -> dict:
        return {'connected': self.connected, 'opens': self.opens, 'reconnects': self.reconnects,
                'disconnects': self.disconnects, 'open_failures': self.open_failures,
                'last_error': self.last_error}
