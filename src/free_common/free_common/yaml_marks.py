"""YAML with line numbers, for one-line errors that name file, line and key (no rclpy).

:func:`load_marked` composes the document (PyYAML node marks) and builds plain Python data
plus a table ``path -> line`` (``path`` a tuple of mapping keys / sequence indices, line
1-based), so a validator can say ``my.yaml:12: fig_x.hold: must be > 0 s, got -1``.

Hostile input is refused with one :class:`FileError` line, never a traceback: files over
``MAX_BYTES``, more than ``MAX_NODES`` nodes after alias expansion (a "billion laughs"
bomb), duplicate keys, non-scalar keys, and YAML syntax errors (with PyYAML's line).
"""
from __future__ import annotations

import math
import os
from typing import Any, Dict, Tuple

MAX_BYTES = 1_000_000
MAX_NODES = 200_000


class FileError(ValueError):
    """One line: ``FILE:LINE: KEY: message`` (exit status 2 at the command line)."""

    def __init__(self, path: str, line: int | None, key: str, message: str):
        self.path, self.line, self.key, self.message = path, line, key, message
        where = f'{path}:{line}' if line else path
        super().__init__(f'{where}: {key}: {message}' if key else f'{where}: {message}')


class Marked:
    """Data loaded by :func:`load_marked` and where each value came from."""

    def __init__(self, path: str, data: Any, lines: Dict[Tuple, int]):
        self.path, self.data, self.lines = path, data, lines

    def line(self, path: Tuple) -> int | None:
        """Line of ``path``, else of its closest ancestor that has one."""
        path = tuple(path)
        while path:
            if path in self.lines:
                return self.lines[path]
            path = path[:-1]
        return self.lines.get((), None)

    def error(self, path: Tuple, message: str) -> FileError:
        return FileError(self.path, self.line(path), dotted(path), message)


def dotted(path: Tuple) -> str:
    out = ''
    for p in path:
        out += f'[{p}]' if isinstance(p, int) else (f'.{p}' if out else str(p))
    return out


def load_marked(path: str, text: str | None = None) -> Marked:
    """Read ``path`` (or parse ``text`` reported as ``path``) into :class:`Marked`."""
    import yaml
    if text is None:
        try:
            size = os.path.getsize(path)
            if size > MAX_BYTES:
                raise FileError(path, None, '', f'file is {size} bytes; at most {MAX_BYTES} accepted')
            with open(path, 'r', encoding='utf-8') as fh:
                text = fh.read()
        except FileError:
            raise
        except UnicodeDecodeError:
            raise FileError(path, None, '', 'not a UTF-8 text file') from None
        except OSError as exc:
            raise FileError(path, None, '', f'cannot read: {exc.strerror or exc}') from None
    if len(text) > MAX_BYTES:
        raise FileError(path, None, '', f'file is over {MAX_BYTES} bytes')
    loader = yaml.SafeLoader(text)
    try:
        try:
            node = loader.get_single_node()
        except yaml.MarkedYAMLError as exc:
            mark = exc.problem_mark or exc.context_mark
            raise FileError(path, mark.line + 1 if mark else None, '',
                            f'YAML syntax: {exc.problem or exc.context}') from None
        except yaml.YAMLError as exc:
            raise FileError(path, None, '', f'YAML: {str(exc).splitlines()[0]}') from None
        lines: Dict[Tuple, int] = {}
        count = [0]
        if node is None:
            return Marked(path, None, {})
        lines[()] = node.start_mark.line + 1
        data = _build(loader, node, (), lines, count, path)
        return Marked(path, data, lines)
    finally:
        loader.dispose()


def _build(loader, node, where: Tuple, lines, count, path):
    import yaml
    count[0] += 1
    if count[0] > MAX_NODES:
        raise FileError(path, node.start_mark.line + 1, dotted(where),
                        f'more than {MAX_NODES} values (aliases expanded): refused')
    if isinstance(node, yaml.MappingNode):
        out = {}
        for k_node, v_node in node.value:
            if k_node.tag == 'tag:yaml.org,2002:merge':
                raise FileError(path, k_node.start_mark.line + 1, dotted(where), 'merge keys (<<) are not supported')
            if not isinstance(k_node, yaml.ScalarNode):
                raise FileError(path, k_node.start_mark.line + 1, dotted(where), 'keys must be plain scalars')
            key = loader.construct_object(k_node)
            if key in out:
                raise FileError(path, k_node.start_mark.line + 1, dotted(where + (key,)), 'duplicate key')
            lines[where + (key,)] = k_node.start_mark.line + 1
            out[key] = _build(loader, v_node, where + (key,), lines, count, path)
        return out
    if isinstance(node, yaml.SequenceNode):
        out = []
        for i, item in enumerate(node.value):
            lines.setdefault(where + (i,), item.start_mark.line + 1)
            out.append(_build(loader, item, where + (i,), lines, count, path))
        return out
    try:
        return loader.construct_object(node)
    except yaml.YAMLError as exc:
        raise FileError(path, node.start_mark.line + 1, dotted(where), f'bad value: {exc}') from None


# ------------------------------------------------------------------ typed getters
def is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def number(m: Marked, where: Tuple, v, lo: float | None = None, hi: float | None = None, *,
           unit: str = '', lo_open: bool = False, hi_open: bool = False, integer: bool = False) -> float:
    """``v`` as a finite number in the stated range, else ``m.error``."""
    u = f' {unit}' if unit else ''
    if not is_number(v):
        hint = ''
        if isinstance(v, str):
            try:
                float(v)
                hint = ' (YAML reads it as text: write an exponent with its sign, 1.0e+4, or a decimal point)'
            except ValueError:
                pass
        raise m.error(where, f'must be a number{u}, got {v!r}{hint}')
    if not math.isfinite(v):
        raise m.error(where, f'must be finite, got {v!r}')
    if integer and v != int(v):
        raise m.error(where, f'must be an integer, got {v!r}')
    bad_lo = lo is not None and (v <= lo if lo_open else v < lo)
    bad_hi = hi is not None and (v >= hi if hi_open else v > hi)
    if bad_lo or bad_hi:
        rng = ('(' if lo_open else '[') + (f'{lo:g}' if lo is not None else '-inf') + ', ' + \
              (f'{hi:g}' if hi is not None else 'inf') + (')' if hi_open else ']')
        raise m.error(where, f'must be in {rng}{u}, got {v!r}')
    return int(v) if integer else float(v)


def unknown_keys(m: Marked, where: Tuple, d: dict, allowed) -> None:
    for k in d:
        if k not in allowed:
            raise m.error(where + (k,), f'unknown key; expected one of {", ".join(sorted(allowed))}')
