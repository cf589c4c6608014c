"""A front end acknowledges every Ctrl-C, also the ones Python folds into one handler call.

CPython runs a signal's Python handler once for all deliveries that arrived before the main
thread got back to the interpreter loop; a front end busy in C code (or starved on a loaded
machine) would never say that the operator's second Ctrl-C was seen and ignored.  The
C-level handler's wakeup-fd byte is written per delivery (CPython ``Modules/signalmodule.c``,
``trip_signal``), which is what :class:`FrontEndSignals` counts.  No rclpy.
"""
from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import time

CHILD = textwrap.dedent('''
    import sys
    from free_bringup.graph.launcher import FrontEndSignals, Interrupted
    with FrontEndSignals(raising=True) as sigs:
        try:
            print('ready', flush=True)
            sum(range(int(sys.argv[1])))   # seconds in C: no Python handler runs meanwhile
            print('not interrupted', flush=True)
        except Interrupted as exc:
            print(f'interrupted by {exc}', flush=True)
''')


def _signal_child(*signals) -> tuple[str, str]:
    """Start :data:`CHILD`, send ``signals`` 0.3 s apart while it is in C code; its (stdout, stderr).

    The C call sums 5e7 integers per signal (1.4 s of CPU per signal on this 2-core machine,
    longer in wall time when loaded): the last signal, 0.3 s per signal after ``ready``, lands
    well inside it."""
    n = str(5 * 10 ** 7 * len(signals))
    p = subprocess.Popen([sys.executable, '-c', CHILD, n], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    try:
        assert p.stdout.readline().strip() == 'ready'
        for sig in signals:
            time.sleep(0.3)
            p.send_signal(sig)
        return p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()


def test_two_ctrl_c_during_c_code_are_both_acknowledged():
    out, err = _signal_child(signal.SIGINT, signal.SIGINT)
    assert 'interrupted by SIGINT' in out, out + err
    assert err.count('SIGINT ignored') == 1, err
    assert 'Traceback' not in err


def test_one_signal_is_not_reported_as_ignored():
    out, err = _signal_child(signal.SIGTERM)
    assert 'interrupted by SIGTERM' in out, out + err
    assert 'ignored' not in err, err
