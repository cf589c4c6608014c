"""Helpers shared by the bench scripts: a private ROS domain, process CPU, percentiles."""
from __future__ import annotations

import os
import tempfile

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
