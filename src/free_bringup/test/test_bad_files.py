"""Bad bag files reach a clear one-line error (or correct partial data), never a
traceback or a hang.  Bit-flipped copies and truncations at every record boundary of a
small MCAP bag (every page boundary of a sqlite3 one), each read, summarised, exported,
reported, validated and recovered under a time limit.  A failed recover leaves the bag
directory as it was; a successful one leaves a bag rosbags reads, holding only messages of
the original (same topic, log time and bytes)."""
from __future__ import annotations

import random
import shutil
import signal
import struct
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from free_analysis.bag import synth as sb
from free_analysis.bag import tools as bagtools
from free_analysis.bag.data import BagError
from free_analysis.bag.reader import read_bag

N_FLIPPED = 16          # bit-flipped copies (seeded)
MAX_CUTS = 24           # truncation points per file, spread evenly over it (first and last kept)
CASE_LIMIT_S = 10.0     # per case and tool
TOTAL_LIMIT_S = 150.0   # the whole fuzz run
CLI = [sys.executable, '-m', 'free_bringup.cli']


class Hang(Exception):
    pass


@contextmanager
def time_limit(seconds: float, what: str):
    def _alarm(signum, frame):
        raise Hang(f'{what}: still running after {seconds:g} s')
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _small_bag(path: Path, n: int = 300, storage: str = 'mcap') -> Path:
    run = sb.simulate_closed_loop(setpoints_deg=(30.0,), hold=n / 500.0)
    sb.write_run_bag(path, run, storage=storage, metadata=sb.run_metadata(setpoints_deg=(30.0,), hold=n / 500.0))
    return path


def _mcap_file(bag: Path) -> Path:
    return next(p for p in bag.iterdir() if p.suffix in ('.mcap', '.db3'))


def _record_offsets(data: bytes) -> list[int]:
    """Start offsets of the top-level MCAP records (after the 8-byte magic)."""
    off, out = 8, []
    while off + 9 <= len(data) - 8:
        out.append(off)
        (length,) = struct.unpack_from('<Q', data, off + 1)
        off += 9 + length
    return out


def _spread(points: list, n: int = MAX_CUTS) -> list:
    """At most ``n`` of ``points``, evenly spaced, the first and the last always among them:
    a truncation at every record of a file repeats the same few outcomes many times over."""
    if len(points) <= n:
        return list(points)
    idx = sorted({round(k * (len(points) - 1) / (n - 1)) for k in range(n)})
    return [points[i] for i in idx]


def _copy(src: Path, dst: Path, data: bytes) -> Path:
    dst.mkdir(parents=True)
    for f in src.iterdir():
        if f.suffix not in ('.mcap', '.db3'):
            shutil.copy(f, dst / f.name)
    (dst / _mcap_file(src).name).write_bytes(data)
    return dst


def _check_one_line(exc: BaseException, what: str):
    msg = str(exc)
    assert msg and '\n' not in msg.strip(), f'{what}: not a one-line message: {msg!r}'
    assert 'Traceback' not in msg


def _exercise(bag: Path, good: dict, what: str, validate: bool, report: bool = False):
    """Every tool on one bad copy: a BagError with one line, or data that is a correct prefix."""
    from free_analysis.report import report_run
    from free_analysis.validate import validate_bag
    outcomes = []
    with time_limit(CASE_LIMIT_S, f'{what} read'):
        try:
            data = read_bag(bag)
        except BagError as exc:
            _check_one_line(exc, what)
            outcomes.append('error')
        else:
            outcomes.append('data')
            for topic, td in data.items():
                ref = good.get(topic)
                if ref is None or not len(td):
                    continue
                # partial data is correct data: the log times it has are times of the original bag
                assert np.isin(td.log_time, ref).mean() > 0.9 or len(td) < 5, f'{what}: {topic} invented times'
    with time_limit(CASE_LIMIT_S, f'{what} info'):
        try:
            info = bagtools.bag_info(bag)
            assert isinstance(info['message_count'], int)
        except BagError as exc:
            _check_one_line(exc, what)
    with time_limit(CASE_LIMIT_S, f'{what} export'):
        try:
            header, table, _ = bagtools.export_table(bag)
            assert table.shape[1] == len(header) and table.shape[0] > 0
        except (BagError, ValueError) as exc:      # what export_main turns into its one line
            _check_one_line(exc, what)
    if report:
        with time_limit(CASE_LIMIT_S, f'{what} report'):
            try:
                m = report_run(bag, out_dir=bag.parent / f'{bag.name}.report', plot=False)
                assert isinstance(m['partial'], bool)
            except BagError as exc:
                _check_one_line(exc, what)
    if validate:
        with time_limit(CASE_LIMIT_S, f'{what} validate'):
            try:
                validate_bag(bag, plot=False)
            except (BagError, ValueError, RuntimeError) as exc:
                _check_one_line(exc, what)
    return outcomes


