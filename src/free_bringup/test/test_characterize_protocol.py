"""The characterization protocol's stage runner (no graph): order, saved results, a stop at
the first failure with nothing after it run, and one stage re-run from saved results."""
import json

import pytest

from free_bringup.experiment.characterize import Protocol, StageFailed


def _stages(calls, fail=None):
    def make(name):
        def fn(ctx):
            calls.append(name)
            if name == fail:
                raise RuntimeError(f'{name} broke')
            prev = [ctx['results'][n]['v'] for n in ('a', 'b', 'c') if n in ctx['results']]
            return {'v': len(prev) + 1, 'saw': prev}
        return fn
    return [(n, make(n)) for n in ('a', 'b', 'c')]


def test_stages_run_in_order_and_stop_at_a_failure(tmp_path):
    calls, said = [], []
    assert Protocol(_stages(calls, fail='b'), tmp_path, say=said.append).run({}) == 1
    assert calls == ['a', 'b']                                  # c never ran
    a = json.loads((tmp_path / 'stages' / '00-a.json').read_text())
    b = json.loads((tmp_path / 'stages' / '01-b.json').read_text())
    assert a['ok'] and a['result'] == {'v': 1, 'saw': []}
    assert not b['ok'] and 'b broke' in b['error']
    assert not (tmp_path / 'stages' / '02-c.json').exists()
    assert any('FAILED' in s and 'b broke' in s for s in said)


def test_only_reruns_one_stage_from_saved_results(tmp_path):
    calls = []
    assert Protocol(_stages(calls, fail='b'), tmp_path, say=lambda s: None).run({}) == 1
    calls.clear()
    assert Protocol(_stages(calls), tmp_path, say=lambda s: None).run({}, only='b') == 0
    assert calls == ['b']                                       # a's saved result was used
    b = json.loads((tmp_path / 'stages' / '01-b.json').read_text())
    assert b['ok'] and b['result']['saw'] == [1]
    with pytest.raises(StageFailed, match='stage a has no saved'):
        Protocol(_stages([]), tmp_path / 'fresh', say=lambda s: None).run({}, only='c')
    with pytest.raises(StageFailed, match='no such stage'):
        Protocol(_stages([]), tmp_path, say=lambda s: None).run({}, only='zz')
