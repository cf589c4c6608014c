"""The live monitoring feed ``/free<i>/live``: the console's seven topics, decimated, in one message.

What for: the bench console (free_console) shows per FREE ``rotation``,
``reference``, ``pressure_cmd``, ``pressure``, ``extension``, ``controller/state`` and
``imu/data`` — seven topics at 500 Hz in the sim graph — but plots only 50 rows/s.
Sampling them through keep-last-1 best-effort subscriptions does not help: Fast DDS still
delivers every message to the console process (its SHM receive thread wakes per message),
measured ~40-50 µs of CPU per delivered message on the bench machine, i.e. 10-20 % of a
core for one FREE (3500 messages/s) — the intake alone over the console's 5 % budget.
rclpy 7.1.6 has no content-filtered topics and Fast DDS no time-based filter, so the only
fix is not to send the console 500 Hz streams at all.

How: the recorder already receives every message of these topics (the graphs record by
default).  It keeps a reference to the newest raw message of each source topic (one
assignment per message, :class:`ChannelFeed.latest`) and, at ``live_rate`` (50 Hz) and
only while ``/free<i>/live`` has a subscriber, builds one ``sensor_msgs/JointState`` from
those (:meth:`ChannelFeed.build_new`): ``name`` = :data:`contract.LIVE_FIELDS`,
``position`` = their values in SI units, ``header.stamp`` = the stamp of the newest source
sample.  A field whose source was never received, is malformed (counted in
:attr:`ChannelFeed.bad`, the field skipped), or whose newest sample is more than
:data:`contract.LIVE_MAX_AGE` (1 s, stamp time) older than the newest source sample, is
NaN.  Nothing new since the last build: nothing is published.

Pure Python on :mod:`free_common.cdr` (no rclpy): the unit tests feed it messages
serialized by rclpy.
"""
from __future__ import annotations

import math
import re
import struct

from free_common import contract
from free_common.cdr import (
    CdrError,
    JointStateEncoder,
    decode_fluid_pressure,
    decode_imu,
    decode_joint_state,
    decode_stamp,
)

NAN = math.nan
SOURCE_RE = re.compile(contract.LIVE_SOURCE_RE)
LIVE_TOPIC_RE = re.compile(contract.LIVE_TOPIC_RE)

# controller/state positions (free_control.loop.STATE_NAMES): p_term, i_term, d_term, feedforward; mode
STATE_TERMS = (2, 3, 4, 5, 9)


def _first_position(raw) -> tuple:
    pos = decode_joint_state(raw)[1]
    if not pos:
        raise CdrError('JointState without a position')
    return (pos[0],)


def _state_terms(raw) -> tuple:
    pos = decode_joint_state(raw)[1]
    if len(pos) <= max(STATE_TERMS):
        raise CdrError(f'controller/state with {len(pos)} positions')
    return tuple(pos[i] for i in STATE_TERMS)


def _pressure(raw) -> tuple:
    return (decode_fluid_pressure(raw)[2],)


def _quaternion(raw) -> tuple:
    return tuple(decode_imu(raw)[2])      # (w, x, y, z)


# source topic (relative name) -> (decoder raw -> values, first index in LIVE_FIELDS)
_DECODE = {
    contract.ROTATION: (_first_position, 'rotation'),
    contract.REFERENCE: (_first_position, 'reference'),
    contract.PRESSURE_CMD: (_pressure, 'pressure_cmd'),
    contract.PRESSURE: (_pressure, 'pressure'),
    contract.EXTENSION: (_first_position, 'extension'),
    contract.CONTROLLER_STATE: (_state_terms, 'p_term'),
    contract.IMU: (_quaternion, 'q_w'),
}
DECODERS = {src: (fn, contract.LIVE_FIELDS.index(first)) for src, (fn, first) in _DECODE.items()}
assert set(DECODERS) == set(contract.LIVE_SOURCES)


def source_of(topic: str) -> tuple[int, str] | None:
    """``(channel, source)`` of an absolute source topic of a live feed, e.g.
    ``/free2/controller/state`` → ``(2, 'controller/state')``; None for any other topic."""
    m = SOURCE_RE.match(topic)
    return (int(m.group(1)), m.group(2)) if m else None


def live_topic(channel: int) -> str:
    return f'{contract.channel_namespace(channel)}/{contract.LIVE}'


class ChannelFeed:
    """One channel's feed: :attr:`latest` (source → newest raw CDR, assigned by the
    recorder's write path) and the builder."""

    def __init__(self, max_age: float = contract.LIVE_MAX_AGE):
        self.latest: dict = {}
        self.max_age_ns = int(round(max_age * 1e9))
        self.bad = 0                          # malformed source messages (each counted once)
        self.built = 0
        self._encoder = JointStateEncoder(b'', contract.LIVE_FIELDS)
        self._used: dict = {}                 # source -> the raw message last built from
        self._bad_raw: dict = {}              # source -> the last raw message found malformed

    def build(self, latest: dict | None = None) -> bytes | None:
        """The JointState CDR of the newest samples in ``latest`` (default :attr:`latest`),
        or None when no source gave a valid sample."""
        latest = dict(self.latest if latest is None else latest)   # a snapshot: writers go on
        values = [NAN] * len(contract.LIVE_FIELDS)
        got = []
        for src, (decode, first) in DECODERS.items():
            raw = latest.get(src)
            if raw is None:
                continue
            try:
                sec, nsec = decode_stamp(raw)
                vals = decode(raw)
            except (CdrError, struct.error, ValueError, IndexError, TypeError):
                if raw is not self._bad_raw.get(src):
                    self._bad_raw[src] = raw
                    self.bad += 1
                continue
            got.append((sec * 1_000_000_000 + nsec, sec, nsec, first, vals))
        self._used = latest
        if not got:
            return None
        newest = max(got, key=lambda g: g[0])
        for t_ns, _s, _n, first, vals in got:
            if newest[0] - t_ns <= self.max_age_ns:
                values[first:first + len(vals)] = vals
        self.built += 1
        return self._encoder.encode(newest[1], newest[2], position=values)

    def build_new(self) -> bytes | None:
        """:meth:`build`, or None when no source has a new message since the last build."""
        latest = self.latest
        used = self._used
        if all(latest.get(src) is used.get(src) for src in DECODERS):
            return None
        return self.build()