@pytest.fixture(scope='module')
def small(tmp_path_factory):
    bag = _small_bag(tmp_path_factory.mktemp('good') / 'bag')
    data = read_bag(bag)
    good = {t: td.log_time for t, td in data.items()}
    return bag, good, _mcap_file(bag).read_bytes()


def test_truncation_at_record_boundaries(small, tmp_path):
    bag, good, raw = small
    offs = _record_offsets(raw)
    assert len(offs) > 10
    t0 = time.monotonic()
    for k, off in enumerate(_spread(offs + [len(raw) - 8])):
        for cut in (off, off + 5):
            dst = _copy(bag, tmp_path / f't{k}_{cut}', raw[:cut])
            _exercise(dst, good, f'truncated at {cut}', validate=k % 4 == 0, report=k % 4 == 1)
            shutil.rmtree(dst)
        assert time.monotonic() - t0 < TOTAL_LIMIT_S


def test_bit_flips(small, tmp_path):
    bag, good, raw = small
    rng = random.Random(9)
    t0 = time.monotonic()
    for k in range(N_FLIPPED):
        buf = bytearray(raw)
        for _ in range(rng.randint(1, 8)):
            i = rng.randrange(len(buf))
            buf[i] ^= 1 << rng.randrange(8)
        dst = _copy(bag, tmp_path / f'f{k}', bytes(buf))
        _exercise(dst, good, f'bit-flipped copy {k}', validate=True, report=True)
        shutil.rmtree(dst)
        assert time.monotonic() - t0 < TOTAL_LIMIT_S


# ------------------------------------------------------------------------- sqlite3
@pytest.fixture(scope='module')
def small_db3(tmp_path_factory):
    bag = _small_bag(tmp_path_factory.mktemp('good_db3') / 'bag', storage='sqlite3')
    data = read_bag(bag)
    return bag, {t: td.log_time for t, td in data.items()}, _mcap_file(bag).read_bytes()


def test_sqlite3_truncation_at_pages_and_bit_flips(small_db3, tmp_path):
    bag, good, raw = small_db3
    page = struct.unpack_from('>H', raw, 16)[0] or 65536        # the sqlite header's page size
    rng = random.Random(5)
    cases = [(f'truncated at {cut}', raw[:cut]) for cut in _spread(list(range(0, len(raw), page)))]
    for k in range(N_FLIPPED):
        buf = bytearray(raw)
        for _ in range(rng.randint(1, 8)):
            i = rng.randrange(len(buf))
            buf[i] ^= 1 << rng.randrange(8)
        cases.append((f'bit-flipped db3 {k}', bytes(buf)))
    assert len(cases) > 20
    t0 = time.monotonic()
    for k, (what, data) in enumerate(cases):
        dst = _copy(bag, tmp_path / f'c{k}', data)
        _exercise(dst, good, what, validate=k % 4 == 0, report=k % 4 == 1)
        shutil.rmtree(dst)
        assert time.monotonic() - t0 < TOTAL_LIMIT_S


# ------------------------------------------------------------------------- recover
def _rosbags_messages(bag: Path) -> list:
    """(topic, log time, bytes) of every message, read by rosbags (not our reader)."""
    from rosbags.highlevel import AnyReader
    with AnyReader([bag]) as r:
        return [(c.topic, t, bytes(raw)) for c, t, raw in r.messages()]


