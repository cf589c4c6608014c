"""Common machinery of the pty device emulators (thread, plug state, fault injection)."""
from __future__ import annotations

import random
import threading
import time
from collections import Counter

from free_drivers.emulators.motion import StaticMotion
from free_drivers.emulators.pty_port import PtyPort


class DeviceEmulator:
    """Subclasses implement ``frame(t) -> bytes`` (streaming devices, called at ``rate``)
    and/or ``on_input(data) -> bytes`` (answers to what the driver wrote), ``on_plug()``
    (power-on state after a (re)plug) and optionally ``on_idle(now) -> bytes``.

    Faults: ``inject_garbage(n or bytes)`` sends junk before the next output;
    ``inject(fault, count)`` arms a device-specific fault for the next ``count`` frames or
    answers ('truncate', 'oversize', 'corrupt', and per device e.g. 'overrun').
    """

    name = 'device'
    streaming = True

    def __init__(self, link_path: str | None = None, rate: float = 100.0, motion=None, seed: int = 1):
        self.port = PtyPort(link_path)
        self.rate = float(rate)
        self.motion = motion if motion is not None else StaticMotion()
        self.rng = random.Random(seed)
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread = None
        self._garbage = bytearray()
        self._faults: Counter = Counter()
        self.plugged = False
        self.frames_sent = 0
        self.faults_done: Counter = Counter()
        self.received = bytearray()
        self.t_start = time.monotonic()

    # ------------------------------------------------------------------ control
    @property
    def path(self) -> str:
        return self.port.path

    def start(self) -> str:
        with self._lock:
            self.port.open()
            self.plugged = True
            self.on_plug()
        self._thread = threading.Thread(target=self._run, name=f'{self.name}-emulator', daemon=True)
        self._thread.start()
        return self.path

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        with self._lock:
            self.port.close()
            self.plugged = False

    def unplug(self) -> None:
        with self._lock:
            self.port.close()
            self.plugged = False

    def replug(self) -> str:
        with self._lock:
            self.port.open()
            self.plugged = True
            self.on_plug()
            return self.path

    def inject_garbage(self, data=64) -> None:
        if isinstance(data, int):
            data = bytes(self.rng.randrange(256) for _ in range(data))
        with self._lock:
            self._garbage += data

    def inject(self, fault: str, count: int = 1) -> None:
        with self._lock:
            self._faults[fault] += int(count)

    def take_fault(self, fault: str) -> bool:
        """Consume one armed ``fault`` (call with the lock held, i.e. from the hooks)."""
        if self._faults[fault] > 0:
            self._faults[fault] -= 1
            self.faults_done[fault] += 1
            return True
        return False

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.stop()

    # ------------------------------------------------------------------ hooks
    def on_plug(self) -> None:
        pass

    def on_input(self, data: bytes) -> bytes:
        return b''

    def on_idle(self, now: float) -> bytes:
        return b''

    def frame(self, t: float) -> bytes:
        return b''

    # ------------------------------------------------------------------ thread
    def _run(self):
        period = 1.0 / self.rate if self.rate > 0 else 0.05
        next_t = time.monotonic()
        while not self._stop.is_set():
            if not self.plugged:
                time.sleep(0.01)
                next_t = time.monotonic()
                continue
            timeout = max(0.0, next_t - time.monotonic()) if self.streaming else 0.02
            data = self.port.read(min(timeout, 0.05))
            out = bytearray()
            with self._lock:
                if not self.plugged:
                    continue
                if data:
                    self.received += data
                    out += self.on_input(data)
                now = time.monotonic()
                out += self.on_idle(now)
                if self.streaming and now >= next_t:
                    out += self.frame(now - self.t_start)
                    self.frames_sent += 1
                    next_t += period
                    if now - next_t > 0.5:
                        next_t = now + period
                if out and self._garbage:
                    out = self._garbage + out
                    self._garbage.clear()
                if out:
                    self.port.write(bytes(out))
