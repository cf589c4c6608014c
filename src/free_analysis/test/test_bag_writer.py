"""bag.writer: flush() makes what was written readable before close; the rosbags internals
it needs (no public API in rosbags 0.11.9) are checked with a clear error."""
import types

import numpy as np
import pytest
from free_analysis.bag import synth as sb
from free_analysis.bag.reader import read_bag
from free_analysis.bag.writer import BagWriter, RosbagsApiError, check_storage_api, flush_storage


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_pinned_rosbags_has_the_storage_internals_flush_uses(tmp_path, storage):
    with BagWriter(tmp_path / 'b', storage=storage) as w:
        check_storage_api(w.writer.storage, storage)   # raises RosbagsApiError if rosbags changed


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_flush_makes_messages_readable_while_the_bag_is_open(tmp_path, storage):
    w = BagWriter(tmp_path / 'b', storage=storage, metadata={'experiment': 'x', 'channel': 0}).open()
    try:
        for k in range(300):
            t = k * 2_000_000
            w.add('/free0/pressure', sb.FLUID_PRESSURE, t, sb.encode_fluid_pressure(t, float(k)))
        w.flush()
        bag = read_bag(tmp_path / 'b')          # no metadata.yaml yet: read as a killed recorder's bag
        assert bag.truncated
        assert np.array_equal(bag['/free0/pressure']['fluid_pressure'], np.arange(300.0))
    finally:
        w.close()
    assert len(read_bag(tmp_path / 'b')['/free0/pressure']) == 300


def test_changed_rosbags_internals_are_a_clear_error():
    no_chunk = types.SimpleNamespace(close_chunk=lambda: None, bio=None)
    with pytest.raises(RosbagsApiError, match=r'has no chunk .*update free_analysis\.bag\.writer\.flush_storage'):
        flush_storage(no_chunk, 'mcap')
    with pytest.raises(RosbagsApiError, match='has no conn'):
        flush_storage(types.SimpleNamespace(), 'sqlite3')
