"""Independent bag reading for system tests: plain rosbags AnyReader + typestore.

Deliberately not the project's fast path (free_analysis.bag.reader), so the system tests check
the recorder's output with the reference reader.
"""
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def read_raw(bag: Path) -> dict:
    """{topic: [(log_time_ns, raw_bytes), ...]} in file order."""
    out = {}
    with AnyReader([Path(bag)], default_typestore=TYPESTORE) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, bytes(raw)))
    return out


def read_series(bag: Path, topic: str, field) -> tuple:
    """(t_s, values) for ``topic``, time from header.stamp; ``field(msg) -> float``."""
    ts, vs = [], []
    with AnyReader([Path(bag)], default_typestore=TYPESTORE) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        for conn, _t, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            ts.append(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)
            vs.append(field(msg))
    order = np.argsort(ts, kind='stable')
    return np.asarray(ts)[order], np.asarray(vs)[order]


def metadata(bag: Path) -> dict:
    import yaml
    return yaml.safe_load((Path(bag) / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
