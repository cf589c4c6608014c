"""Helpers shared by the bench scripts: a private ROS domain, process CPU, percentiles,
and the machine-readable figure lines that ``run_all.py`` collects into docs/benchmarks.md."""
from __future__ import annotations

import json
import math
import os
import tempfile

FIGURE_PREFIX = 'FIGURE\t'


def figure(key: str, label: str, value, unit: str = '', *, digits: int = 2, target: tuple | None = None) -> None:
    """Print one figure as a machine-readable line, beside the script's human output.

    The line is ``FIGURE<TAB>{json}`` with the fields ``key`` (unique within a ``./free
    bench`` run: it names the case, e.g. ``rt.500.sample.fifo50.on_time``), ``label`` (what
    it is, in words), ``value`` (a number, or null when not measured), ``unit``, ``digits``
    (decimals to show) and, when the figure has one, ``target`` = ``[op, bound]`` with op one
    of ``>=``, ``<=``, ``==``.  ``run_all.py`` parses these lines; which figures become rows of
    the table and which ones are their peers is decided there (``TABLE``).
    """
    v = None if value is None or (isinstance(value, float) and not math.isfinite(value)) else value
    rec = {'key': key, 'label': label, 'value': v, 'unit': unit, 'digits': digits}
    if target is not None:
        rec['target'] = [target[0], target[1]]
    print(FIGURE_PREFIX + json.dumps(rec, ensure_ascii=False), flush=True)

_DOMAIN_DIR = os.path.join(tempfile.gettempdir(), 'free-bench-domains')   # same locks as the tests


def allocate_domain() -> tuple[int, str]:
    """A ROS_DOMAIN_ID no concurrent test or bench uses (lock file), and its lock path."""
    os.makedirs(_DOMAIN_DIR, exist_ok=True)
    start = (os.getpid() * 7) % 100
    for k in range(100):
        dom = 1 + (start + k) % 100
        path = os.path.join(_DOMAIN_DIR, str(dom))
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            try:
                pid = int(open(path).read().strip() or 0)
                os.kill(pid, 0)
                continue
            except (ValueError, ProcessLookupError, PermissionError):
                try:
                    os.unlink(path)
                except FileNotFoundError:
                    pass
                continue
        os.write(fd, str(os.getpid()).encode())
        os.close(fd)
        return dom, path
    raise RuntimeError('no free ROS_DOMAIN_ID')


class DomainEnv:
    """Context manager: os.environ gets a private ROS_DOMAIN_ID and localhost discovery."""

    def __enter__(self):
        self.dom, self._path = allocate_domain()
        self._old = {k: os.environ.get(k) for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')}
        os.environ['ROS_DOMAIN_ID'] = str(self.dom)
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        return self

    def __exit__(self, *exc):
        for k, v in self._old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        try:
            os.unlink(self._path)
        except FileNotFoundError:
            pass


CLK_TCK = os.sysconf('SC_CLK_TCK')


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process, s (/proc/<pid>/stat fields 14, 15)."""
    with open(f'/proc/{pid}/stat') as fh:
        fields = fh.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def percentile(sorted_values, q: float) -> float:
    if not sorted_values:
        return float('nan')
    i = min(len(sorted_values) - 1, max(0, int(round(q / 100.0 * (len(sorted_values) - 1)))))
    return sorted_values[i]


def loadavg() -> str:
    a = os.getloadavg()
    return f'{a[0]:.2f} {a[1]:.2f} {a[2]:.2f}'
