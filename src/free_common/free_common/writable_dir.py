"""Proving that a directory can take a run's files before anything is written (plain Python).

:func:`check_writable_dir` creates the directory if needed and writes, syncs and removes a
probe file in it (root ignores permission bits; a read-only mount or a full disk does
not); :func:`check_free_space` refuses a disk with less room than asked for.  Each raises
the caller's ``error`` class with a one-line, user-facing message.

Why one piece: the launcher and the experiment runner check the run directory before any
node starts (``free_bringup.graph.preflight``), and the recorder checks its own bag
directory when it starts (``free_recording.recorder``); both must refuse the same
directories with the same words.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path

PROBE_BYTES = 4096   # B, written and fsync'ed into the probe file


def _probe_write(directory: Path, error: type[Exception]) -> None:
    probe = directory / f'.free-write-probe-{os.getpid()}'
    try:
        with open(probe, 'wb') as fh:
            fh.write(b'\0' * PROBE_BYTES)
            fh.flush()
            os.fsync(fh.fileno())
    except OSError as exc:
        raise error(f'cannot write to {directory}: {exc.strerror}') from exc
    finally:
        try:
            probe.unlink()
        except OSError:
            pass


def check_writable_dir(directory: Path, what: str = 'run directory', *, error: type[Exception]) -> None:
    """Create ``directory`` if needed and prove a file can be written into it; ``what``
    names it in the message of the ``error`` raised otherwise."""
    directory = Path(directory)
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise error(f'cannot create {what} {directory}: {exc.strerror or exc}') from exc
    if not os.access(directory, os.W_OK | os.X_OK):
        raise error(f'{what} {directory} is not writable')
    _probe_write(directory, error)   # root ignores permission bits; a read-only mount does not


def check_free_space(directory: Path, min_free_bytes: int, why: str, *, error: type[Exception]) -> int:
    """The free bytes under ``directory``; ``error`` when fewer than ``min_free_bytes``
    (``why``: where that minimum comes from, e.g. the parameter that sets it)."""
    free = shutil.disk_usage(directory).free
    if free < min_free_bytes:
        raise error(f'only {free / 1e6:.1f} MB free under {directory}; need at least '
                    f'{min_free_bytes / 1e6:.1f} MB ({why})')
    return free
