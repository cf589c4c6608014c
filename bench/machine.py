"""One line describing the machine a benchmark ran on."""
import os
import platform


def machine_line() -> str:
    cpu = 'unknown cpu'
    try:
        for line in open('/proc/cpuinfo'):
            if line.startswith('model name'):
                cpu = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    load = os.getloadavg()[0] if hasattr(os, 'getloadavg') else float('nan')
    return (f'machine: {os.cpu_count()} cores, {cpu}, Python {platform.python_version()}, '
            f'load avg {load:.2f}')
