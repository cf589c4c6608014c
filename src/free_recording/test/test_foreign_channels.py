"""Foreign MCAP channels and foreign complete bags.

* An MCAP written by the ``mcap`` package's own Writer with one ROS 2 channel (schema
  ``ros2msg``, encoding ``cdr``, serialised by mcap-ros2-support's encoder) and one JSON
  channel (schema ``jsonschema``, encoding ``json``): ``info`` lists the JSON channel as not
  playable, ``play`` skips it with one line naming it and plays the ROS channel (received
  over real DDS by another process's subscriber, byte for byte as the ``mcap`` reader reads it).
* Valid bags written by other tools (``mcap`` Writer with and without summary, in a
  directory without ``metadata.yaml`` or given as the file; rosbags' Writer, MCAP and
  sqlite3, given as the directory or the storage file) are complete for ``info``: no
  "[INCOMPLETE: see warnings]", no warning.
* ``play`` on a bag whose metadata.yaml is malformed says malformed, never missing.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from free_analysis.bag import tools as bagtools

# sensor_msgs/msg/FluidPressure as a ros2msg schema (the .msg texts, MSG: dependency blocks)
FLUID_PRESSURE = ('std_msgs/Header header\nfloat64 fluid_pressure\nfloat64 variance\n'
                  + '=' * 80 + '\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n'
                  + '=' * 80 + '\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n')
FP = 'sensor_msgs/msg/FluidPressure'
T0_NS = 1_754_000_000_000_000_000
N = 100


def _encoder():
    from mcap_ros2._dynamic import serialize_dynamic
    return serialize_dynamic(FP, FLUID_PRESSURE)[FP]


def _fp(enc, k: int) -> bytes:
    t = T0_NS + k * 10_000_000
    return enc({'header': {'stamp': {'sec': t // 10**9, 'nanosec': t % 10**9}, 'frame_id': ''},
                'fluid_pressure': 1000.0 + k, 'variance': 0.0})


def write_mcap(path: Path, json_channel: bool = False, schemaless: bool = False, **writer_kw) -> Path:
    """``schemaless``: also a CDR channel ``/free0/mystery`` with schema id 0 (no schema: allowed by
    the MCAP spec, its type is unknown)."""
    from mcap.writer import Writer
    enc = _encoder()
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, 'wb') as f:
        w = Writer(f, **writer_kw)
        w.start(profile='ros2')
        cid = w.register_channel('/free0/pressure', 'cdr', w.register_schema(FP, 'ros2msg', FLUID_PRESSURE.encode()))
        if json_channel:
            schema = json.dumps({'type': 'object', 'properties': {'text': {'type': 'string'}}}).encode()
            jid = w.register_channel('/notes', 'json', w.register_schema('Note', 'jsonschema', schema))
        if schemaless:
            mid = w.register_channel('/free0/mystery', 'cdr', 0)
        for k in range(N):
            t = T0_NS + k * 10_000_000
            w.add_message(cid, t, _fp(enc, k), t, sequence=k)
            if json_channel and k % 10 == 0:
                w.add_message(jid, t, json.dumps({'text': f'note {k}'}).encode(), t)
            if schemaless and k % 10 == 0:
                w.add_message(mid, t, b'\x00\x01\x00\x00' + bytes(8), t)
        w.finish()
    return path


def write_rosbags(path: Path, storage: str) -> Path:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    Msg, Header, Time = (ts.types[n] for n in (FP, 'std_msgs/msg/Header', 'builtin_interfaces/msg/Time'))
    plugin = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}[storage]
    with Writer(path, version=9, storage_plugin=plugin) as w:
        c = w.add_connection('/free0/pressure', FP, typestore=ts)
        for k in range(N):
            t = T0_NS + k * 10_000_000
            m = Msg(header=Header(stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id=''),
                    fluid_pressure=1000.0 + k, variance=0.0)
            w.write(c, t, ts.serialize_cdr(m, FP))
    return path


def mcap_reference(path: Path) -> dict:
    """topic -> [raw message bytes] by the ``mcap`` package's reader."""
    from mcap.reader import make_reader
    out: dict = {}
    with open(path, 'rb') as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            out.setdefault(channel.topic, []).append(message.data)
    return out


@pytest.fixture(scope='module')
def mixed(tmp_path_factory):
    return write_mcap(tmp_path_factory.mktemp('mixed') / 'mixed.mcap', json_channel=True, chunk_size=4096)


