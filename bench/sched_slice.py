"""EEVDF custom slice for normally scheduled threads (Linux >= 6.12): ``sched_setattr`` with
SCHED_OTHER and ``sched_runtime`` = the slice the thread asks for (0.1-100 ms; without it
the kernel's base slice, 1.4 ms on the bench VM).  A shorter slice lets a waking thread preempt the
running one sooner; the policy stays SCHED_OTHER (no real-time priority).  Python's
``os`` has no sched_setattr, hence ctypes (x86_64 syscall numbers).  A bench experiment
(``bench_realtime_loop.py --slice-us``), not used by the nodes."""
from __future__ import annotations

import ctypes
import os
import platform

_NR = {'x86_64': (314, 315), 'aarch64': (274, 275)}


class _Attr(ctypes.Structure):
    _fields_ = [('size', ctypes.c_uint32), ('sched_policy', ctypes.c_uint32), ('sched_flags', ctypes.c_uint64),
                ('sched_nice', ctypes.c_int32), ('sched_priority', ctypes.c_uint32),
                ('sched_runtime', ctypes.c_uint64), ('sched_deadline', ctypes.c_uint64),
                ('sched_period', ctypes.c_uint64), ('sched_util_min', ctypes.c_uint32),
                ('sched_util_max', ctypes.c_uint32)]


_libc = ctypes.CDLL(None, use_errno=True)


def _nr():
    try:
        return _NR[platform.machine()]
    except KeyError:
        raise OSError(f'sched_setattr: unknown syscall number on {platform.machine()}') from None


def get_slice_ns(tid: int = 0) -> tuple[int, int]:
    """(policy, sched_runtime ns) of a thread."""
    a = _Attr()
    if _libc.syscall(_nr()[1], tid, ctypes.byref(a), ctypes.sizeof(_Attr), 0) != 0:
        e = ctypes.get_errno()
        raise OSError(e, os.strerror(e))
    return a.sched_policy, a.sched_runtime


def set_slice_ns(tid: int, slice_ns: int, nice: int = 0) -> None:
    """SCHED_OTHER at ``nice`` with an EEVDF slice request of ``slice_ns`` for thread ``tid``."""
    a = _Attr(size=ctypes.sizeof(_Attr), sched_policy=0, sched_nice=nice, sched_runtime=int(slice_ns))
    if _libc.syscall(_nr()[0], tid, ctypes.byref(a), 0) != 0:
        e = ctypes.get_errno()
        raise OSError(e, os.strerror(e))


def set_process_slice(pid: int, slice_ns: int) -> int:
    """:func:`set_slice_ns` for every thread of ``pid``; returns how many were changed."""
    n = 0
    for tid in os.listdir(f'/proc/{pid}/task'):
        try:
            set_slice_ns(int(tid), slice_ns)
            n += 1
        except ProcessLookupError:
            pass
    return n
