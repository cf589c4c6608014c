"""A named experiment run by the console against the graph that is already running.

``./free experiment`` starts its own graph; the console instead sends the experiment's
commands (``free_bringup.experiment.schedules``) to the running controller itself, each at its start
time on the console's clock, so a *stop* simply cancels what has not been sent yet and
holds the current reference.  The experiment's gains are applied first (through the
controller's parameter services, by the node).  Open-loop sweeps need the open-loop graph
(no controller) and are refused here.  Plain Python: the node asks :meth:`due` each tick.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from free_bringup.experiment.schedules import Command, Experiment
from free_console.safety import Refused


@dataclass
class ExperimentProgram:
    experiment: Experiment
    t0: float                       # console clock (s) of the experiment's time zero
    sent: int = 0
    stopped: bool = False
    log: list = field(default_factory=list)

    @classmethod
    def start(cls, experiment: Experiment, now: float, lead: float = 0.2) -> 'ExperimentProgram':
        if experiment.open_loop:
            raise Refused(f'experiment {experiment.name}: open-loop sweeps need the open-loop graph '
                          '(./free experiment), not a controller graph')
        if not experiment.commands:
            raise Refused(f'experiment {experiment.name}: no commands')
        return cls(experiment, now + lead)

    @property
    def name(self) -> str:
        return self.experiment.name

    def due(self, now: float) -> list[Command]:
        """Commands whose start time has come and that were not sent yet."""
        if self.stopped:
            return []
        out = []
        cmds = self.experiment.commands
        while self.sent < len(cmds) and self.t0 + cmds[self.sent].start <= now:
            out.append(cmds[self.sent])
            self.sent += 1
        return out

    def finished(self, now: float) -> bool:
        return self.stopped or now >= self.t0 + self.experiment.duration

    def progress(self, now: float) -> str:
        if self.stopped:
            return f'{self.name}: stopped after {self.sent}/{len(self.experiment.commands)} commands'
        el = max(0.0, now - self.t0)
        if self.finished(now):
            return f'{self.name}: finished ({self.experiment.duration:g} s)'
        n = len(self.experiment.commands)
        return f'{self.name}: {el:.1f} / {self.experiment.duration:g} s, {self.sent}/{n} commands'

    def stop(self) -> None:
        self.stopped = True
