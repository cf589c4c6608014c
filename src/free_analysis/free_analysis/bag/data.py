"""What the bag reader returns: :class:`TopicData`, :class:`BagData`, and :class:`Conn`
(one connection/topic of a bag, as the storage scanners report it).  No rclpy."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from free_common.contract import channel_namespace


class BagError(Exception):
    """A bag (or a path) that cannot be read; the message says why and what to do."""


@dataclass
class TopicData:
    topic: str
    msgtype: str
    t: np.ndarray                     # s, float64 (time base)
    log_time: np.ndarray              # ns, int64
    stamp: np.ndarray | None = None   # ns, int64 (header.stamp) or None
    columns: dict = field(default_factory=dict)
    strings: dict = field(default_factory=dict)   # constant string fields (frame_id, names, ...)
    messages: list | None = None      # typestore objects, only for types decoded per message
    time_source: str = 'log'          # 'header' or 'log'

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def __getitem__(self, key: str) -> np.ndarray:
        try:
            return self.columns[key]
        except KeyError:
            raise KeyError(f'{self.topic}: no column {key!r}; columns: {", ".join(self.columns)}') from None

    def __contains__(self, key) -> bool:
        return key in self.columns

    def get(self, key: str, default=None):
        return self.columns.get(key, default)


class BagData(dict):
    """``topic -> TopicData`` plus what is known about the bag as a whole."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.path: Path | None = None
        self.storage: str = ''
        self.custom_data: dict = {}
        self.meta: dict = {}              # parsed custom_data['free_bench'] (run metadata)
        self.warnings: list[str] = []
        self.truncated: bool = False
        self.connections: dict = {}       # topic -> msgtype (all topics in the bag)
        self.counts: dict = {}            # topic -> message count in the bag

    @property
    def namespace(self) -> str:
        ch = self.meta.get('channel', 0) if isinstance(self.meta, dict) else 0
        try:
            return channel_namespace(ch)
        except (TypeError, ValueError):
            return channel_namespace(0)

    def topic(self, name: str) -> TopicData | None:
        """Look a topic up by absolute name or name relative to the run's channel namespace."""
        if name in self:
            return self[name]
        full = f'{self.namespace}/{name.lstrip("/")}'
        return self.get(full)

    def start_time(self) -> float:
        """Earliest time-base value over all topics (s); 0.0 for an empty bag."""
        firsts = [td.t[0] for td in self.values() if len(td)]
        return float(min(firsts)) if firsts else 0.0


@dataclass
class Conn:
    id: int
    topic: str
    msgtype: str
    msgdef_encoding: str = ''
    msgdef: str = ''
    encoding: str = 'cdr'
    qos: str = ''
    count: int = 0