def _snapshot(d: Path) -> dict:
    return {p.name: p.read_bytes() for p in sorted(d.iterdir()) if p.is_file()} if d.is_dir() else {}


def _recover_case(dst: Path, ref: set, what: str, flips: int = 0) -> str:
    """recover on one bad copy: a one-line BagError with the directory untouched, or a bag
    rosbags reads that holds only messages of the original, each once -- but for the at
    most ``flips`` messages (or topic names) a flipped bit changed: without a CRC in the way
    they are data as the file has it."""
    before = _snapshot(dst)
    with time_limit(CASE_LIMIT_S, f'{what} recover'):
        try:
            res = bagtools.recover_bag(dst, backup=False)
        except BagError as exc:
            _check_one_line(exc, what)
            assert _snapshot(dst) == before, f'{what}: a failed recover changed the bag directory'
            outcome = 'error'
        else:
            assert res['ok'], (what, res)
            got = _rosbags_messages(dst)
            assert len(set(got)) == len(got), f'{what}: duplicate messages after recover'
            # a flipped bit changes at most one message, or the name of one topic
            extra = {(t, d) for _, t, d in got} - {(t, d) for _, t, d in ref}
            assert len(extra) <= flips, f'{what}: recover invented {len(extra)} messages'
            renamed = {tp for tp, _, _ in got} - {tp for tp, _, _ in ref}
            assert len(renamed) <= flips, f'{what}: topics {renamed} are not in the original'
            if not flips:
                assert set(got) <= ref, f'{what}: recover invented {len(set(got) - ref)} messages'
            assert res.get('messages_recovered', len(got)) == len(got)   # absent: 'nothing to do'
            outcome = 'recovered'
    assert not list(dst.parent.glob('.recover-*')), f'{what}: recover left its work directory behind'
    return outcome


def _recover_cases(raw: bytes, storage: str, rng) -> list:
    """(name, storage file bytes or None (no file), keep metadata.yaml, bits flipped)."""
    if storage == 'mcap':
        cuts = [c for off in _spread(_record_offsets(raw) + [len(raw) - 8]) for c in (off, off + 5)]
    else:
        cuts = _spread(list(range(0, len(raw), struct.unpack_from('>H', raw, 16)[0] or 65536)))
    cases = [(f'truncated at {c}', raw[:c], False, 0) for c in cuts]
    for k in range(N_FLIPPED):
        buf = bytearray(raw)
        n = rng.randint(1, 8)
        for _ in range(n):
            i = rng.randrange(len(buf))
            buf[i] ^= 1 << rng.randrange(8)
        cases.append((f'bit-flipped copy {k}', bytes(buf), k % 2 == 0, n))
    cases += [('zero-byte file', b'', False, 0), ('zero-byte file, metadata.yaml', b'', True, 0),
              ('no storage file, metadata.yaml', None, True, 0), ('empty directory', None, False, 0)]
    return cases


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_recover_fuzz_one_line_or_correct_bag_never_a_stray_metadata_yaml(tmp_path, storage):
    bag = _small_bag(tmp_path / 'good', storage=storage)
    f = _mcap_file(bag)
    raw = f.read_bytes()
    ref = set(_rosbags_messages(bag))
    assert len(ref) > 1000
    outcomes: dict = {}
    t0 = time.monotonic()
    for k, (what, data, keep_meta, flips) in enumerate(_recover_cases(raw, storage, random.Random(17))):
        dst = tmp_path / 'cases' / f'c{k}'
        dst.mkdir(parents=True)
        if keep_meta:
            shutil.copy(bag / 'metadata.yaml', dst / 'metadata.yaml')
        if data is not None:
            (dst / f.name).write_bytes(data)
        out = _recover_case(dst, ref, what, flips)
        outcomes[out] = outcomes.get(out, 0) + 1
        if data is None or not data:
            assert out == 'error', what
        shutil.rmtree(dst)
        assert time.monotonic() - t0 < 2 * TOTAL_LIMIT_S
    assert outcomes.get('recovered', 0) > 10 and outcomes.get('error', 0) >= 4, outcomes


