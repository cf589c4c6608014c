"""The shared rosbags typestore (ROS 2 Jazzy) and registration of types from a bag's schemas."""
from __future__ import annotations

from free_analysis.bag.data import Conn

_TYPESTORE = None


def typestore():
    global _TYPESTORE
    if _TYPESTORE is None:
        from rosbags.typesys import Stores, get_typestore
        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


def ensure_type(ts, conn: Conn) -> bool:
    """Make sure ``conn.msgtype`` is known to the typestore (register from the bag's schema)."""
    if conn.msgtype in ts.fielddefs:
        return True
    if not conn.msgdef:
        return False
    try:
        from rosbags.typesys import get_types_from_idl, get_types_from_msg
        if conn.msgdef_encoding in ('ros2idl', 'omgidl'):
            types = get_types_from_idl(conn.msgdef)
        else:
            types = get_types_from_msg(conn.msgdef, conn.msgtype)
        ts.register(types)
    except Exception:  # noqa: BLE001 - unknown/odd schema: caller reports
        return False
    return conn.msgtype in ts.fielddefs
