"""Run-directory checks before anything is launched (no rclpy).

A full disk or an unwritable run directory must be a clear error *before* an experiment
starts, not a dead recorder after it.  The recorder checks its own ``bag_path`` at start
(``free_recording.recorder.check_output_dir``); the launcher and the experiment runner check the run
directory first (:func:`preflight`), so the user sees one line before any node starts.  Both
go through :mod:`free_common.writable_dir`.
"""
from __future__ import annotations

import os
from pathlib import Path

from free_common.writable_dir import check_free_space, check_writable_dir

# Bytes per recorded message incl. MCAP/sqlite3 overhead, generous (Imu ≈ 330 B, others 80-200 B).
BYTES_PER_MESSAGE = 400


class RunDirError(RuntimeError):
    """Clear, user-facing run-directory problem (bad path, read-only, full disk, ...)."""


def preflight(out: Path, cfg: dict, expected_messages: int = 0) -> None:
    """Checks of a run directory before a graph is launched (launcher, experiment runner).

    ``out`` must be creatable and writable; if the graph records, the bag path must not
    exist and the disk must hold ``recorder.min_free_mb`` (default 50 MB) plus twice the
    estimated size of ``expected_messages`` messages.  Raises :class:`RunDirError`.
    """
    check_writable_dir(Path(out), error=RunDirError)
    if not cfg.get('record', True):
        return
    rec = cfg.get('recorder') or {}
    bag = Path(rec.get('bag_path') or Path(out) / 'bag').expanduser().resolve()
    if bag.exists():
        raise RunDirError(f'bag path {bag} already exists (rosbag2 bags are never overwritten)')
    check_writable_dir(bag.parent, 'bag directory', error=RunDirError)
    need, why = float(rec.get('min_free_mb', 50.0)) * 1e6, 'recorder parameter min_free_mb'
    estimate = 2 * BYTES_PER_MESSAGE * int(expected_messages)
    if estimate > need:
        need, why = estimate, f'twice the estimated bag size of {expected_messages} messages'
    check_free_space(bag.parent, int(need), why, error=RunDirError)


def runs_base() -> Path:
    """Where run directories go by default: ``$FREE_ROOT/runs`` (the bench checkout that
    ``./free`` runs from, wherever it is called from), else ``./runs``.  Paths a user gives
    (``--out``, bags) are relative to the directory the command was called from."""
    root = os.environ.get('FREE_ROOT')
    return Path(root) / 'runs' if root else Path('runs')


def unique_run_dir(base: Path, max_suffix: int = 1000) -> Path:
    """Create a *new* run directory ``base`` (exclusive create) or, if it exists already
    (another run started in the same second), ``base-2``, ``base-3``, ...; returns it.
    Two runs never share a default run directory (logs, run.yaml, bag)."""
    base = Path(base)
    try:
        base.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunDirError(f'cannot create run directory {base}: {exc.strerror}') from exc
    for k in range(1, max_suffix + 1):
        cand = base if k == 1 else base.with_name(f'{base.name}-{k}')
        try:
            cand.mkdir()
            return cand
        except FileExistsError:
            continue
        except OSError as exc:
            raise RunDirError(f'cannot create run directory {cand}: {exc.strerror}') from exc
    raise RunDirError(f'no free run directory name after {base}-{max_suffix}')