def test_cli_on_corrupt_bags_says_one_line(small, tmp_path):
    """The CLI on a few bad copies: exit 1 (or 0), one line on stderr, no traceback, no metadata
    written by a failed recover."""
    bag, good, raw = small
    rng = random.Random(3)
    cases = {'trunc': raw[:len(raw) // 3], 'garbage': bytes(rng.randrange(256) for _ in range(4096)),
             'header_only': raw[:8]}
    buf = bytearray(raw)
    for _ in range(16):
        i = rng.randrange(len(buf))
        buf[i] ^= 0xFF
    cases['flipped'] = bytes(buf)
    for name, data in cases.items():
        dst = _copy(bag, tmp_path / name, data)
        for cmd in (['info', str(dst)], ['export', str(dst), '-o', str(tmp_path / f'{name}.csv')],
                    ['validate', str(dst), '--no-plot']):
            r = subprocess.run(CLI + cmd, capture_output=True, text=True, timeout=60)
            assert 'Traceback' not in r.stderr, (name, cmd, r.stderr)
            assert r.returncode in (0, 1), (name, cmd, r.returncode, r.stderr)
            if r.returncode:
                assert len(r.stderr.strip().splitlines()) == 1, (name, cmd, r.stderr)
        (dst / 'metadata.yaml').unlink(missing_ok=True)
        r = subprocess.run(CLI + ['recover', str(dst)], capture_output=True, text=True, timeout=60)
        assert 'Traceback' not in r.stderr, (name, r.stderr)
        if r.returncode:
            assert not (dst / 'metadata.yaml').exists(), f'{name}: failed recover still wrote metadata.yaml'


def test_export_to_unwritable_or_full_path_says_one_line_and_leaves_no_partial_file(small, tmpfs, capsys):
    bag, _, _ = small
    assert bagtools.export_main([str(bag), '-o', '/proc/x.csv']) == 1
    err = capsys.readouterr().err
    assert 'export: cannot write /proc/x.csv' in err and 'Traceback' not in err
    full = tmpfs(64)
    (full / 'old.csv').write_text('previous export\n')
    assert bagtools.export_main([str(bag), '-o', str(full / 'old.csv')]) == 1
    err = capsys.readouterr().err
    assert 'No space left on device' in err and len(err.strip().splitlines()) == 1, err
    assert (full / 'old.csv').read_text() == 'previous export\n', 'the old file was truncated'
    assert bagtools.export_main([str(bag), '-o', str(full / 'new.csv')]) == 1
    capsys.readouterr()
    assert sorted(p.name for p in full.iterdir()) == ['old.csv'], 'a partial CSV was left behind'


@pytest.mark.parametrize('sets, expect', [
    (['clock_mod=realtime'], "unknown graph setting 'clock_mod'"),
    (['channel=-1'], 'channel must be an integer'),
    (['clock_mode=fast'], "clock_mode must be 'lockstep' or 'realtime'"),
    (['record=[1'], 'not a YAML value'),
    (['contoller.kp=3'], "unknown node section 'contoller' (did you mean 'controller'?)"),
    (['paused=3'], 'paused must be true or false'),
    (['controller=3'], 'controller is a node section'),
    (['--config', 'experiments'], "unknown key 'fig6_16' -- this looks like the experiments table"),
    (['--config', '{tmp}/list.yaml'], 'controller must be a mapping of controller parameters'),
    (['--config', '{tmp}/typo.yaml'], "unknown key 'clock_mod' (did you mean 'clock_mode'?)"),
    (['--config', '{tmp}/seq.yaml'], 'expected a mapping of graph settings and node sections, got a list'),
])
def test_bad_graph_settings_refused_before_any_node_starts(tmp_path, sets, expect):
    (tmp_path / 'list.yaml').write_text('controller: [1, 2]\n')
    (tmp_path / 'typo.yaml').write_text('clock_mod: realtime\n')
    (tmp_path / 'seq.yaml').write_text('- 1\n- 2\n')
    sets = [s.format(tmp=tmp_path) for s in sets]
    if sets[0] == '--config':
        sets = [' '.join(sets)]
    argv = ['experiment', 'fig6.16', '--out', str(tmp_path / 'run')]
    for s in sets:
        argv += s.split(' ', 1) if s.startswith('--config ') else ['--set', s]
    r = subprocess.run(CLI + argv, capture_output=True, text=True, timeout=120)
    assert r.returncode != 0 and expect in r.stderr, r.stdout + r.stderr
    assert 'Traceback' not in r.stderr and not (tmp_path / 'run' / 'logs').exists()


def test_sweep_sizes_are_bounded(tmp_path):
    r = subprocess.run(CLI + ['experiment', 'sweep', '--out', str(tmp_path / 'run'), '--set',
                              'sweep.n_steps=100000000'], capture_output=True, text=True, timeout=120)
    assert r.returncode != 0 and 'sweep.n_steps must be a number in [1, 1000]' in r.stderr, r.stdout + r.stderr
    assert 'Traceback' not in r.stderr


# ------------------------------------------------------------ malformed metadata.yaml
MALFORMED = {'list': '- 1\n', 'yaml_error': ': : garbage [\n', 'empty': '',
             'no_key': 'rosbag2_bagfile_information: 3\n', 'binary': b'\x89\xff\x00garbage'}


def _rosbags_count(bag: Path) -> int:
    from rosbags.highlevel import AnyReader
    with AnyReader([bag]) as r:
        return sum(1 for _ in r.messages())


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
@pytest.mark.parametrize('kind', sorted(MALFORMED))
def test_malformed_metadata_is_reported_malformed_never_missing(tmp_path, capsys, storage, kind):
    """metadata.yaml present but not a rosbag2 metadata file: info / export / report say it
    is malformed and to run recover -- never that it is missing; recover rewrites it."""
    from free_analysis import report as report_mod
    bag = tmp_path / 'bag'
    run = sb.simulate_closed_loop(setpoints_deg=(30.0,), hold=0.6)
    sb.write_run_bag(bag, run, storage=storage, metadata=sb.run_metadata(setpoints_deg=(30.0,), hold=0.6))
    n = _rosbags_count(bag)                               # the reference count, before the damage
    bad = MALFORMED[kind]
    (bag / 'metadata.yaml').write_bytes(bad if isinstance(bad, bytes) else bad.encode())

    def said(out: str):
        assert 'metadata.yaml is malformed' in out and f'./free recover {bag}' in out, out
        assert 'missing' not in out and 'Traceback' not in out, out

    assert bagtools.info_main([str(bag)]) == 0
    o = capsys.readouterr()
    said(o.out + o.err)
    assert f'Messages:       {n}' in o.out
    if storage == 'mcap':                     # the storage file itself is finished (footer): complete
        assert 'INCOMPLETE' not in o.out
    csv = tmp_path / 'x.csv'
    assert bagtools.export_main([str(bag), '-o', str(csv)]) == 0
    said(capsys.readouterr().err)
    assert len(csv.read_text().splitlines()) == 1 + run['t'].size
    assert report_mod.main([str(bag), '--no-plot', '--out', str(tmp_path / 'rep')]) == 0
    said(capsys.readouterr().out)
    assert bagtools.recover_main([str(bag)]) == 0, capsys.readouterr().err
    o = capsys.readouterr()
    assert 'Traceback' not in o.err and 'missing' not in o.out + o.err
    assert (bag / 'metadata.yaml.orig').read_bytes() == (bad if isinstance(bad, bytes) else bad.encode())
    assert _rosbags_count(bag) == n                       # rosbags reads the rewritten metadata.yaml
    assert bagtools.info_main([str(bag)]) == 0
    o = capsys.readouterr()
    assert 'warning' not in o.out + o.err and 'INCOMPLETE' not in o.out, o.out + o.err