def test_info_lists_a_json_channel_as_not_playable(mixed, capsys):
    assert bagtools.info_main([str(mixed)]) == 0
    out = capsys.readouterr().out
    lines = {ln.split()[0]: ln for ln in out.splitlines() if ln.startswith('  /')}
    assert 'not playable' in lines['/notes'] and 'json' in lines['/notes'], out
    assert 'not playable' not in lines['/free0/pressure'], out
    assert 'INCOMPLETE' not in out and 'warning' not in out, out
    info = bagtools.bag_info(mixed)
    by = {t['name']: t for t in info['topics']}
    assert (by['/notes']['playable'], by['/notes']['encoding'], by['/notes']['count']) == (False, 'json', N // 10)
    assert (by['/free0/pressure']['playable'], by['/free0/pressure']['count']) == (True, N)


def test_play_skips_a_json_channel_with_one_line_and_plays_the_ros_one(mixed, rclpy_context):
    ref = mcap_reference(mixed)
    assert len(ref['/free0/pressure']) == N and len(ref['/notes']) == N // 10
    proc, got = _play_into_subscriber(mixed, rclpy_context)
    assert proc.returncode == 0, proc.stderr
    assert 'Traceback' not in proc.stderr
    notes = [ln for ln in proc.stderr.splitlines() if '/notes' in ln]
    assert len(notes) == 1 and 'skipping' in notes[0] and "'json'" in notes[0], proc.stderr
    assert f'published {N} messages' in proc.stderr, proc.stderr
    assert got == ref['/free0/pressure']                     # byte-identical, in order


def test_play_skips_a_channel_without_schema_and_names_it(tmp_path, rclpy_context):
    """A channel with schema id 0 used to make play refuse the whole bag with a leaked
    "not enough values to unpack"; now it is skipped with one line naming it."""
    bag = write_mcap(tmp_path / 'noschema' / 'noschema.mcap', schemaless=True)
    ref = mcap_reference(bag)
    assert len(ref['/free0/mystery']) == N // 10        # the mcap reader reads both channels
    proc, got = _play_into_subscriber(bag, rclpy_context)
    assert proc.returncode == 0, proc.stderr
    assert 'Traceback' not in proc.stderr and 'unpack' not in proc.stderr, proc.stderr
    notes = [ln for ln in proc.stderr.splitlines() if '/free0/mystery' in ln]
    assert len(notes) == 1 and 'skipping' in notes[0] and 'no schema' in notes[0], proc.stderr
    assert f'published {N} messages' in proc.stderr, proc.stderr
    assert got == ref['/free0/pressure']


def test_info_lists_a_channel_without_schema_as_not_playable(tmp_path, capsys):
    bag = write_mcap(tmp_path / 'noschema' / 'noschema.mcap', schemaless=True)
    assert bagtools.info_main([str(bag)]) == 0
    out = capsys.readouterr().out
    lines = {ln.split()[0]: ln for ln in out.splitlines() if ln.startswith('  /')}
    assert 'not playable' in lines['/free0/mystery'] and 'no schema' in lines['/free0/mystery'], out
    assert 'not playable' not in lines['/free0/pressure'], out


def _foreign_cases(base: Path) -> dict:
    from mcap.writer import IndexType
    nosum = dict(index_types=IndexType.NONE, repeat_channels=False, repeat_schemas=False, use_statistics=False,
                 use_summary_offsets=False)
    out = {}
    p = write_mcap(base / 'plain' / 'plain.mcap')
    out['mcap_writer_dir'], out['mcap_writer_file'] = p.parent, p
    p = write_mcap(base / 'nosummary' / 'nosummary.mcap', **nosum)
    out['mcap_nosummary_dir'], out['mcap_nosummary_file'] = p.parent, p
    out['mcap_unchunked_file'] = write_mcap(base / 'unchunked' / 'unchunked.mcap', use_chunking=False)
    for st, ext in (('mcap', 'mcap'), ('sqlite3', 'db3')):
        d = write_rosbags(base / f'rosbags_{st}', st)
        out[f'rosbags_{st}_dir'], out[f'rosbags_{st}_file'] = d, next(d.glob(f'*.{ext}'))
    return out


CASES = ['mcap_writer_dir', 'mcap_writer_file', 'mcap_nosummary_dir', 'mcap_nosummary_file', 'mcap_unchunked_file',
         'rosbags_mcap_dir', 'rosbags_mcap_file', 'rosbags_sqlite3_dir', 'rosbags_sqlite3_file']


@pytest.fixture(scope='module')
def foreign_ok(tmp_path_factory):
    return _foreign_cases(tmp_path_factory.mktemp('foreign_ok'))


@pytest.mark.parametrize('case', CASES)
def test_valid_foreign_bags_are_complete_without_warnings(foreign_ok, case, capsys):
    path = foreign_ok[case]
    assert bagtools.info_main([str(path)]) == 0
    out = capsys.readouterr()
    assert 'INCOMPLETE' not in out.out and 'warning' not in out.out + out.err, out.out + out.err
    assert f'Messages:       {N}' in out.out
    info = bagtools.bag_info(path)
    assert info['complete'] and not info['warnings']


def test_play_on_malformed_metadata_says_malformed(foreign_ok, rclpy_context, tmp_path):
    import shutil

    from free_recording.player import PlayerNode, PlayOptions
    bag = tmp_path / 'bag'
    shutil.copytree(foreign_ok['rosbags_mcap_dir'], bag)
    (bag / 'metadata.yaml').write_text('- 1\n')
    pl = PlayerNode(bag, PlayOptions(delay=0.0), context=rclpy_context)
    try:
        assert len(pl.warnings) == 1, pl.warnings
        assert 'metadata.yaml is malformed' in pl.warnings[0] and 'missing' not in pl.warnings[0]
        assert f'./free recover {bag}' in pl.warnings[0]
        assert pl.topics == ['/free0/pressure']
    finally:
        pl.close()


def _play_into_subscriber(bag, rclpy_context):
    """``./free play BAG`` (4x) into a reliable /free0/pressure subscriber of this process:
    (the finished play process, the raw messages the subscriber got, in order)."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import FluidPressure
    node = Node('test_sub', context=rclpy_context)
    got: list = []
    node.create_subscription(FluidPressure, '/free0/pressure', got.append,
                             QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE), raw=True)
    ex = SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(node)
    stop = threading.Event()
    th = threading.Thread(target=lambda: [ex.spin_once(timeout_sec=0.02) for _ in iter(stop.is_set, True)],
                          daemon=True)
    th.start()
    try:
        proc = subprocess.run([sys.executable, '-m', 'free_bringup.cli', 'play', str(bag), '--rate', '4',
                               '--wait-subscribers', '30', '--delay', '0.2', '--no-keyboard'],
                              env=dict(os.environ), capture_output=True, text=True, timeout=120,
                              stdin=subprocess.DEVNULL)
        deadline = time.monotonic() + 10
        while len(got) < N and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        stop.set()
        th.join(timeout=5)
        ex.shutdown()
        node.destroy_node()
    return proc, got
