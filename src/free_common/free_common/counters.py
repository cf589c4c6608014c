"""Drop / event counters: every bad byte, line or frame is counted by reason, never raised."""
from __future__ import annotations

from collections import Counter


class DropCounter:
    """Counts dropped input by reason (``garbage``, ``partial``, ``oversized``, ...).

    ``total`` is the sum over reasons; ``as_dict()`` is what the diagnostics publish.
    """

    def __init__(self):
        self._c: Counter = Counter()

    def add(self, reason: str, n: int = 1) -> None:
        if n:
            self._c[reason] += int(n)

    def __getitem__(self, reason: str) -> int:
        return self._c.get(reason, 0)

    # dict.copy is one C call under the GIL: safe while a reader thread adds reasons
    @property
    def total(self) -> int:
        return sum(dict.copy(self._c).values())

    def as_dict(self) -> dict:
        return dict(sorted(dict.copy(self._c).items()))

    def merge(self, other: 'DropCounter') -> None:
        self._c.update(other._c)

    def __repr__(self) -> str:
        return f'DropCounter({self.as_dict()})'
