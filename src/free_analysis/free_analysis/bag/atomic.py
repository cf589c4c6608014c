"""Output files written whole or not at all: a temporary file in the target's directory,
renamed over the target once complete (so an unwritable or full disk never leaves a
truncated CSV / YAML behind, and an existing file stays intact)."""
from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path


class OutputError(OSError):
    """The output file could not be written; the message names it and says why."""


@contextmanager
def atomic_output(path, mode: str = 'w', **kw):
    """``with atomic_output(p) as fh: ...`` — ``p`` appears only if the block completes."""
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f'.{path.name}.', suffix='.tmp', dir=path.parent if str(path.parent) else '.')
    except OSError as exc:
        raise OutputError(f'cannot write {path}: {exc.strerror or exc}') from None
    try:
        with os.fdopen(fd, mode, **kw) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        _unlink(tmp)
        raise OutputError(f'cannot write {path}: {exc.strerror or exc}') from None
    except BaseException:
        _unlink(tmp)
        raise


def _unlink(p):
    try:
        os.unlink(p)
    except OSError:
        pass
