"""Parameter declarations as plain data (no rclpy): one table per node.

A node declares its parameters from its table (:func:`free_common.params.declare_table`:
descriptor, range, ``read_only``, choices), and the front end checks ``--set
node.param=value`` against the same table before anything starts
(:func:`check_value`), so ``--set controller.kp=-5`` is refused in one line naming the
parameter, the value and what is allowed, instead of a node dying at start.

The checks are the ones rclpy and :mod:`free_common.params` apply on the node: the type
of the default (an integer is accepted for a double, a bool is not a number), the
inclusive range ``[lo, hi]`` (NaN is in no range), the choices.
"""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Param:
    name: str
    default: object
    description: str
    lo: float | None = None
    hi: float | None = None
    read_only: bool = False
    choices: tuple | None = None

    @property
    def kind(self) -> str:
        return _kind(self.default)

    def allowed(self) -> str:
        """What a value must be, in words: ``a number (double) in [0, 1e+08]``."""
        if self.choices:
            return 'one of ' + ', '.join(map(str, self.choices))
        k = self.kind
        words = {'double': 'a number (double)', 'integer': 'an integer', 'bool': 'true or false',
                 'string': 'a string'}.get(k, f'a list ({k})')
        if k in ('double', 'integer') and (self.lo is not None or self.hi is not None):
            lo = '-inf' if self.lo is None else f'{self.lo:g}'
            hi = 'inf' if self.hi is None else f'{self.hi:g}'
            words += f' in [{lo}, {hi}]'
        return words

    def problem(self, value) -> str | None:
        """None when the node would accept ``value`` at start, else what is wrong (words)."""
        k = self.kind
        if _kind(value, want=k) != k:
            return f'must be {self.allowed()}'
        if k == 'double' and math.isnan(float(value)):
            return f'must be {self.allowed()} (not NaN)'
        if k in ('double', 'integer') and not (_edge(k, value, self.lo) or _edge(k, value, self.hi)):
            if (self.lo is not None and value < self.lo) or (self.hi is not None and value > self.hi):
                return f'must be {self.allowed()}'
        if self.choices and value not in self.choices:
            return f'must be {self.allowed()}'
        return None


REL_TOL = 1e-6   # rclpy's Node.PARAM_REL_TOL: a double this close to a range's edge is on it


def _edge(kind: str, value, edge) -> bool:
    return edge is not None and kind == 'double' and math.isclose(float(value), edge, rel_tol=REL_TOL)


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _kind(v, want: str | None = None) -> str:
    """The rclpy parameter type of ``v``; with ``want`` = 'double', an integer counts as one
    (free_common.params converts it), and an empty list as any list."""
    if isinstance(v, bool):
        return 'bool'
    if _is_int(v):
        return 'double' if want == 'double' else 'integer'
    if isinstance(v, float):
        return 'double'
    if isinstance(v, str):
        return 'string'
    if isinstance(v, (list, tuple)):
        if not v:
            return want if want and want.endswith(' array') else 'array'
        inner = {_kind(x, want='double' if want == 'double array' else None) for x in v}
        if len(inner) == 1 and next(iter(inner)) in ('double', 'integer', 'bool', 'string'):
            return f'{next(iter(inner))} array'
    return type(v).__name__


def table_dict(*tables) -> dict:
    """``{name: Param}`` of one or more tables (a node's own and the shared ones)."""
    return {p.name: p for t in tables for p in t}


# rclpy's own parameters on every node
RCLPY_PARAMS = (
    Param('use_sim_time', False, 'use the /clock topic as the node clock (fixed once the node runs)'),
    Param('start_type_description_service', True, 'rclpy type description service', read_only=True),
)

# free_common.hot_loop_node.HotLoopNode.declare_hot_loop
HOT_LOOP_PARAMS = (
    Param('loop_priority', 0, 'SCHED_FIFO priority of the loop thread (1-99; needs root or CAP_SYS_NICE), '
          '0: normal scheduling', lo=0, hi=99, read_only=True),
    Param('loop_nice', 0, "nice value of the node's threads under normal scheduling (-20..19; below 0 needs "
          'CAP_SYS_NICE or RLIMIT_NICE; free_common.hot_loop), 0: unchanged', lo=-20, hi=19, read_only=True),
)
