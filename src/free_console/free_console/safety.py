"""Console safety logic (plain Python): vent-all latch, operate token, page-input checks.

The drivers stay the last word on safety (clamp to ``[0, p_max]``, watchdog, 0 V on exit);
this module only decides what the *console* lets an operator do:

* :class:`VentLatch` — vent-all latches: while latched every operate action that could
  pressurise a FREE (set-point, trajectory, experiment) is refused until an explicit re-arm.
* :class:`TokenGuard` — operate actions need the token the node printed at start when the
  page is served beyond localhost (constant-time compare).
* :func:`parse_number` — text from a number box → a finite float or a reason (never raises).
"""
from __future__ import annotations

import hmac
import ipaddress
import math
import secrets
import threading
import time


class Refused(Exception):
    """An operate action the console will not perform; ``str(exc)`` is shown on the page."""


class VentLatch:
    """Vent-all state shared by every page: latched until re-armed."""

    def __init__(self, clock=time.monotonic):
        self._clock = clock
        self._lock = threading.Lock()
        self.latched = False
        self.since: float | None = None
        self.by = ''
        self.count = 0

    def vent(self, by: str = '') -> bool:
        """Latch (idempotent); True if this call latched it."""
        with self._lock:
            if self.latched:
                return False
            self.latched, self.since, self.by = True, self._clock(), by
            self.count += 1
            return True

    def rearm(self) -> bool:
        with self._lock:
            was = self.latched
            self.latched, self.since, self.by = False, None, ''
            return was

    def check_may_pressurise(self, what: str) -> None:
        if self.latched:
            raise Refused(f'{what} refused: vent-all is latched (re-arm first)')


def is_loopback(host: str) -> bool:
    if host in ('localhost', ''):
        return host == 'localhost'
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


MIN_TOKEN = 12   # characters of a chosen token when served beyond loopback


def token_problem(bind: str, token: str) -> str:
    """Why ``token`` cannot guard a page served on ``bind`` ('' if it can, or none is needed)."""
    if is_loopback(bind) or not token or len(token) >= MIN_TOKEN:
        return ''
    return (f'a console served on {bind} (beyond localhost) needs a token of at least {MIN_TOKEN} '
            f'characters, got {len(token)} (leave --token out for a random one)')


class TokenGuard:
    """Operate actions require ``token`` unless the page is served on loopback only; beyond
    loopback there is always one (the given one, at least :data:`MIN_TOKEN` characters — a
    shorter one is refused with ValueError — else 128 random bits)."""

    def __init__(self, bind: str, token: str = ''):
        why = token_problem(bind, token)
        if why:
            raise ValueError(why)
        self.required = not is_loopback(bind)
        self.token = token or (secrets.token_urlsafe(16) if self.required else '')

    def check(self, offered: str | None, what: str = 'operate action') -> None:
        if not self.required:
            return
        if not offered:
            raise Refused(f'{what} refused: this console is served beyond localhost; '
                          'enter the token the console printed at start')
        if not hmac.compare_digest(str(offered).encode(), self.token.encode()):
            raise Refused(f'{what} refused: wrong token')


def parse_number(text, name: str, lo: float | None = None, hi: float | None = None) -> float:
    """A finite float from page input, else :class:`Refused` with the reason.

    ``lo``/``hi`` are the console's own limits (e.g. p_max ≤ the drivers' p_max); limits
    that belong to a node (gain ranges) are left to that node, whose refusal is shown."""
    if isinstance(text, bool) or text is None:
        raise Refused(f'{name}: a number is required')
    try:
        value = float(str(text).strip()) if not isinstance(text, (int, float)) else float(text)
    except ValueError:
        raise Refused(f'{name}: {str(text)!r} is not a number') from None
    if not math.isfinite(value):
        raise Refused(f'{name}: {value} is not a finite number')
    if lo is not None and value < lo:
        raise Refused(f'{name}: {value:g} is below {lo:g}')
    if hi is not None and value > hi:
        raise Refused(f'{name}: {value:g} is above {hi:g}')
    return value
