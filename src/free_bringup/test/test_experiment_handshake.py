"""The experiment's command handshakes (acknowledgement of the commands, the controller's
barrier) on a busy machine: they wait on the answer with progress lines and a limit that
grows with the load and with what is waited for, not on a fixed short deadline (at load
3.5 on 2 cores a start failed: the commands were not acknowledged within 10 s).

A fake clock: each poll of the wait advances it by 1 s, and the machine's load is set."""
from __future__ import annotations

from types import SimpleNamespace

import pytest

from free_bringup.experiment import orchestrator as orch_mod
from free_bringup.experiment.config import ExperimentError
from free_bringup.experiment.orchestrator import Orchestrator


@pytest.fixture
def busy(monkeypatch):
    clock = {'t': 0.0}
    monkeypatch.setattr(orch_mod.time, 'monotonic', lambda: clock['t'])
    monkeypatch.setattr(orch_mod.os, 'getloadavg', lambda: (3.5, 3.5, 3.5))
    monkeypatch.setattr(orch_mod.os, 'cpu_count', lambda: 2)
    fake = SimpleNamespace(spin=lambda s: clock.__setitem__('t', clock['t'] + 1.0), check=lambda runner: None,
                           PROGRESS_EVERY=Orchestrator.PROGRESS_EVERY)
    fake.handshake_limit = lambda *a: Orchestrator.handshake_limit(fake, *a)
    fake.HANDSHAKE_BASE, fake.HANDSHAKE_PER_MESSAGE = Orchestrator.HANDSHAKE_BASE, Orchestrator.HANDSHAKE_PER_MESSAGE
    return fake, clock


def test_a_slow_answer_on_a_loaded_machine_is_waited_for_with_progress(busy):
    fake, clock = busy
    limit = fake.handshake_limit(3, 2)       # 3 commands to the controller and the recorder
    assert limit > 12.0                      # the answer below comes after 12 s: beyond the old 10 s
    lines = []
    Orchestrator._wait_handshake(fake, lambda: clock['t'] >= 12.0, 'the controller to answer', limit, None,
                                 progress=lambda s, **_: lines.append(s))
    assert clock['t'] == 12.0
    assert len(lines) == 2 and all('waiting for the controller to answer' in s for s in lines), lines


def test_the_limit_grows_with_the_load_and_with_what_is_waited_for(busy, monkeypatch):
    fake, _ = busy
    loaded = fake.handshake_limit(1, 1)
    assert fake.handshake_limit(20, 2) > loaded
    monkeypatch.setattr(orch_mod.os, 'getloadavg', lambda: (0.5, 0.5, 0.5))
    assert fake.handshake_limit(1, 1) < loaded


def test_no_answer_within_the_limit_is_one_line_naming_it(busy):
    fake, _ = busy
    with pytest.raises(ExperimentError) as exc:
        Orchestrator._wait_handshake(fake, lambda: False, 'the recorder to acknowledge', 15.0, None,
                                     progress=lambda s, **_: None)
    msg = str(exc.value)
    assert '\n' not in msg and 'the recorder to acknowledge' in msg and '15 s' in msg and 'load 3.5' in msg
