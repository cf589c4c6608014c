"""Open-loop pressure programs (staircases of held levels), e.g. the static sweep of thesis
Sec. 6.1 (Figs. 6.1-6.5).  Plain Python, no rclpy; :mod:`free_control.pressure_schedule_node`
is the ROS adapter.

A *program* is a start time plus points ``(t_i, P_i)``: from ``start + t_i`` on the commanded
gauge pressure is ``P_i`` (Pa), held until the next point (zero-order hold, like a DAQ
output; the last level is held after the end).  On the wire it is a
``trajectory_msgs/JointTrajectory`` on ``pressure_schedule`` with joint ``pressure``:
``header.stamp`` = start, ``points[i].time_from_start`` = t_i, ``points[i].positions[0]`` =
P_i — the same "stamped start time, latched, acknowledged" convention as the controller's
``rotation_trajectory``, so in lockstep the level that applies to sample k never depends on
message arrival.  Unlike joint_trajectory_controller the points are *not* interpolated:
a static sweep is a staircase.

Several programs: the latest one that has started replaces the earlier ones from its start
on; before its first point the previously commanded value is held.  Before any program,
the output is 0 Pa (vented).
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import List, Sequence, Tuple

from free_common.units import PSI


@dataclass(frozen=True)
class PressureProgram:
    start_ns: int
    times_ns: Tuple[int, ...]       # relative to start, strictly increasing, >= 0
    pressures: Tuple[float, ...]    # Pa, already clamped to [0, p_max]
    clamped: int = 0                # how many points were outside [0, p_max]

    @property
    def end_ns(self) -> int:
        return self.start_ns + self.times_ns[-1]

    def value_at(self, t_ns: int):
        """Level at absolute time ``t_ns``, or None before the program's first point."""
        i = bisect.bisect_right(self.times_ns, t_ns - self.start_ns) - 1
        return self.pressures[i] if i >= 0 else None


def make_program(start_ns: int, points: Sequence[Tuple[float, float]], p_max: float) -> PressureProgram:
    """Validate ``points`` = [(t_s, pressure_pa), ...] (ValueError with the reason)."""
    if not points:
        raise ValueError('a pressure program needs at least one point')
    if not (math.isfinite(p_max) and p_max >= 0.0):
        raise ValueError(f'p_max must be >= 0 Pa, got {p_max!r}')
    times, levels, clamped = [], [], 0
    for k, (t, p) in enumerate(points):
        t, p = float(t), float(p)
        if not (math.isfinite(t) and t >= 0.0):
            raise ValueError(f'point {k}: time_from_start must be finite and >= 0, got {t!r}')
        if not math.isfinite(p):
            raise ValueError(f'point {k}: pressure must be finite, got {p!r}')
        t_ns = int(round(t * 1e9))
        if times and t_ns <= times[-1]:
            raise ValueError(f'point {k}: time_from_start must increase ({t:g} s after '
                             f'{times[-1] * 1e-9:g} s)')
        if p < 0.0 or p > p_max:
            clamped += 1
            p = min(max(p, 0.0), p_max)
        times.append(t_ns)
        levels.append(p)
    return PressureProgram(int(start_ns), tuple(times), tuple(levels), clamped)


class PressureScheduler:
    """Queue of :class:`PressureProgram`; :meth:`value` is the command at a time."""

    def __init__(self, p_max: float = 10.0 * PSI, initial: float = 0.0):
        self.p_max = float(p_max)
        self.initial = min(max(float(initial), 0.0), self.p_max)
        self.programs: List[PressureProgram] = []     # sorted by start

    def add(self, start_ns: int, points: Sequence[Tuple[float, float]]) -> PressureProgram:
        prog = make_program(start_ns, points, self.p_max)
        starts = [p.start_ns for p in self.programs]
        self.programs.insert(bisect.bisect_right(starts, prog.start_ns), prog)
        return prog

    def value(self, t_ns: int) -> float:
        """Commanded pressure (Pa) at ``t_ns``: the newest started program's level, else
        (before its first point) the one before it, ..., else ``initial``.

        Call with non-decreasing times (sample stamps, clock readings): programs that a
        later one has superseded are dropped."""
        started = bisect.bisect_right([p.start_ns for p in self.programs], t_ns)
        # a started program whose first point is due supersedes everything before it
        for j in range(started - 1, -1, -1):
            v = self.programs[j].value_at(t_ns)
            if v is not None:
                if j > 0:
                    del self.programs[:j]
                return v
        return self.initial

    def finished(self, t_ns: int) -> bool:
        """True when every queued program has reached its last point."""
        return all(p.end_ns <= t_ns for p in self.programs)
