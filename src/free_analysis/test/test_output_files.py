"""Every output file is written whole or not at all (free_analysis.bag.atomic).

``identify -o``, ``report`` (metrics.json, plot.png), ``validate --out`` and ``recover`` on
an unwritable path or a full disk (a real tmpfs, filled up): one line saying which file
and why, exit 1, no traceback, no partial or temporary file left, an existing file intact.
Needs root and mount(8) for the tmpfs (skipped only where those are missing).
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from free_analysis.bag import synth as sb
from free_analysis.bag import tools as bagtools

from free_analysis import identify as identify_mod
from free_analysis import report as report_mod
from free_analysis import validate as validate_mod


def listing(d: Path) -> list:
    return sorted(str(p.relative_to(d)) for p in d.rglob('*'))


def one_line(err: str, *words):
    lines = err.strip().splitlines()
    assert len(lines) == 1 and 'Traceback' not in err, err
    for w in words:
        assert w in lines[0], err


@pytest.fixture(scope='module')
def run_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp('run')
    run = sb.simulate_closed_loop(setpoints_deg=(30.0,), hold=1.0)
    meta = sb.run_metadata(setpoints_deg=(30.0,), hold=1.0)
    sb.write_run_bag(d / 'bag', run, metadata=meta, commands=sb.commands_of(meta))
    return d


def test_report_and_validate_to_a_full_or_unwritable_directory(run_dir, tmpfs, fill_disk, capsys):
    assert report_mod.main([str(run_dir), '--out', '/proc/x']) == 1
    one_line(capsys.readouterr().err, 'report:', '/proc/x')
    fs = tmpfs(256)
    (fs / 'metrics.json').write_text('{"old": true}\n')
    fill_disk(fs, check=True)
    before = listing(fs)
    assert report_mod.main([str(run_dir), '--out', str(fs)]) == 1
    one_line(capsys.readouterr().err, 'report:', 'No space left on device')
    assert listing(fs) == before, 'a partial or temporary file was left behind'
    assert (fs / 'metrics.json').read_text() == '{"old": true}\n'
    # metrics.json fits, plot.png does not: a warning, neither a truncated plot nor a temporary file
    (fs / 'filler').unlink()
    with open(fs / 'filler', 'wb') as fh:
        fh.write(b'\0' * (shutil.disk_usage(fs).free - 24 * 1024))   # metrics.json: a few kB
    assert report_mod.main([str(run_dir), '--out', str(fs)]) == 0     # the metrics are not lost to a plot
    out = capsys.readouterr().out
    assert 'warning: plot plot failed: cannot write' in out and 'plot.png: No space left on device' in out, out
    assert json.loads((fs / 'metrics.json').read_text())['steps']
    assert not (fs / 'plot.png').exists() and not list(fs.glob('.*.tmp'))
    (fs / 'filler').unlink()
    fill_disk(fs, check=True)
    before = listing(fs)
    assert validate_mod.main([str(run_dir), '--out', str(fs), '--params', 'thesis_sec6_2_40deg']) == 1
    one_line(capsys.readouterr().err, 'validate.json', 'No space left on device')
    assert listing(fs) == before, 'a partial or temporary file was left behind'
    assert validate_mod.main([str(run_dir), '--out', '/proc/x', '--params', 'thesis_sec6_2_40deg']) == 1
    one_line(capsys.readouterr().err, '/proc/x')


def test_identify_to_a_full_or_unwritable_path(run_dir, tmpfs, fill_disk, capsys):
    assert identify_mod.main(['--regulator', str(run_dir), '-o', '/proc/x.yaml']) == 1
    one_line(capsys.readouterr().err, 'identify:', '/proc/x')
    fs = tmpfs(256)
    (fs / 'old.yaml').write_text('old: 1\n')
    fill_disk(fs, check=True)
    before = listing(fs)
    for name in ('old.yaml', 'new.yaml'):
        assert identify_mod.main(['--regulator', str(run_dir), '-o', str(fs / name)]) == 1
        one_line(capsys.readouterr().err, 'identify:', 'No space left on device')
        assert listing(fs) == before, 'a partial or temporary file was left behind'
    assert (fs / 'old.yaml').read_text() == 'old: 1\n'


def test_recover_on_a_full_disk_leaves_the_bag_as_it_was(run_dir, tmpfs, fill_disk, capsys):
    fs = tmpfs(1024)
    bag = fs / 'run' / 'bag'
    bag.mkdir(parents=True)
    f = next((run_dir / 'bag').glob('*.mcap'))
    raw = f.read_bytes()
    (bag / f.name).write_bytes(raw[:len(raw) * 2 // 3])          # killed recorder: no footer, no metadata
    with open(fs / 'filler', 'wb') as fh:                        # room for a little, not for a rewrite
        fh.write(b'\0' * max(0, shutil.disk_usage(fs).free - len(raw) // 3))
    before = {p.name: p.read_bytes() for p in bag.iterdir()}
    assert bagtools.recover_main([str(bag)]) == 1
    one_line(capsys.readouterr().err, 'recover:', 'No space left on device')
    assert {p.name: p.read_bytes() for p in bag.iterdir()} == before, 'the bag directory changed'
    assert sorted(p.name for p in (fs / 'run').iterdir()) == ['bag'], 'a work directory was left behind'
    (fs / 'filler').unlink()
    assert bagtools.recover_main([str(bag)]) == 0, capsys.readouterr().err
    assert (bag / 'metadata.yaml').exists()
