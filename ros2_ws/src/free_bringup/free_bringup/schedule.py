"""Experiment schedules as timed commands (plain Python, no rclpy).

An experiment is a list of :class:`Command`: at ``start`` seconds after the experiment's
time zero, the controller starts a new reference from a list of ``(time_from_start,
position_rad)`` waypoints.  A single waypoint at 0 s is a step (thesis Fig. 6.16); one at
``move_time`` is a cubic move with zero end rates (corrected Eq. 3.29, Fig. 6.17).  On the
wire each command is a ``trajectory_msgs/JointTrajectory`` whose ``header.stamp`` is the
start time, so the controller applies it at exactly that sample — in lockstep the result
does not depend on message arrival order.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Command:
    start: float                       # s after experiment time zero
    waypoints: tuple                   # ((time_from_start s, position rad), ...)


@dataclass
class Experiment:
    name: str
    description: str
    kind: str                          # 'steps' | 'trajectory'
    params_set: str
    commands: list = field(default_factory=list)
    duration: float = 0.0
    controller: dict = field(default_factory=dict)
    setpoints: list = field(default_factory=list)  # rad, for reports
    rate: float | None = None          # control/sample rate the experiment needs, Hz

    def metadata(self) -> dict:
        return {'experiment': self.name, 'kind': self.kind, 'description': self.description,
                'params_set': self.params_set, 'duration': self.duration,
                'setpoints': self.setpoints, 'rate': self.rate,
                'commands': [{'start': c.start, 'waypoints': [list(w) for w in c.waypoints]}
                             for c in self.commands]}


def step_sequence(setpoints_rad, hold: float) -> list[Command]:
    """Steps to each set-point, held ``hold`` s each (Fig. 6.16)."""
    _check(setpoints_rad, hold)
    return [Command(i * hold, ((0.0, float(p)),)) for i, p in enumerate(setpoints_rad)]


def cubic_moves(setpoints_rad, hold: float, move_time: float) -> list[Command]:
    """A ``move_time`` cubic move to each set-point every ``hold`` s (Fig. 6.17)."""
    _check(setpoints_rad, hold)
    if not 0.0 < move_time <= hold:
        raise ValueError(f'move_time must be in (0, hold={hold}], got {move_time}')
    return [Command(i * hold, ((float(move_time), float(p)),)) for i, p in enumerate(setpoints_rad)]


def _check(setpoints, hold):
    if not setpoints:
        raise ValueError('an experiment needs at least one set-point')
    if not all(math.isfinite(p) for p in setpoints):
        raise ValueError('set-points must be finite')
    if not (math.isfinite(hold) and hold > 0):
        raise ValueError(f'hold must be > 0 s, got {hold}')


def from_config(name: str, entry: dict) -> Experiment:
    """Build an :class:`Experiment` from one ``config/experiments.yaml`` entry."""
    kind = entry.get('kind', 'steps')
    sp = [math.radians(float(x)) for x in entry.get('setpoints_deg', [])]
    hold = float(entry.get('hold', 3.0))
    if kind == 'steps':
        cmds = step_sequence(sp, hold)
    elif kind == 'trajectory':
        cmds = cubic_moves(sp, hold, float(entry.get('move_time', 1.5)))
    else:
        raise ValueError(f'experiment {name}: unknown kind {kind!r} (steps | trajectory)')
    return Experiment(name=name, description=str(entry.get('description', '')), kind=kind,
                      params_set=str(entry.get('params_set', 'thesis_sec6_2_40deg')),
                      commands=cmds, duration=float(entry.get('duration', hold * len(sp))),
                      controller=dict(entry.get('controller', {})), setpoints=sp,
                      rate=float(entry['rate']) if entry.get('rate') else None)
